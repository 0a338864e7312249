# The KUKA LBR iiwa 14 written here from Drake's model numbers (models/iiwa14.sdf,
# docs/models.md). Its SDF carries the flange and wrist frames, the actuators and the limits.
name: iiwa14
model: package://drake_prioctl/iiwa14.sdf
base: iiwa_link_0
joints: [iiwa_joint_1, iiwa_joint_2, iiwa_joint_3, iiwa_joint_4, iiwa_joint_5, iiwa_joint_6,
         iiwa_joint_7]
# The paper's q_d, as on the LWR: the flange points straight down in front of the robot.
home: [0.0, 0.5235987755982988, 0.0, -1.5707963267948966, 0.0, 1.0471975511965976, 0.0]
