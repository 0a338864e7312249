# Case III of the paper (Section 5.3) on a Franka Emika Panda, from example-robot-data's URDF
# (`pip install 'drake_prioctl[arms]'`): two prioritized position tasks and a compliant null space
# while a person pushes the arm.
#   level 1: flange (panda_link8) XYZ                          3 DOF
#   level 2: XY of the wrist point (link 7's origin, on the tool axis 0.107 m above the flange)   2 DOF
#   null space: joint impedance toward q_d (the robot's home)  2 DOF
# The pushes are A–C of case3 on the Panda's links.
name: panda_case3
description: "Panda holds flange XYZ and wrist XY while pushed; the null space yields (Case III)"
robot: panda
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
# The fallback's joint damping, sampled at 1 ms, must stay below 2 I_min / h on the Panda's light
# wrist (`drake-prioctl check panda_case3`): 10 rather than the default 15.
safety:
  damping: 10.0
pushes:
  # A: far from the task points, sideways on the upper arm (link 3, along joint 3's axis).
  - body: panda_link3
    point: [0.0, 0.0, -0.12]
    force: [0.0, 20.0, 0.0]
    start: 1.0
    end: 3.0
  # B: at the level-1 task point (the flange), in the task directions.
  - body: panda_link7
    point: [0.0, 0.0, 0.107]
    force: [15.0, 10.0, 0.0]
    start: 4.5
    end: 6.0
  # C: the forearm sideways (link 5, along joint 5's axis) and the wrist point along -x.
  - body: panda_link5
    point: [0.0, 0.0, -0.15]
    force: [0.0, -15.0, 5.0]
    start: 7.5
    end: 9.5
  - body: panda_link7
    point: [0.0, 0.0, 0.0]
    force: [-12.0, 0.0, 0.0]
    start: 8.0
    end: 9.5
environment:
  - name: table
    size: [1.6, 1.2, 0.05]
    position: [0.3, 0.0, -0.025]
    hydroelastic: rigid
# The same tasks on the xArm7 (`--robot xarm7`): its flange and wrist frames come from its
# description; the pushed bodies and points map to its links (link 3's origin is at its elbow,
# link 4 is its forearm, link 6's origin its wrist joint). Its link 7 is light (1.4e-4 kg m²
# about joint 7, against 0.0067 on the Panda) and joint 7 is in the null space: the sampled
# null-space damper b holds it only while b h < 2 I, b < 0.28 Nm s/rad (measured without the
# URDF's joint damping: 0.2 holds, 0.5 rings at 500 Hz; with it, 2 holds and 3 rings). The
# same bound holds the fallback's joint damping.
robot_variants:
  xarm7:
    nullspace.damping: "0.2"
    safety.damping: "0.15"
    pushes[0].body: link3
    pushes[0].point: "[0.0, 0.0, 0.0]"
    pushes[1].body: link7
    pushes[1].point: "[0.0, 0.0, 0.0]"
    pushes[2].body: link4
    pushes[2].point: "[0.07, -0.12, 0.0]"
    pushes[3].body: link6
    pushes[3].point: "[0.0, 0.0, 0.0]"
