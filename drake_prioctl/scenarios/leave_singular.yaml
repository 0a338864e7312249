# Safety layer, leaving a singular start: Case III's tasks and null space, started at the
# stretched (kinematically singular) q = 0 with the targets of the paper's q_d — the flange and
# the wrist where they are at q_d, far from where they start — and the null space toward q_d.
# Both levels start singular (reported), so the supervisor first approaches q_d in joint space
# and hands over to the tasks near it (docs/safety.md).
name: leave_singular
description: "Case III leaving the stretched q = 0 for the paper's q_d: singular start, torques within limits"
robot: lwr4plus
q_initial: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
duration: 4.0
time_step: 0.001
levels:
  - tasks:
      - name: ee_xyz
        kind: position
        frame: flange
        axes: xyz
        # The flange at the paper's q_d.
        target: [-0.5377499074759311, 0.0, 0.3839101615137752]
        kp: [900.0]
        kd: [60.0]
  - tasks:
      - name: wrist_xy
        kind: position
        frame: wrist
        axes: xy
        # The wrist at the paper's q_d.
        target: [-0.5377499074759311, 0.0, 0.4619101615137755]
        kp: [900.0]
        kd: [60.0]
nullspace:
  q_desired: [0.0, 0.5235987755982988, 0.0, -1.5707963267948966, 0.0, 1.0471975511965976, 0.0]
  stiffness: [30.0]
  damping: 6.0
observer:
  gain: 150.0
  compensate: true
  discretisation: trapezoidal
environment:
  - name: table
    size: [1.6, 1.2, 0.05]
    position: [-0.3, 0.0, -0.025]
    hydroelastic: rigid
