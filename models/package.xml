<?xml version="1.0"?>
<!-- Marks this directory as the package "drake_prioctl" so that Drake's parser resolves
     package://drake_prioctl/lwr4plus.sdf and package://drake_prioctl/iiwa14.sdf offline
     (drake_prioctl.models.make_parser adds this file with PackageMap.AddPackageXml). -->
<package format="3">
  <name>drake_prioctl</name>
  <version>0.1.0</version>
  <description>
    Robot models (KUKA LWR 4+, KUKA LBR iiwa 14) of drake_prioctl, with primitive geometry only.
  </description>
  <maintainer email="drake_prioctl@example.invalid">drake_prioctl</maintainer>
  <license>BSD-3-Clause</license>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
