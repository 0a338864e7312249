# The Franka Emika Panda of example-robot-data (the `[arms]` extra), as its URDF has it: the
# franka_ros kinematics and identified inertials, no <transmission> (so no actuators: one is added
# per joint at the URDF's effort limit) and no rotor inertia.
name: panda
model: package://example-robot-data/robots/panda_description/urdf/panda.urdf
packages:
  example-robot-data: pip:example-robot-data/cmeel.prefix/share/example-robot-data
base: panda_link0
joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6,
         panda_joint7]
# The fingers (panda_finger_joint2 mimics panda_finger_joint1) are held half open.
locked: {panda_finger_joint1: 0.02, panda_finger_joint2: 0.02}
actuators: add
# panda_link8 is the flange, 0.107 m beyond link 7 on the joint 7 axis.
flange: panda_link8
frames:
  # The origin of link 7, on the joint 7 axis 0.107 m behind the flange: its XY keeps the tool
  # axis, as the LWR's wrist point does.
  wrist: {link: panda_link7}
# franka_ros's "ready" pose: the flange points straight down in front of the robot.
home: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966,
       0.7853981633974483]
