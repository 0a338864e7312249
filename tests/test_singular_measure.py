"""The per-level conditioning measure and the directions no level holds (issue 7)."""

import numpy as np

from drake_prioctl.controller.hierarchy import prioritize
from drake_prioctl.controller.level_inertia import task_scales, uncovered


def _spd(n: int, rng) -> np.ndarray:
    A = rng.standard_normal((n, n))
    return A @ A.T + n * np.eye(n)


def test_relative_sigma_of_a_mixed_level_does_not_depend_on_units():
    """A level stacking a 3-row task and a 2-row task: with `blocks`, its relative σ and its Λ̄
    are the same whether the second task is in metres or millimetres (rows × 1000); without
    `blocks` the σ changes with the units, which is the defect being fixed."""
    rng = np.random.default_rng(3)
    M = _spd(7, rng)
    J1 = rng.standard_normal((5, 7))
    J1[3:] *= 0.1  # a second task much "smaller" in its units
    mm = J1.copy()
    mm[3:] *= 1000.0
    kw = dict(sigma_start=0.9, sigma_end=0.5, blocks=[(3, 2)])
    a, b = prioritize(M, [J1], **kw), prioritize(M, [mm], **kw)
    assert abs(a.levels[0].sigma - b.levels[0].sigma) < 1e-9
    plain = [prioritize(M, [J], sigma_start=0.9, sigma_end=0.5).levels[0].sigma for J in (J1, mm)]
    assert abs(plain[0] - plain[1]) > 1e-3


def test_scaling_leaves_a_healthy_level_exact():
    """Away from singularities the scaled measure changes nothing: Λ̄ = (J M⁻¹ Jᵀ)⁻¹ with or
    without `blocks`."""
    rng = np.random.default_rng(4)
    M = _spd(7, rng)
    J = rng.standard_normal((5, 7))
    h = prioritize(M, [J], sigma_start=0.01, sigma_end=0.001, blocks=[(3, 2)])
    assert np.allclose(h.levels[0].Lambda, np.linalg.inv(J @ np.linalg.solve(M, J.T)))


def test_task_scales_make_each_block_unit_size():
    """task_scales: after scaling, the mean of each task's diag(J M⁻¹ Jᵀ) is 1."""
    raw = np.array([4.0, 4.0, 4.0, 0.01, 0.03])
    s = task_scales(raw, (3, 2))
    assert np.allclose(s[:3], 0.5) and np.isclose(np.mean(raw[3:] * s[3:] ** 2), 1.0)


def test_uncovered_is_zero_when_healthy_and_free_of_the_healthy_directions_when_singular():
    """With healthy levels the levels span the joint space (eqs 14–15): nothing is uncovered.
    With a level that lost a direction, the uncovered torque is non-zero and moves none of the
    kept directions of any level (Λ̄_i J̄_i M⁻¹ τ ≈ 0), to the O(δ²) ≈ 4e-6 of the damped
    null-space basis that a rank-deficient stack uses."""
    rng = np.random.default_rng(5)
    M = _spd(7, rng)
    J1, J2 = rng.standard_normal((3, 7)), rng.standard_normal((2, 7))
    tau = rng.standard_normal(7)
    healthy = prioritize(M, [J1, J2], sigma_start=0.01, sigma_end=0.001)
    assert np.linalg.norm(uncovered(healthy, tau)) < 1e-10 * np.linalg.norm(tau)
    J2[1] = J1[0] + 1e-4 * J2[1]  # level 2 all but loses a row to level 1
    singular = prioritize(M, [J1, J2], sigma_start=0.05, sigma_end=0.01)
    assert singular.levels[1].singular_damping is not None
    lost = uncovered(singular, tau)
    assert np.linalg.norm(lost) > 1e-3 * np.linalg.norm(tau)
    for level in singular.levels:
        moved = level.Lambda @ (level.Jbar_Minv @ lost)
        assert np.linalg.norm(moved) < 5e-5 * np.linalg.norm(tau)


def test_protect_levels_keeps_strict_priority_and_is_identity_when_healthy():
    """protect_levels removes a torque's effect on the levels above (J̄_1 M⁻¹ τ' = 0 for any τ),
    and leaves a lower level's or the null space's torque unchanged when every level is healthy
    (eq 14 already holds), over random stacks."""
    from drake_prioctl.controller.hierarchy import prioritize
    from drake_prioctl.controller.level_inertia import protect_levels

    rng = np.random.default_rng(3)
    for _ in range(20):
        B = rng.standard_normal((7, 7))
        M = B @ B.T + 7 * np.eye(7)
        h = prioritize(M, [rng.standard_normal((3, 7)), rng.standard_normal((2, 7))])
        tau = rng.standard_normal(7)
        protected = protect_levels(h, tau, 1)
        assert np.abs(h.levels[0].Jbar_Minv @ protected).max() < 1e-10 * np.abs(tau).max()
        lower = h.levels[2].Jbar.T @ rng.standard_normal(2)  # a null-space torque
        np.testing.assert_allclose(protect_levels(h, lower, 2), lower, atol=1e-10)
