# Safety layer, the §5.4 fallback: Case III, and a person shoves the flange down with 80 N — past
# the supervisor's threshold (the observer's estimate above 0.25 of a joint's torque limit). The
# supervisor hands the arm over, within one tick and with a 50 ms blend, to a compliant joint
# impedance through all joints that holds where the arm is; when the estimate has stayed below
# 0.1 of the limits for 0.5 s, the tasks resume and re-approach their targets without a jump.
name: safety_stop
description: "Case III pushed past the fallback threshold: compliant joint impedance, then the tasks resume"
robot: lwr4plus
q_initial: [0.0, 0.5235987755982988, 0.0, -1.5707963267948966, 0.0, 1.0471975511965976, 0.0]
duration: 6.0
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
  # A hard shove down on the flange: 80 N for 0.4 s.
  - body: lwr_7_link
    point: [0.0, 0.0, 0.0]
    force: [0.0, 0.0, -80.0]
    start: 1.0
    end: 1.4
    ramp: 0.1
environment:
  - name: table
    size: [1.6, 1.2, 0.05]
    position: [-0.3, 0.0, -0.025]
    hydroelastic: rigid
