"""The check against the simulation: one gain moved across the predicted sampled boundary, for a
position task and for the force task, simulated; the simulated boundary, found by bisection on
short runs, lies within 10 % of the predicted one, and inside the loop converges while beyond it
it grows (position) or oscillates without end (force).

The runs have the torque limits and the supervisor off: the check is linear, and a limit or the
watchdog would hide the growth it predicts. The position loop reads the encoders with the
velocity differentiated and filtered at 50 Hz and one tick of command delay (case3_real's
sensing on the nominal robot): with a sampled measurement the simulated delay is the robot's.
"""

import numpy as np
import pytest

from drake_prioctl.check import check_scenario
from drake_prioctl.run import simulate
from drake_prioctl.scenario_world import PushConfig
from drake_prioctl.testing import make_scenario

pytestmark = pytest.mark.slow

LINEAR = ["pushes=[]", "limits.enabled=false", "safety.enabled=false"]
SENSING = [
    "sensing.velocity=differentiated",
    "sensing.velocity_cutoff_hz=50.0",
    "sensing.command_delay_ticks=1",
]
#: A 6 ms kick on the flange: the perturbation whose decay or growth is measured.
KICK = PushConfig(
    body="lwr_7_link", point=[0, 0, 0], force=[5.0, 3.0, 2.0], start=0.0, end=0.006, ramp=0.003
)
#: Case I with the panel 2.8 cm higher, so the tool touches it within 0.1 s.
PANEL_NEAR = "environment[1].position=[-0.5378, 0.0, 0.2619]"


def _limit(scenario, name: str, what: str) -> float:
    report = check_scenario(scenario)
    (item,) = [i for i in report.items if i.name == name and i.what.startswith(what)]
    return item.limit


def _position_growth(kp: float, checked: bool = False) -> float:
    """|z| per tick of level 1's error after the kick, fitted on its peaks from 30 ms on."""
    s = make_scenario("case3", [*LINEAR, *SENSING, f"levels[0].tasks[0].kp=[{kp}]"])
    s.pushes, s.duration = [KICK], 0.25
    _, log = simulate(s, figures=False, replay=False, unchecked=not checked)
    e = np.abs(log["error_level_1"][:, 0])
    peaks = [i for i in range(30, len(e) - 1) if e[i] >= e[i - 1] and e[i] >= e[i + 1] > 0]
    return float(np.exp(np.polyfit(peaks, np.log(e[peaks]), 1)[0]))


def _force_growth(kp: float) -> float:
    """Case I's force error in contact, late against early: its largest |f̃| from 0.9 to 1.2 s
    over its largest from 0.45 to 0.6 s (above 1: it grows, or oscillates without end)."""
    s = make_scenario("case1", [*LINEAR, PANEL_NEAR, f"levels[0].tasks[0].kp=[{kp}]"])
    s.duration = 1.2
    _, log = simulate(s, figures=False, replay=False, unchecked=True)
    t, e = log["t"], np.abs(log["error_level_1"][:, 0])
    return float(e[t > 0.9].max() / max(e[(t > 0.45) & (t < 0.6)].max(), 1e-12))


def _bisect(grows, low: float, high: float, steps: int = 3) -> float:
    """The simulated boundary between a stable `low` and an unstable `high`."""
    assert grows(low) < 1.0 < grows(high)
    for _ in range(steps):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if grows(mid) < 1.0 else (low, mid)
    return 0.5 * (low + high)


def test_position_boundary_matches_the_simulation():
    """Level 1's kp of Case III on sampled sensing with one tick of delay: predicted 2.04e4 at
    kd = 60 (from the check's model, observer compensation included); 10 % inside it runs
    checked and converges, 10 % beyond it the check refuses it and, run unchecked, it grows;
    the simulated boundary is within 10 % of the prediction."""
    base = make_scenario("case3", [*LINEAR, *SENSING])
    predicted = _limit(base, "ee_xyz", "eq 24")
    assert predicted == pytest.approx(2.04e4, rel=0.01)
    assert _position_growth(0.9 * predicted, checked=True) < 1.0
    simulated = _bisect(_position_growth, 0.9 * predicted, 1.1 * predicted)
    assert abs(simulated / predicted - 1.0) < 0.1, (simulated, predicted)


def test_force_boundary_matches_the_simulation():
    """Case I's K_fp in contact: predicted 0.1255 for the held contact (the tool stuck on the
    panel by friction, the per-tick gain Λ_zz K_fp); inside it the force settles, beyond it
    it oscillates without end; the simulated boundary is within 10 % of the prediction."""
    predicted = _limit(make_scenario("case1", [*LINEAR, PANEL_NEAR]), "tip_force_z", "eq 23, held")
    assert predicted == pytest.approx(0.1255, rel=0.01)
    simulated = _bisect(_force_growth, 0.9 * predicted, 1.1 * predicted)
    assert abs(simulated / predicted - 1.0) < 0.1, (simulated, predicted)
