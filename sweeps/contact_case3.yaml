# Case III with one push, for the contact campaign (contact_campaign.yaml sets the push): the
# push rises over 0.1 s from 0.1 s, holds 0.3 s and falls by 0.6 s; the ContactEstimator runs.
name: contact_case3
description: "Case III, one push, the ContactEstimator on: where was the arm pushed?"
robot: lwr4plus
q_initial: [0.0, 0.5235987755982988, 0.0, -1.5707963267948966, 0.0, 1.0471975511965976, 0.0]
duration: 0.6
time_step: 0.001
levels:
  - tasks:
      - {name: ee_xyz, kind: position, frame: flange, axes: xyz, kp: [900.0], kd: [60.0]}
  - tasks:
      - {name: wrist_xy, kind: position, frame: wrist, axes: xy, kp: [900.0], kd: [60.0]}
nullspace: {stiffness: [30.0], damping: 6.0}
observer: {gain: 150.0, compensate: true, discretisation: trapezoidal}
pushes:
  - {body: lwr_5_link, point: [0.0, 0.055, 0.1], force: [0.0, -20.0, 0.0], start: 0.1, end: 0.6, ramp: 0.1}
environment:
  - {name: table, size: [1.6, 1.2, 0.05], position: [-0.3, 0.0, -0.025], hydroelastic: rigid}
contact_estimation:
  enabled: true
