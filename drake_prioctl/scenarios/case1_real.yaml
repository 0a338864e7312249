# The realistic twin of case1: the same tasks and pushes on a robot the model does not
# match, read and driven as over FRI. `compare case1_real` runs it with and without the observer.
# Case I of the paper (Section 5.1, Figs 5-8): hybrid force/position control on a soft panel.
#   level 1: tool-tip force along z (f_d = -5 N: pressing down) + tip XY at x_d1 = [-0.5378, 0]
#   level 2: XY of the end of link 5 (A5 wrist)
#   null space: joint impedance toward q_d (2 DOF)
# The panel's top is 3 cm below the tip at q_d: interval "I" is the approach. People push the
# arm in intervals A-D at different points, with lateral components (Fig 6).
name: case1_real
description: "Case I on a realistic LWR: model errors, payload, friction, encoders, 1 ms delay"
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
        # The contact gate sits above the noise and the bias of the sensor below, so that noise
        # spikes do not "touch" the panel before the tool does (docs/measurements.md).
        contact_threshold: 0.5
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
# ---- The real robot: what the controller's nominal model does not know. ----
# Link masses and inertias +-10 % (alternating), a 0.3 kg payload at the flange (cabling, an
# adapter), rotor inertia +10 %, and joint friction of the LWR's order: viscous 0.5-0.8 N m s/rad
# and Coulomb 0.5-1.0 N m with a 20 % Stribeck breakaway. Source for the order of magnitude:
# A. Jubien, M. Gautier, A. Janot, "Dynamic identification of the Kuka LWR robot using motor
# torques and joint torque sensors data", IFAC World Congress 2014, which identifies viscous and
# Coulomb friction per joint of an LWR 4+ (values of this order; the numbers here are chosen in
# that range, not transcribed from its table).
robot_errors:
  links:
    - {link: lwr_1_link, mass_scale: 1.1, inertia_scale: 1.1}
    - {link: lwr_2_link, mass_scale: 0.9, inertia_scale: 0.9}
    - {link: lwr_3_link, mass_scale: 1.1, inertia_scale: 1.1, com_offset: [0.0, 0.005, 0.0]}
    - {link: lwr_4_link, mass_scale: 0.9, inertia_scale: 0.9}
    - {link: lwr_5_link, mass_scale: 1.1, inertia_scale: 1.1, com_offset: [0.0, 0.0, 0.005]}
    - {link: lwr_6_link, mass_scale: 0.9, inertia_scale: 0.9}
    - {link: lwr_7_link, mass_scale: 1.1, inertia_scale: 1.1}
  payload: {mass: 0.3, com: [0.0, 0.0, 0.03], radius: 0.03}
  rotor_inertia_scale: [1.1]
  friction:
    viscous: [0.8, 0.8, 0.7, 0.7, 0.6, 0.5, 0.5]
    coulomb: [1.0, 1.0, 0.8, 0.8, 0.7, 0.5, 0.5]
    static: [1.2, 1.2, 0.96, 0.96, 0.84, 0.6, 0.6]
    stribeck_velocity: 0.05
    smoothing_velocity: 0.01
# ---- What the controller reads, as over FRI at 1 kHz. ----
# Link-side resolution of a 14-bit motor encoder behind a 160:1 gear is 2.4e-6 rad; the
# velocity is a filtered difference of the measured positions; the command is applied one 1 ms
# cycle later. The 50 Hz velocity filter keeps the encoder noise, which K_obs M passes into r,
# from tripping the 1 N m/ms rate limit on most ticks, for a small lag at the tasks' bandwidth
# (docs/real_robot.md).
sensing:
  encoder_resolution: 2.4e-6
  encoder_noise_std: 1.0e-6
  velocity: differentiated
  velocity_cutoff_hz: 50.0
  command_delay_ticks: 1
  command_jitter_ticks: 0
  seed: 8
# ---- The F/T sensor as mounted: noise of an ATI Mini-45 class sensor, an untared offset, and the
# 30 Hz filter that keeps the force loop and the observer's contact term quiet. ----
sensor:
  noise_std: 0.05
  cutoff_hz: 30.0
  bias: [0.04, -0.03, 0.06]
  seed: 8
