"""Baseline controllers, run in the same harness as the prioritized controller–observer.

`CONTROLLERS` lists what a scenario's `controller:` field accepts. The per-tick math of every
baseline is in `laws.py` (numpy only); the LeafSystems that call it are in `operational_space.py`,
`impedance.py` and `joint_pd_id.py`; `monitor.py` measures the task errors the same way for all.
No baseline reads the momentum observer.
"""

#: The controllers a scenario can select; "prioritized" is this package's (eqs 6–26).
CONTROLLERS = ("prioritized", "osc", "osc_strict", "impedance", "joint_pd_id")

__all__ = ["CONTROLLERS"]
