# The realistic twin of case2: the same tasks and pushes on a robot the model does not
# match, read and driven as over FRI. `compare case2_real` runs it with and without the observer.
# Case II of the paper (Section 5.2, Figs 11-12): orientation and position in priority.
#   level 1: end-effector orientation (3) + XY of the end of link 5 (A5 wrist) (2)
#   level 2: end-effector z (1)
#   null space: joint impedance toward q_i (1 DOF)
# Start q_i = {0, pi/6, 0, -pi/2, pi/6, -pi/3, 0}; the targets are the initial pose. People push
# the arm in intervals A-D; the quaternion error should stay at eta = 1 (Fig 11).
name: case2_real
description: "Case II on a realistic LWR: model errors, payload, friction, encoders, 1 ms delay"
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
