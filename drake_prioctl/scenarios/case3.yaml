# Case III of the paper (Section 5.3, Figs 13-14): two prioritized position tasks and a compliant
# null space on the KUKA LWR 4+, while a person pushes the arm.
#   level 1: end-effector (flange) XYZ           3 DOF
#   level 2: XY of the end of link 5 (A5 wrist)   2 DOF
#   null space: joint impedance toward q_d         2 DOF
# The paper gives no gains; these give ~2.5 Hz task bandwidth at zeta = 1.
name: case3
description: "LWR 4+ holds EE XYZ and wrist XY exactly while pushed; the null space yields (paper Case III)"
robot: lwr4plus
q_initial: [0.0, 0.5235987755982988, 0.0, -1.5707963267948966, 0.0, 1.0471975511965976, 0.0]
duration: 12.0
time_step: 0.001
levels:
  - tasks:
      - name: ee_xyz
        kind: position
        frame: flange
        axes: xyz
        kp: [900.0]
        kd: [60.0]
  - tasks:
      - name: wrist_xy
        kind: position
        frame: wrist
        axes: xy
        kp: [900.0]
        kd: [60.0]
nullspace:
  stiffness: [30.0]
  damping: 6.0
observer:
  gain: 150.0
  compensate: true
  discretisation: trapezoidal
pushes:
  # A: far from the task points, sideways on the upper arm: the null space yields.
  - body: lwr_3_link
    point: [0.0, 0.0, 0.12]
    force: [0.0, 20.0, 0.0]
    start: 1.0
    end: 3.0
  # B: right at the level-1 task point, in the task directions: the configuration stays.
  - body: lwr_7_link
    point: [0.0, 0.0, 0.0]
    force: [15.0, 10.0, 0.0]
    start: 4.5
    end: 6.0
  # C: two pushes in two places and directions: the forearm sideways and the wrist point along -x.
  - body: lwr_4_link
    point: [0.0, 0.0, 0.1]
    force: [0.0, -15.0, 5.0]
    start: 7.5
    end: 9.5
  - body: lwr_6_link
    point: [0.0, 0.0, 0.0]
    force: [-12.0, 0.0, 0.0]
    start: 8.0
    end: 9.5
environment:
  - name: table
    size: [1.6, 1.2, 0.05]
    position: [-0.3, 0.0, -0.025]
    hydroelastic: rigid
# The same case on the iiwa 14 (`--robot iiwa14`): the tasks use the frames both models have
# (flange, wrist); the pushed bodies and points map to the iiwa's link frames (its links 4 and 6
# extend along their y axes, the others along z).
robot_variants:
  iiwa14:
    pushes[0].body: iiwa_link_3
    pushes[0].point: "[0.0, 0.0, 0.12]"
    pushes[1].body: iiwa_link_7
    pushes[1].point: "[0.0, 0.0, 0.045]"
    pushes[2].body: iiwa_link_4
    pushes[2].point: "[0.0, 0.1, 0.0]"
    pushes[3].body: iiwa_link_6
    pushes[3].point: "[0.0, 0.0, 0.0]"
    environment[0].position: "[0.3, 0.0, -0.025]"
