# The Universal Robots UR5 of example-robot-data (the `[arms]` extra), as its URDF has it: the
# ROS-Industrial ur_description kinematics, inertials and limits; the URDF welds base_link to the
# world itself.
name: ur5
model: package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf
packages:
  example-robot-data: pip:example-robot-data/cmeel.prefix/share/example-robot-data
base: base_link
joints: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint,
         wrist_3_joint]
# tool0 is the ISO flange, 0.0823 m beyond wrist_3_link's origin on the wrist 3 axis.
flange: tool0
frames:
  # wrist_3_link's origin, on the tool axis behind the flange: its XY keeps the tool axis.
  wrist: {link: wrist_3_link}
# The tool points straight down in front of the robot, the elbow up.
home: [0.0, -1.5707963267948966, 1.5707963267948966, -1.5707963267948966, -1.5707963267948966,
       0.0]
