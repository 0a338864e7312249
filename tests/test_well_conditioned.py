"""The error along a level's well-conditioned directions (issue 7's "exact along its healthy
directions", as a metric), and singular_reach at 1.0 of the reach against it."""

import numpy as np
import pytest

from drake_prioctl.analysis.conditioning import healthy_projector, well_conditioned_errors
from drake_prioctl.builder import make_tasks
from drake_prioctl.models import make_model_plant
from drake_prioctl.overrides import apply_overrides, parse_assignment
from drake_prioctl.run import simulate
from drake_prioctl.scenarios import load_scenario, resolved

FULL_REACH = "levels[0].tasks[0].target=[-0.86002,0.0,0.4279]"


def test_healthy_projector_keeps_the_directions_above_the_threshold():
    """With J̄ M⁻¹ J̄ᵀ = U diag(λ) Uᵀ, the projector keeps exactly the eigenvectors whose
    √(λ / λ_max) clears the threshold, and drops the others."""
    rng = np.random.default_rng(7)
    U, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    Linv = U @ np.diag([1.0, 0.04**2, 0.2**2]) @ U.T  # relative σ 1, 0.04, 0.2
    P = healthy_projector(Linv, Linv, 0.05)
    np.testing.assert_allclose(P, U[:, [0, 2]] @ U[:, [0, 2]].T, atol=1e-12)
    np.testing.assert_allclose(healthy_projector(Linv, Linv, 0.03), np.eye(3), atol=1e-12)


def test_well_conditioned_error_drops_only_the_stretched_direction():
    """At the arm stretched to 0.9995 of its reach (level 1 at σ ≈ 0.01), an error along the
    singular direction of J M⁻¹ Jᵀ is not counted, while an error along a healthy direction is
    returned unchanged; at q_d (σ well above the threshold) every error counts."""
    s = resolved(load_scenario("singular_reach"))
    model = make_model_plant(robot=s.robot, time_step=s.time_step, tool=s.tool)
    levels = make_tasks(model, s)
    stretched = np.array([0.0, 0.3, 0.0, -0.03, 0.0, 0.2, 0.0])
    context = model.CreateDefaultContext()
    model.SetPositions(context, stretched)
    J = levels[0][0].jacobian(model, context)
    lam, U = np.linalg.eigh(J @ np.linalg.solve(model.CalcMassMatrix(context), J.T))
    assert np.sqrt(lam[0] / lam[-1]) < 0.05 < np.sqrt(lam[1] / lam[-1])
    errors = np.array([1e-2 * U[:, 0], 1e-3 * U[:, 1], 1e-2 * U[:, 0] + 1e-3 * U[:, 2]])
    q = np.array([stretched, stretched, s.q_initial])
    measured = well_conditioned_errors(model, levels, q, [errors], 0.05, 0.01, which=[0])
    out = measured.errors[0]
    assert list(measured.directions[0]) == [2, 2, 3]
    np.testing.assert_allclose(out[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(out[1], errors[1], atol=1e-12)
    np.testing.assert_allclose(out[2], errors[2], atol=1e-12)


def _full_reach_metrics(duration: float | None) -> dict:
    scenario = apply_overrides(load_scenario("singular_reach"), [parse_assignment(FULL_REACH)])
    metrics, log = simulate(scenario, duration=duration, figures=False, replay=False)
    assert np.all(np.isfinite(log["tau"])) and np.all(np.isfinite(log["q"]))
    assert metrics["limits"]["peak_demand_ratio"] <= 1.0
    assert metrics["limits"]["peak_applied_ratio"] <= 1.0
    assert metrics["singularity"]["events"]
    return metrics


def _level_1(metrics: dict) -> dict:
    (entry,) = [e for e in metrics["singularity"]["well_conditioned_error"] if e["level"] == 1]
    return entry


@pytest.mark.slow
def test_full_reach_keeps_level_1_exact_along_its_healthy_directions():
    """Issue 7's last "Done when": singular_reach with the target at 1.0 of the reach stays
    within the limits, reports its singular levels, and keeps level 1 within 1 mm along its
    well-conditioned directions from the push on (and through it) — the metric of metrics.json."""
    entry = _level_1(_full_reach_metrics(None))
    assert entry["peak_after_approach"] <= 1e-3
    assert entry["peak_during_pushes"] <= 1e-3
    assert entry["settled_s"] is not None and entry["settled_s"] <= 3.0


def test_full_reach_level_1_is_settled_before_the_push():
    """singular_reach at 1.0 of the reach, up to the push (short): within the limits, the
    singularity reported, and level 1 within 1 mm along its well-conditioned directions from
    2.5 s on (the scenario approaches at 0.2 m/s, so that the wrist stays within its velocity
    limit) — where the posture spring, pulling the dropped direction toward q_d, swung it
    10 mm."""
    entry = _level_1(_full_reach_metrics(3.0))
    assert entry["settled_s"] is not None and entry["settled_s"] <= 2.5


def test_lost_rank_command_is_weighted_by_w_to_the_fourth_and_identity_when_healthy():
    """lost_rank_command: a healthy level's command is unchanged (B = J̄ M⁻¹ J̄ᵀ Λ̄ = I), and a
    level that all but loses a row to the level above has its command scaled by w⁴ along each
    eigenvector of J̄ M⁻¹ J̄ᵀ, w the singularity handling's weight of that direction."""
    from drake_prioctl.controller.hierarchy import prioritize
    from drake_prioctl.controller.level_inertia import singular_weights
    from drake_prioctl.controller.task_level import lost_rank_command

    rng = np.random.default_rng(11)
    B = rng.standard_normal((7, 7))
    M = B @ B.T + 7 * np.eye(7)
    J1, J2 = rng.standard_normal((3, 7)), rng.standard_normal((2, 7))
    command = rng.standard_normal(2)
    healthy = prioritize(M, [J1, J2], sigma_start=0.05, sigma_end=0.01).levels[1]
    np.testing.assert_allclose(lost_rank_command(healthy, command), command, atol=1e-9)
    J2[1] = J1[0] + 0.02 * J2[1]  # level 2's second row nearly in level 1's span
    level = prioritize(M, [J1, J2], sigma_start=0.05, sigma_end=0.01).levels[1]
    assert level.singular_damping is not None
    lam, U = np.linalg.eigh(level.Jbar_Minv @ level.Jbar.T)
    top = np.linalg.eigvalsh(J2 @ np.linalg.solve(M, J2.T)).max()
    w = singular_weights(np.sqrt(lam / top), 0.05, 0.01)
    assert 0.0 < w.min() < 1.0 == w.max()  # one direction in the blend, one healthy
    expected = U @ (w**4 * (U.T @ command))
    np.testing.assert_allclose(lost_rank_command(level, command), expected, atol=1e-9)
