# A 6-DoF arm under Case III's law: a Universal Robots UR5 from example-robot-data's URDF
# (`pip install 'drake_prioctl[arms]'`) holds its flange and its tool axis while pushed.
#   level 1: flange (tool0) XYZ                                      3 DOF
#   level 2: XY of the wrist point (wrist_3_link's origin, on the tool axis 0.0823 m above the
#            flange): the tool axis stays vertical                   2 DOF
#   null space: joint impedance toward q_d: the spin about the tool axis   1 DOF
name: ur5_hold
description: "UR5 (6 DoF) holds flange XYZ and tool axis while pushed; 1-DoF null space yields"
robot: ur5
duration: 10.0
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
  # A: the upper arm sideways: only the tasks can take it (the null space is the tool's spin).
  - body: upper_arm_link
    point: [0.0, 0.0, 0.2]
    force: [0.0, 20.0, 0.0]
    start: 1.0
    end: 3.0
  # B: at the flange, in the task directions.
  - body: wrist_3_link
    point: [0.0, 0.0823, 0.0]
    force: [15.0, 10.0, 0.0]
    start: 4.0
    end: 5.5
  # C: the forearm sideways, and a hand on the wrist 4 cm off the tool axis, tangential: its
  # 0.4 Nm about the tool axis is what the null space yields to.
  - body: forearm_link
    point: [0.0, 0.0, 0.2]
    force: [0.0, -15.0, 5.0]
    start: 6.5
    end: 8.5
  - body: wrist_3_link
    point: [0.04, 0.06, 0.0]
    force: [10.0, 0.0, 0.0]
    start: 7.0
    end: 8.5
environment:
  - name: table
    size: [1.6, 1.2, 0.05]
    position: [0.3, 0.0, -0.025]
    hydroelastic: rigid
