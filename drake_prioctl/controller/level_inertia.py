"""Λ̄_i of one level (eq 11), plain, damped (Remark 4) or near a singularity (Remark 3), and the
measures that read it: each level's relative σ, the share of control kept in a direction near a
singularity, and the parts of a torque that no level, or no higher level, acts on.

`uncovered` and `protect_levels` take a `hierarchy.Hierarchy`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from drake_prioctl.controller.bases import inverse
from drake_prioctl.errors import HierarchyError


def task_scales(raw_diag: np.ndarray, sizes: Sequence[int]) -> np.ndarray:
    """Per row of a level, 1 / √(mean of diag(J_t M⁻¹ J_tᵀ) over its task t's rows), (n_i,).

    `raw_diag` is diag(J_i M⁻¹ J_iᵀ) of the level's raw Jacobian, `sizes` its tasks' row
    counts. Scaling the rows by it makes each task's block unit-size in the metric M⁻¹, so the
    level's relative σ compares directions, not units. If Λ̂ is the Λ̄ of the scaled rows S J,
    that of J is S Λ̂ S (Λ̄ = (J̄ M⁻¹ J̄ᵀ)⁻¹): the healthy directions are unchanged by it.
    """
    out = np.empty_like(raw_diag)
    start = 0
    for size in sizes:
        block = raw_diag[start : start + size]
        mean = float(block.mean())
        out[start : start + size] = 1.0 / math.sqrt(mean) if mean > 0.0 else 1.0
        start += size
    return out


def uncovered(hierarchy, tau: np.ndarray) -> np.ndarray:
    """The part of the joint torque `tau` (n,) that no level of `hierarchy` acts on:
    τ − Σ_i J̄_iᵀ Λ̄_i J̄_i M⁻¹ τ over the task levels and the null-space level.

    When every level is healthy the levels together span the joint space (eqs 14–15) and this
    is zero (to rounding). Near a singularity the singularity handling takes directions out of
    a level (Λ̄_i has no weight on them) and the null-space basis of a rank-deficient stack is
    the damped one, whose fixed size cannot hold the directions the level lost: those motions
    are then in no level at all. The torque returned acts there only (its effect on the healthy
    directions of every level is J̄_i M⁻¹ of it, zero by eq 14), so a controller can give them
    an impedance instead of leaving them free.
    """
    out = tau.copy()
    for level in hierarchy.levels:
        out -= level.Jbar.T @ (level.Lambda @ (level.Jbar_Minv @ tau))
    return out


def protect_levels(hierarchy, tau: np.ndarray, upto: int) -> np.ndarray:
    """`tau` (n,) with its effect on task levels 1..`upto` removed: for each of them in turn,
    τ ← τ − J̄_jᵀ Λ̄_j J̄_j M⁻¹ τ (the dynamically consistent null-space projector of level j).

    When every level is healthy, a lower level's torque already has no effect on the levels
    above (eq 14) and this changes nothing (to rounding). Near a singularity the null-space basis
    of the rank-deficient stack is the damped one, eqs 13–14 hold only approximately, and the
    torques of the lower levels and of the null space leak into the higher levels' healthy
    directions (`singular_reach` at 1.0 of the reach: docs/measurements.md). Projecting
    restores strict priority along the directions the higher levels still control; their
    singular directions carry no weight in Λ̄_j and are left to the lower terms.
    """
    out = np.array(tau, dtype=float)
    for level in hierarchy.levels[:upto]:
        out -= level.Jbar.T @ (level.Lambda @ (level.Jbar_Minv @ out))
    return out


def singular_weights(sigma: np.ndarray, start: float, end: float) -> np.ndarray:
    """The share w ∈ [0, 1] of task control kept in a direction of relative σ `sigma`.

    1 above `start`, 0 below `end`, and a C¹ smoothstep between, so that the torque is continuous
    as a direction becomes singular (Remark 4; cf. the blending of SAI2's SingularityHandler).
    """
    x = np.clip((sigma - end) / (start - end), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def lambda_singular(Linv, J, M_inv, start, end):
    """Λ̄ that acts only on the healthy directions of a level: (Λ̄, σ, D, near_singular).

    The cheap bound of `_lambda` decides first: if even the lower bound
    √(1 / (tr(Linv⁻¹) tr(J M⁻¹ Jᵀ))) of the relative σ_min clears `start`, Λ̄ = Linv⁻¹ exactly and
    that bound is returned as σ (no eigen-decomposition: the per-tick cost stays one small
    inverse). Otherwise Linv = U diag(λ) Uᵀ and Λ̄ = U diag(w/λ) Uᵀ with the weights of
    `singular_weights` on σ_k = √(λ_k / λ_max(J M⁻¹ Jᵀ)): the healthy directions stay exact, the
    singular ones leave the task smoothly and are handed to the joint damping D.
    """
    tr_raw = Linv.trace() if J is None else float(np.vdot(np.dot(J, M_inv), J))
    Lam = inverse(Linv)
    bound = tr_raw * Lam.trace()
    if bound > 0.0 and math.isfinite(bound) and bound <= 1.0 / (start * start):
        return Lam, 1.0 / math.sqrt(bound), None, False
    if tr_raw <= 0.0 or not np.isfinite(Linv).all():
        k = Linv.shape[0]
        return np.zeros((k, k)), 0.0, np.zeros((k, k)), True
    lam, U = np.linalg.eigh(Linv)
    top = (
        float(lam.max())
        if J is None
        else float(np.linalg.eigvalsh(np.dot(np.dot(J, M_inv), J.T)).max())
    )
    sig = np.sqrt(np.clip(lam, 0.0, None) / top)
    w = singular_weights(sig, start, end)
    inv_lam = np.divide(w, lam, out=np.zeros_like(lam), where=w > 0.0)
    Lam = np.dot(U * inv_lam, U.T)
    singular = bool((w < 1.0).any())
    # D is exactly 0 when every weight is 1 (the bound was merely loose): None then, so the
    # controllers' singular-only terms (`protect_levels`, `uncovered`) run only when it acts.
    D = np.dot(U * ((1.0 - w) / top), U.T) if singular else None
    return Lam, float(sig.min()), D, singular


def damped_lambda(Linv, J, M_inv, level, damping, rank_tol):
    """Λ̄ = (Linv [+ δ²I])⁻¹ and whether the level is numerically rank-deficient.

    ``Linv`` = J̄_i M⁻¹ J̄_iᵀ (n_i, n_i); ``J`` = J_i is the level's raw Jacobian, or None for
    level 1 (where J̄_1 = J_1). The level is rank-deficient when
    σ_min(J̄_i M⁻¹ J̄_iᵀ) / σ_max(J_i M⁻¹ J_iᵀ) < rank_tol: for level 1 that is the inverse
    condition number of J_1 M⁻¹ J_1ᵀ; for lower levels it also catches rows lost to the
    projection (J̄_i M⁻¹ J̄_iᵀ ⪯ J_i M⁻¹ J_iᵀ, so the ratio is ≤ 1). Cheap bound first:
    σ_min(Linv) ≥ 1 / tr(Linv⁻¹) and σ_max(J_i M⁻¹ J_iᵀ) ≤ tr(J_i M⁻¹ J_iᵀ); the eigenvalues are
    computed only when the bound does not already clear ``rank_tol``.
    """
    k = Linv.shape[0]
    tr_raw = Linv.trace() if J is None else float(np.vdot(np.dot(J, M_inv), J))
    if damping > 0.0:
        d2 = damping * damping
        Lam = inverse(Linv + d2 * np.eye(k))  # (k, k)
        # λ_min(Linv) ≥ 1/tr((Linv + δ²I)⁻¹) - δ²
        if tr_raw > 0.0 and (1.0 / Lam.trace() - d2) >= rank_tol * tr_raw:
            return Lam, False
        return Lam, relative_sigma_min(Linv, J, M_inv) < rank_tol
    Lam = inverse(Linv)  # (k, k), NaN if singular
    bound = tr_raw * Lam.trace()
    if bound > 0.0 and 1.0 / bound >= rank_tol:  # False for NaN
        return Lam, False
    ratio = relative_sigma_min(Linv, J, M_inv)
    if ratio < rank_tol or not np.isfinite(Lam).all():
        ref = "the largest" if J is None else f"the largest of J_{level} M⁻¹ J_{level}ᵀ"
        raise HierarchyError(
            f"level {level}: J̄_{level} M⁻¹ J̄_{level}ᵀ ({k}x{k}) is rank-deficient: its smallest "
            f"singular value relative to {ref} is {ratio:.3g} < rank_tol={rank_tol:g}; the rows "
            f"of level {level} are dependent on each other or on higher-priority levels "
            f"(Remark 3). Pass damping > 0 (Remark 4) to use damped least squares"
        )
    return Lam, False


def relative_sigma_min(Linv, J, M_inv) -> float:
    """σ_min(Linv) / σ_max(J M⁻¹ Jᵀ) (J None: of Linv itself); 0 when not finite or all zero."""
    if not np.isfinite(Linv).all():
        return 0.0
    ev = np.abs(np.linalg.eigvalsh(Linv))
    top = float(ev.max()) if J is None else float(np.linalg.eigvalsh(J @ M_inv @ J.T).max())
    return float(ev.min()) / top if top > 0.0 else 0.0
