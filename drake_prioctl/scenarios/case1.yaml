# Case I of the paper (Section 5.1, Figs 5-8): hybrid force/position control on a soft panel.
#   level 1: tool-tip force along z (f_d = -5 N: pressing down) + tip XY at x_d1 = [-0.5378, 0]
#   level 2: XY of the end of link 5 (A5 wrist)
#   null space: joint impedance toward q_d (2 DOF)
# The panel's top is 3 cm below the tip at q_d: interval "I" is the approach. People push the
# arm in intervals A-D at different points, with lateral components (Fig 6).
name: case1
description: "LWR 4+ presses 5 N on a soft panel while pushed; force and positions hold (paper Case I)"
robot: lwr4plus
q_initial: [0.0, 0.5235987755982988, 0.0, -1.5707963267948966, 0.0, 1.0471975511965976, 0.0]
duration: 13.0
time_step: 0.001
tool:
  enabled: true
  length: 0.10
  tip_radius: 0.01
  mass: 0.25
  resolution_hint: 0.01
levels:
  - tasks:
      - name: tip_force_z
        kind: force
        frame: tool_tip
        axes: z
        target: [0.0, 0.0, -5.0]
        # Against a stiff contact the force follows the torque within one step, so eq 23's
        # proportional term acts as a per-tick gain of about Lambda_z * K_fp on the force error:
        # kp stays below the value that oscillates at the sample rate (docs/force_and_contact.md).
        # The approach speed is |f_d| K_fp / K_fd.
        kp: [0.1]
        ki: [2.0]
        kd: [15.0]
        # A clean first contact: in contact the force loop is better damped (kd_contact) and the
        # integral runs only within integral_band of f_d, so it does not wind up while the force
        # first rises; the approach keeps its speed (docs/force_and_contact.md).
        kd_contact: [40.0]
        integral_band: 1.0
      - name: tip_xy
        kind: position
        frame: tool_tip
        axes: xy
        target: [-0.5378, 0.0, 0.0]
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
  # A: the upper arm, sideways, far from the task points: the null space yields.
  - body: lwr_3_link
    point: [0.0, 0.0, 0.12]
    force: [0.0, 20.0, 0.0]
    start: 2.5
    end: 4.0
  # B: the last link, near the tip, with a lateral component.
  - body: lwr_7_link
    point: [0.0, 0.0, 0.0]
    force: [12.0, 8.0, 0.0]
    start: 5.0
    end: 6.5
  # C: the wrist (the level-2 task point), pushed sideways and a little down.
  - body: lwr_5_link
    point: [0.0, 0.0, 0.1]
    force: [0.0, -15.0, -5.0]
    start: 7.5
    end: 9.0
  # D: the forearm, far from the tasks again.
  - body: lwr_4_link
    point: [0.0, 0.0, 0.1]
    force: [5.0, 15.0, 0.0]
    start: 10.0
    end: 11.5
environment:
  - name: table
    size: [1.6, 1.2, 0.05]
    position: [-0.3, 0.0, -0.025]
    hydroelastic: rigid
  # Soft foam panel: the compliant side of the contact (hydroelastic), top at z = 0.2439, 3 cm
  # below the tip sphere at q_d.
  - name: panel
    size: [0.3, 0.3, 0.02]
    position: [-0.5378, 0.0, 0.2339]
    hydroelastic: compliant
    hydroelastic_modulus: 5.0e5
    resolution_hint: 0.05
    friction: 0.3
    relaxation_time: 0.01
# The same case on the iiwa 14 (`--robot iiwa14`): at q_d its flange is at (0.5564, 0, 0.3977),
# so the tip target and the panel move to +x (panel top again 3 cm below the tip); the pushed
# bodies and points map to the iiwa's link frames.
robot_variants:
  iiwa14:
    levels[0].tasks[1].target: "[0.5564, 0.0, 0.0]"
    environment[0].position: "[0.3, 0.0, -0.025]"
    environment[1].position: "[0.5564, 0.0, 0.2577]"
    pushes[0].body: iiwa_link_3
    pushes[0].point: "[0.0, 0.0, 0.12]"
    pushes[1].body: iiwa_link_7
    pushes[1].point: "[0.0, 0.0, 0.045]"
    pushes[2].body: iiwa_link_5
    pushes[2].point: "[0.0, 0.0, 0.1]"
    pushes[3].body: iiwa_link_4
    pushes[3].point: "[0.0, 0.1, 0.0]"
