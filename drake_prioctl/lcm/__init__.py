"""The controller and the simulated robot over Drake's LCM iiwa protocol (docs/real_robot.md).

It sits above controller/ and world/, as builder.py does: the drive wraps PrioritizedController,
the station wraps SimulatedRobot, and neither of those knows LCM.
"""
