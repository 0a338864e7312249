# Case II of the paper (Section 5.2, Figs 11-12): orientation and position in priority.
#   level 1: end-effector orientation (3) + XY of the end of link 5 (A5 wrist) (2)
#   level 2: end-effector z (1)
#   null space: joint impedance toward q_i (1 DOF)
# Start q_i = {0, pi/6, 0, -pi/2, pi/6, -pi/3, 0}; the targets are the initial pose. People push
# the arm in intervals A-D; the quaternion error should stay at eta = 1 (Fig 11).
name: case2
description: "LWR 4+ holds the tool attitude and wrist XY, then EE height, while pushed (paper Case II)"
robot: lwr4plus
q_initial: [0.0, 0.5235987755982988, 0.0, -1.5707963267948966, 0.5235987755982988, -1.0471975511965976, 0.0]
duration: 12.0
time_step: 0.001
levels:
  - tasks:
      - name: ee_orientation
        kind: orientation
        frame: flange
        # eps ~ theta/2, so kp = 1600 is an angular stiffness of 800 1/s^2 (zeta ~ 1 with kd 60)
        kp: [1600.0]
        kd: [60.0]
      - name: wrist_xy
        kind: position
        frame: wrist
        axes: xy
        kp: [900.0]
        kd: [60.0]
  - tasks:
      - name: ee_z
        kind: position
        frame: flange
        axes: z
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
  # A: the upper arm, sideways: far from the tasks, the null space yields.
  - body: lwr_3_link
    point: [0.0, 0.0, 0.12]
    force: [0.0, 18.0, 0.0]
    start: 1.0
    end: 2.5
  # B: the end effector, a twisting push off its axis (a moment on the orientation task).
  - body: lwr_7_link
    point: [0.05, 0.0, 0.0]
    force: [0.0, 12.0, 0.0]
    start: 3.5
    end: 5.0
  # C: the wrist (level-1 position task point), along x and down.
  - body: lwr_6_link
    point: [0.0, 0.0, 0.0]
    force: [-15.0, 0.0, -8.0]
    start: 6.0
    end: 7.5
  # D: the forearm, sideways.
  - body: lwr_4_link
    point: [0.0, 0.0, 0.1]
    force: [0.0, -20.0, 5.0]
    start: 8.5
    end: 10.0
environment:
  - name: table
    size: [1.6, 1.2, 0.05]
    position: [-0.3, 0.0, -0.025]
    hydroelastic: rigid
# The same case on the iiwa 14 (`--robot iiwa14`): frames flange and wrist exist on both robots;
# the pushed bodies and points map to the iiwa's link frames.
robot_variants:
  iiwa14:
    pushes[0].body: iiwa_link_3
    pushes[0].point: "[0.0, 0.0, 0.12]"
    pushes[1].body: iiwa_link_7
    pushes[1].point: "[0.05, 0.0, 0.045]"
    pushes[2].body: iiwa_link_6
    pushes[2].point: "[0.0, 0.0, 0.0]"
    pushes[3].body: iiwa_link_4
    pushes[3].point: "[0.0, 0.1, 0.0]"
    environment[0].position: "[0.3, 0.0, -0.025]"
