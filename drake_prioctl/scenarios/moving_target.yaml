# Case III's tasks with moving targets: the flange traces a 10 cm square in the y-z plane
# through five waypoints (a cubic spline with continuous acceleration, at rest at both ends) and
# the wrist (level 2, straight above it) follows its y, so the forearm translates; the null
# space stays compliant. Each target, its velocity and its acceleration reach the level on the
# task's `<task>_desired` input (eq 24 with the feed-forward);
# `--set levels[0].tasks[0].feedforward=false --set levels[1].tasks[0].feedforward=false`
# regulates to the moving points alone, for comparison (docs/moving_targets.md).
name: moving_target
description: "LWR 4+ flange follows a 10 cm square through waypoints with the eq 24 feed-forward; the wrist follows"
robot: lwr4plus
q_initial: [0.0, 0.5235987755982988, 0.0, -1.5707963267948966, 0.0, 1.0471975511965976, 0.0]
duration: 5.5
time_step: 0.001
levels:
  - tasks:
      - name: ee_xyz
        kind: position
        frame: flange
        axes: xyz
        kp: [900.0]
        kd: [60.0]
        waypoint_times: [0.5, 1.5, 2.5, 3.5, 4.5]
        waypoints:
          - [-0.5377, 0.0, 0.3839]
          - [-0.5377, 0.1, 0.3839]
          - [-0.5377, 0.1, 0.4839]
          - [-0.5377, 0.0, 0.4839]
          - [-0.5377, 0.0, 0.3839]
  - tasks:
      - name: wrist_xy
        kind: position
        frame: wrist
        axes: xy
        kp: [900.0]
        kd: [60.0]
        waypoint_times: [0.5, 1.5, 2.5, 3.5, 4.5]
        waypoints:
          - [-0.5377, 0.0, 0.4619]
          - [-0.5377, 0.1, 0.4619]
          - [-0.5377, 0.1, 0.4619]
          - [-0.5377, 0.0, 0.4619]
          - [-0.5377, 0.0, 0.4619]
nullspace:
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
