"""Baseline controllers, run in the same harness as the prioritized controller–observer.

`drake_prioctl.scenarios.CONTROLLERS` lists what a scenario's `controller:` field accepts. The
per-tick math of every baseline is in `laws.py` (numpy only); the LeafSystems that call it are in
`operational_space.py`, `impedance.py` and `joint_pd_id.py`; `monitor.py` measures the task errors
the same way for all; `diagram.py` wraps them as a Diagram with the controller's ports. No
baseline reads the momentum observer.
"""
