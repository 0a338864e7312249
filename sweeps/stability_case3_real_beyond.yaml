# Beyond the stability map of case3_real: level 1 at 16x to 64x the shipped stiffness, critically
# damped, with 2 to 6 ticks of command delay, where the twin's noisy loop asks for more torque
# rate than the 1 N·m/ms limit allows. No point may end without holding its flange within 1 mm
# or a supervisor event (the loop watchdog's) within 100 ms of leaving that band.
#   drake-prioctl sweep sweeps/stability_case3_real_beyond.yaml --out out/stability_beyond
scenario: case3_real
controllers: [prioritized]
duration: 4.0
hold: {level: 1, after: 1.0, tolerance: 0.001, catch_within: 0.1}
grid:
  levels[0].tasks[0].kp, levels[0].tasks[0].kd:
    - [[14400.0], [240.0]]
    - [[28800.0], [339.4]]
    - [[57600.0], [480.0]]
  sensing.command_delay_ticks: [2, 3, 4, 6]
