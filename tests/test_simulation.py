"""Closed-loop simulations: the observer's accuracy and the paper's Case III."""

import copy

import numpy as np
import pytest

from drake_prioctl.run import simulate
from drake_prioctl.scenarios import load_scenario
from drake_prioctl.testing import assert_tasks_hold
from drake_prioctl.testing import simulate as run_setup


def _moving_case3(discretisation: str):
    """Case III with no pushes and a null-space target 0.3 rad away: the arm moves by itself."""
    s = load_scenario("case3")
    s.pushes = []
    s.observer.discretisation = discretisation
    s.nullspace.q_desired = list(np.asarray(s.q_initial) + [0.3, 0.0, 0.3, 0.0, 0.3, 0.0, 0.3])
    return s


@pytest.mark.parametrize("discretisation", ["trapezoidal", "momentum_balance"])
def test_observer_residual_without_push(discretisation):
    """With no push, while the arm moves through its null space, |r| stays below 1e-3 Nm."""
    metrics, log = simulate(_moving_case3(discretisation), duration=1.5)
    assert np.abs(log["v"]).max() > 0.1, "the arm should move"
    assert np.abs(log["r"]).max() < 1e-3


@pytest.mark.parametrize("discretisation", ["trapezoidal", "momentum_balance"])
def test_observer_tracks_constant_push(discretisation, constant_push_run):
    """Under a constant push, r reaches the pushes' Σ Jᵀ F within 2 % after 5/K_obs (eq 22)."""
    s = load_scenario("case3")
    s.observer.discretisation = discretisation
    _, _, relative = constant_push_run(s, start=0.2)
    assert relative.max() < 0.02


@pytest.fixture(
    scope="module",
    params=[
        pytest.param(7.0, id="through_push_B"),
        pytest.param(None, id="whole_run", marks=pytest.mark.slow),
    ],
)
def case3_runs(request):
    """Case III with and without the observer: through the far push A and the push B at the task
    point (default suite), or whole (slow)."""
    seconds = request.param or load_scenario("case3").duration
    on = run_setup("case3", seconds)
    off = run_setup("case3", seconds, overrides=["observer.compensate=false"])
    return on, off


def test_case3_tasks_stay_exact_with_observer(case3_runs):
    """Case III with the observer: under the pushes the level-1 EE error peak is ≤ 1 mm and the
    level-2 wrist error ≤ 2 mm."""
    on, _ = case3_runs
    assert_tasks_hold(on, {"ee_xyz": 1e-3, "wrist_xy": 2e-3}, during="pushes")


def test_case3_nullspace_yields_and_returns(case3_runs):
    """The far push deflects the joints in the null space; after it they return within 0.01 rad
    of q_d; a push right at the task point moves the configuration much less."""
    on = case3_runs[0].metrics
    far, at_task = on["nullspace"]["per_push"][0], on["nullspace"]["per_push"][1]
    assert far["body"] == "lwr_3_link" and at_task["body"] == "lwr_7_link"
    assert far["peak_deflection_rad"] > 0.03
    assert far["deflection_after_rad"] < 0.01
    assert at_task["peak_deflection_rad"] < 0.5 * far["peak_deflection_rad"]
    assert on["nullspace"]["final_joint_error"] < 0.01


def test_case3_observer_off_is_worse(case3_runs):
    """Without the observer compensation the peak task error is at least 3× larger."""
    on, off = case3_runs
    for name in ("ee_xyz", "wrist_xy"):
        assert off.peaks_during_pushes[name] >= 3 * on.peaks_during_pushes[name]


def test_case3_priority_audit_and_estimate(case3_runs):
    """Over the run eqs 13 and 14 hold to 1e-9, and the estimate follows the pushes."""
    on, log = case3_runs[0].metrics, case3_runs[0].log
    assert on["priority_audit"]["eq13_max_residual"] < 1e-9
    assert on["priority_audit"]["eq14_max_residual"] < 1e-9
    assert on["observer_estimate"]["peak_true"] > 5.0
    assert on["observer_estimate"]["rms_error"] < 0.1 * on["observer_estimate"]["peak_true"]
    assert np.all(np.isfinite(log["tau"]))


def test_scenario_not_mutated():
    """simulate() works on a copy: the caller's scenario is unchanged."""
    s = load_scenario("case3")
    before = copy.deepcopy(s)
    simulate(s, compensate=False, duration=0.05)
    assert s == before


def test_case3_push_yield_is_measured_from_before_each_push(case3_runs):
    """Per push, the yield is the joints' motion from just before the push: for the first push
    (from rest at q_d) it equals the deflection from q_d, and a push at the task point yields
    far less than the far one."""
    ns = case3_runs[0].metrics["nullspace"]
    far, at_task = ns["per_push"][0], ns["per_push"][1]
    assert abs(far["peak_yield_rad"] - far["peak_deflection_rad"]) < 1e-3
    assert at_task["peak_yield_rad"] < 0.5 * far["peak_yield_rad"]
    assert at_task["time_before_s"] < 4.5 <= at_task["time_before_s"] + 0.002
    assert ns["peak_push_yield"] == max(p["peak_yield_rad"] for p in ns["per_push"])
