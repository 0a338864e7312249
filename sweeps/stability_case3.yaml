# Stability map of Case III under the torque limits: level 1's stiffness from the shipped 900 to
# 16x, each critically damped (kd = 2 sqrt(kp)), with 0, 1 and 2 ticks of command delay. Each point
# must hold the flange within 1 mm from 1 s on (start-up and pushes), or be caught by the
# supervisor within 100 ms of leaving that band: never an oscillation that ends without an event.
#   drake-prioctl sweep sweeps/stability_case3.yaml --out out/stability_case3
scenario: case3
controllers: [prioritized]
hold: {level: 1, after: 1.0, tolerance: 0.001, catch_within: 0.1}
grid:
  levels[0].tasks[0].kp, levels[0].tasks[0].kd:
    - [[900.0], [60.0]]
    - [[1800.0], [84.85]]
    - [[3600.0], [120.0]]
    - [[7200.0], [169.7]]
    - [[14400.0], [240.0]]
  sensing.command_delay_ticks: [0, 1, 2]
