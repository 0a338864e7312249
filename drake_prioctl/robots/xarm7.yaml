# The UFACTORY xArm7 of example-robot-data (the `[arms]` extra), as its URDF has it; the URDF
# welds link_base to the world itself. Drake ignores its joint friction and its transmissions'
# mechanical reduction (it warns once).
name: xarm7
model: package://example-robot-data/robots/xarm_description/urdf/xarm7.urdf
packages:
  example-robot-data: pip:example-robot-data/cmeel.prefix/share/example-robot-data
base: link_base
joints: [joint1, joint2, joint3, joint4, joint5, joint6, joint7]
# link7's origin is the flange face (the URDF's link_eef, commented out, sits there).
flange: link7
frames:
  # On the joint 7 axis 0.1 m behind the flange: its XY keeps the tool axis, as the LWR's wrist.
  wrist: {link: link7, xyz: [0.0, 0.0, -0.1]}
# The flange points straight down in front of the robot (joint 6 = joint 4 - joint 2).
home: [0.0, 0.3, 0.0, 1.3, 0.0, 1.0, 0.0]
