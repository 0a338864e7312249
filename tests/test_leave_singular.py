"""Leaving the stretched, singular q = 0 for the paper's q_d (issue 7, the shipped check
`leave_singular`)."""

import numpy as np

from drake_prioctl.run import simulate
from drake_prioctl.scenarios import load_scenario

LIMITS = np.radians([170, 120, 170, 120, 170, 120, 170])


def test_leaving_q0_starts_singular_reported_and_within_the_limits():
    """The first second of leave_singular: both levels' singular start is reported as events
    from t = 0, no torque exceeds the effort limits, the rate stays within 1 Nm/ms, nothing is
    NaN and no joint reaches its limit (joint 6, which the tasks drive toward it, is held off
    by the guard)."""
    metrics, log = simulate(
        load_scenario("leave_singular"), duration=1.0, figures=False, replay=False
    )
    events = metrics["singularity"]["events"]
    assert {e["level"] for e in events if e["start"] == 0.0} == {1, 2}
    assert metrics["limits"]["peak_applied_ratio"] <= 1.0
    assert metrics["limits"]["peak_rate_Nm_per_ms"] <= 1.0 + 1e-9
    assert np.all(np.isfinite(log["q"])) and np.all(np.isfinite(log["tau"]))
    assert float(np.max(np.abs(log["q"]) - LIMITS)) < -0.01


def test_leaving_q0_converges_to_the_paper_q_d_within_3_s():
    """Issue 7's target: from the singular start the supervisor first approaches q_d in joint
    space (a `singular_start` event at t = 0, then its release), and the tasks take over from
    there: both levels within 1 mm of their targets from t = 3 s on, with the applied torque
    and its rate within the limits."""
    metrics, log = simulate(
        load_scenario("leave_singular"), duration=3.5, figures=False, replay=False
    )
    after = log["t"] >= 3.0
    assert metrics["limits"]["peak_applied_ratio"] <= 1.0
    assert metrics["limits"]["peak_rate_Nm_per_ms"] <= 1.0 + 1e-9
    kinds = [e["kind"] for e in metrics["safety"]["events"]]
    assert kinds == ["singular_start", "release"] and metrics["safety"]["events"][0]["t"] == 0.0
    for level in (1, 2):
        error = np.linalg.norm(log[f"error_level_{level}"][after], axis=1)
        assert float(error.max()) <= 1e-3


def test_the_summary_names_the_singular_start_and_no_pushes_that_were_not_there():
    """The CLI's summary of a pushless run from a singular start: the approach mode is named
    beside the fallbacks, and no "in pushes" figure is printed for a run without pushes."""
    from drake_prioctl.analysis.summary import summary

    metrics, _ = simulate(
        load_scenario("leave_singular"), duration=1.2, figures=False, replay=False
    )
    text = summary(metrics)
    assert "0 fallbacks and the approach from a singular start" in text, text
    well = [line for line in text.splitlines() if "well-conditioned directions" in line]
    assert len(well) == 2 and not any("in pushes" in line for line in well), well
