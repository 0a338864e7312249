# The KUKA LWR 4+ written here from public numbers (models/lwr4plus.sdf, docs/models.md). Its SDF
# carries the flange and wrist frames, the actuators with rotor inertia, and the limits.
name: lwr4plus
model: package://drake_prioctl/lwr4plus.sdf
base: lwr_base_link
joints: [lwr_a1_joint, lwr_a2_joint, lwr_e1_joint, lwr_a3_joint, lwr_a4_joint, lwr_a5_joint,
         lwr_a6_joint]
# The paper's q_d: the flange points straight down in front of the robot.
home: [0.0, 0.5235987755982988, 0.0, -1.5707963267948966, 0.0, 1.0471975511965976, 0.0]
