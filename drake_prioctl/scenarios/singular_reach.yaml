# Safety layer, singularities: Case III with the level-1 flange target at 0.995 of the arm's
# reach, so that the arm stretches toward a kinematic singularity, while level 2 holds the
# wrist's XY where it starts (which the stretched arm cannot keep: level 2 loses its rank and is
# reported), and a push on the forearm once the arm is out. Every torque stays within the LWR's
# limits, and the singular events are in metrics.json (singularity, limits). With
# `--set "levels[0].tasks[0].target=[-0.86002,0.0,0.4279]"` the target is at 1.0 of the reach.
name: singular_reach
description: "Case III reaching to 0.995 of the arm's reach: level 2 goes singular, reported; torques within limits"
robot: lwr4plus
q_initial: [0.0, 0.5235987755982988, 0.0, -1.5707963267948966, 0.0, 1.0471975511965976, 0.0]
duration: 5.0
time_step: 0.001
levels:
  - tasks:
      - name: ee_xyz
        kind: position
        frame: flange
        axes: xyz
        # 0.995 of the reach (0.868 m) from the shoulder, on the line through the start.
        target: [-0.85572, 0.0, 0.42732]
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
pushes:
  - body: lwr_4_link
    point: [0.0, 0.0, 0.1]
    force: [0.0, 15.0, 0.0]
    start: 3.0
    end: 4.0
environment:
  - name: table
    size: [1.6, 1.2, 0.05]
    position: [-0.3, 0.0, -0.025]
    hydroelastic: rigid
limits:
  # Near the stretched arm the joint speeds grow as 1/σ: at the default 0.5 m/s the wrist joint
  # passed its velocity limit, which the loop watchdog treats as a fault.
  task_velocity: 0.2
