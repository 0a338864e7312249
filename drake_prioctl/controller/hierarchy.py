"""The prioritized task hierarchy of Karami et al. (2019), eqs 6-15, for any number of levels.

Given the joint-space inertia M (n, n) and the Jacobians J_1 .. J_{l-1} of the task levels
(level i is (n_i, n) and may stack several tasks; level 1 has the highest priority),
:func:`prioritize` returns, for every level, the projected Jacobian J̄_i (eq 6), its dynamically
consistent generalized inverse J̄_i^# and the level inertia Λ̄_i (eq 11), and optionally the time
derivative J̄̇_i used by the bias term J̄̇_i q̇ of the torque law (eq 19). The null space of all
the tasks is the last level l, with n_l = n - Σ_{i<l} n_i coordinates v = J̄_l q̇.

Per level (Z_{i-1} spans the null space of the higher-priority levels, rows are basis vectors)::

    J̄_1   = J_1                                            # (n_1, n)
    J̄_i   = J_i Z_{i-1}ᵀ (Z_{i-1} M Z_{i-1}ᵀ)⁻¹ Z_{i-1} M   # (n_i, n), i = 2 .. l-1   eq 6
    Λ̄_i   = (J̄_i M⁻¹ J̄_iᵀ)⁻¹                              # (n_i, n_i)               eq 11
    J̄_i^# = M⁻¹ J̄_iᵀ Λ̄_i                                  # (n, n_i)                 eq 11
    J̄_l   = (Z M Zᵀ)⁻¹ Z M,  J̄_l^# = Zᵀ,  Λ̄_l = Z M Zᵀ    # Z = Z_{l-1}, eqs 6, 11

Readings of the paper relied on here (the source is an OCR in which some equations are damaged;
these readings were checked by derivation and numerically):

* Eq 14 has lost its indices; it is the dynamic consistency between *different* levels,
  J̄_i M⁻¹ J̄_jᵀ = 0 for i ≠ j. Together with eq 13 (strict priority, J_aug,i-1 J̄_i^# = 0)
  it gives eq 15: J_aug⁻¹ = [J̄_1^# … J̄_l^#] with J_aug = [J̄_1; …; J̄_l] (n, n).
* The last level has no Jacobian of its own: J̄_l = (Z M Zᵀ)⁻¹ Z M and J̄_l^# = Zᵀ (eq 11), so
  its inertia in the sense of eq 4 is Λ̄_l = (J̄_l M⁻¹ J̄_lᵀ)⁻¹ = Z M Zᵀ, and v = J̄_l q̇ are the
  null-space velocities of eq 10.
* Z_i, the null-space bases, and their derivatives: see `drake_prioctl.controller.bases`.

**Singular levels and damping (Remarks 3, 4).** A level whose rows depend on each other or on
higher levels makes J̄_i M⁻¹ J̄_iᵀ singular and raises :class:`HierarchyError`, unless
``damping`` δ > 0: then Λ̄_i = (J̄_i M⁻¹ J̄_iᵀ + δ² I)⁻¹ (damped least squares) and, for a
rank-deficient stack, Z uses the damped block (A1ᵀA1 + δ²I)⁻¹A1ᵀA2; see :func:`prioritize`.

Everything is numpy; M⁻¹ is computed once and only small inverses are taken.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from drake_prioctl.controller.bases import (
    ERRSTATE,
    as_matrix,
    basis_dot,
    check_columns,
    check_method,
    inverse,
    ott_basis,
    svd_basis,
)
from drake_prioctl.controller.level_inertia import (
    damped_lambda,
    lambda_singular,
    task_scales,
)
from drake_prioctl.errors import HierarchyError

__all__ = ["Hierarchy", "Level", "prioritize"]


@dataclasses.dataclass(frozen=True, eq=False)
class Level:
    """One level of the hierarchy: a task level (i < l) or the null-space level (i = l).

    The arrays are shared, not copied: treat them as read-only.
    """

    Jbar: np.ndarray  # (n_i, n)   J̄_i, eq 6
    Jbar_pinv: np.ndarray  # (n, n_i)   J̄_i^#, eq 11 (Zᵀ for the null-space level)
    Lambda: np.ndarray  # (n_i, n_i) Λ̄_i = (J̄_i M⁻¹ J̄_iᵀ)⁻¹ (Z M Zᵀ for the null-space level)
    Jbar_dot: np.ndarray | None  # (n_i, n)   dJ̄_i/dt, None when no derivatives were given
    Jbar_Minv: np.ndarray  # (n_i, n)   J̄_i M⁻¹ = Λ̄_i⁻¹ J̄_i^#ᵀ (observer compensation, eqs 23-25)
    # Relative σ_min of the level, √(λ_min(J̄_i M⁻¹ J̄_iᵀ) / λ_max(J_i M⁻¹ J_iᵀ)): exact when the
    # singularity handling looked closer, else a lower bound (see `singular_weights`).
    sigma: float = 1.0
    # With singularity handling, near a singularity: D = U diag(1 − w) Uᵀ / λ_max (n_i, n_i), the
    # metric of the joint damping that replaces the task in its singular directions; else None.
    singular_damping: np.ndarray | None = None

    @property
    def dim(self) -> int:
        """n_i, the number of coordinates of this level."""
        return self.Jbar.shape[0]


@dataclasses.dataclass(frozen=True, eq=False)
class Hierarchy:
    """The result of :func:`prioritize` (eqs 6-15).

    ``levels`` holds the l-1 task levels in priority order and then the null-space level;
    ``Z[i-1]`` is Z_i (n - Σ_{j≤i} n_j, n), the null-space basis of levels 1..i (eq 8), and
    ``Z[-1]`` = Z_{l-1} is the null-space basis of all tasks; ``columns[i-1]`` is the Ott split
    used for Z_i (the columns forming A1, sorted; empty for ``method="svd"``): pass ``columns``
    back to :func:`prioritize` at the next step to keep Z continuous.
    """

    levels: tuple[Level, ...]  # l-1 task levels, then the null-space level
    Z: tuple[np.ndarray, ...]  # Z_1 .. Z_{l-1}, each (n - Σ_{j≤i} n_j, n)
    columns: tuple[tuple[int, ...], ...]  # Ott split of each Z_i (() for svd)
    M_inv: np.ndarray  # (n, n)
    method: str = "ott"

    @property
    def nullspace(self) -> Level:
        """The null-space level l: J̄_l = (Z M Zᵀ)⁻¹ Z M, J̄_l^# = Zᵀ, Λ̄_l = Z M Zᵀ (eqs 6, 11)."""
        return self.levels[-1]

    @property
    def tasks(self) -> tuple[Level, ...]:
        """The task levels 1 .. l-1 in priority order."""
        return self.levels[:-1]

    def J_aug(self) -> np.ndarray:
        """J_aug,l = [J̄_1; …; J̄_l] (n, n), eqs 7 and 9."""
        return np.concatenate([lv.Jbar for lv in self.levels], axis=0)

    def J_aug_inv(self) -> np.ndarray:
        """[J̄_1^# … J̄_l^#] (n, n), which equals J_aug⁻¹ by eq 15 (without damping)."""
        return np.concatenate([lv.Jbar_pinv for lv in self.levels], axis=1)

    def J_aug_dot(self) -> np.ndarray:
        """dJ_aug/dt = [J̄̇_1; …; J̄̇_l] (n, n), as used in eq 16; needs the derivatives."""
        if any(lv.Jbar_dot is None for lv in self.levels):
            raise HierarchyError(
                "J_aug_dot: the hierarchy was computed without derivatives; "
                "pass M_dot and jacobian_dots to prioritize"
            )
        return np.concatenate([lv.Jbar_dot for lv in self.levels], axis=0)

    def compensation(self, r: np.ndarray) -> tuple[np.ndarray, ...]:
        """Λ̄_i⁻¹ J̄_i^#ᵀ r = J̄_i M⁻¹ r for every level (eqs 20, 23-25).

        ``r`` (n,) is a generalized force (e.g. the momentum-observer residual of eq 21); the
        result holds one (n_i,) vector per level, null-space level last. Each is one
        (n_i, n) @ (n,) product with the stored ``Level.Jbar_Minv``.
        """
        return tuple(lv.Jbar_Minv @ r for lv in self.levels)

    def mu_bar(self, Cv: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
        """μ̄_i = J̄_i^#ᵀ C q̇ − Λ̄_i J̄̇_i q̇ for every level (eq 4 with J̄_i, J̄_i^#; eq 18).

        ``Cv`` (n,) is C(q, q̇) q̇ and ``v`` (n,) is q̇; needs the derivatives (``Jbar_dot``). For
        the null-space level J̄_l^# = Zᵀ gives μ̄_l v = Z C q̇ − Λ̄_l J̄̇_l q̇, the term eq 26
        cancels. The torque law of eq 19 compensates C q̇ in full, so the controller itself
        needs μ̄_i only through that reading; this is for analysis (eq 36) and for users who
        write other laws.
        """
        out = []
        for i, lv in enumerate(self.levels):
            if lv.Jbar_dot is None:
                raise HierarchyError(
                    f"level {i + 1}: mu_bar needs Jbar_dot: call prioritize with M_dot and "
                    "jacobian_dots (and nullspace_dot=True for the null-space level)"
                )
            out.append(lv.Jbar_pinv.T @ Cv - lv.Lambda @ (lv.Jbar_dot @ v))
        return tuple(out)


# ----------------------------------------------------------------------------------------------
# The hierarchy
# ----------------------------------------------------------------------------------------------


def prioritize(
    M: np.ndarray,
    jacobians: Sequence[np.ndarray],
    *,
    M_dot: np.ndarray | None = None,
    jacobian_dots: Sequence[np.ndarray] | None = None,
    columns: Sequence[Sequence[int] | None] | None = None,
    method: str = "ott",
    damping: float = 0.0,
    rank_tol: float = 1e-10,
    reselect_condition: float = 1e3,
    nullspace_dot: bool = True,
    check: bool = True,
    sigma_start: float = 0.0,
    sigma_end: float = 0.0,
    blocks: Sequence[Sequence[int]] | None = None,
) -> Hierarchy:
    """The prioritized hierarchy of eqs 6-15 for task levels J_1 .. J_{l-1} plus the null space.

    Args:
        M: joint-space inertia (n, n), symmetric positive definite.
        jacobians: J_1 .. J_{l-1}, level i of shape (n_i, n), highest priority first
            (stack the tasks that share a level). Σ n_i ≤ n - 1.
        M_dot, jacobian_dots: dM/dt (n, n) and dJ_i/dt (n_i, n). Give both to get
            ``Level.Jbar_dot`` (the caller forms the bias J̄̇_i q̇ of eq 19); None skips it.
        columns: the Ott split of each Z_i, i = 1..l-1, e.g. ``previous.columns``; an entry
            None or () (or the whole argument None) chooses the split with
            :func:`choose_columns`. Ignored by ``method="svd"``.
        method: "ott" (continuous, eq 8 via Ott 2008) or "svd" (orthonormal, not continuous).
        damping: δ ≥ 0. With δ > 0, Λ̄_i = (J̄_i M⁻¹ J̄_iᵀ + δ² I)⁻¹ (damped least squares,
            Remark 4) and a rank-deficient level is accepted instead of raising. Dynamic
            consistency then holds only approximately: strict priority (eq 13) and the
            decoupling between levels (eq 14) still hold exactly, as they depend on Z only, but
            Λ̄_i is no longer the level's inertia and J̄_i J̄_i^# = Λ̄_i⁻¹(δ=0) Λ̄_i ≠ I, so eq 15
            and the level's own closed loop (eqs 18, 20) are approximate. If the stack of
            levels 1..i is itself rank-deficient, Z_i then uses the damped block
            (A1ᵀA1 + δ²I)⁻¹A1ᵀA2, and J_aug,i Z_iᵀ = 0 (hence eqs 13, 14) becomes approximate too;
            with ``method="svd"`` Z_i then spans an arbitrary (n - Σ n_j)-dimensional part of
            the larger null space, which may jump from call to call: prefer "ott" there.
        rank_tol: level i is rank-deficient when σ_min(J̄_i M⁻¹ J̄_iᵀ) / σ_max(J_i M⁻¹ J_iᵀ)
            is below this (for level 1: the inverse condition number of J_1 M⁻¹ J_1ᵀ).
        check: validate the arguments (shapes, finiteness, the split, dimensions). A caller that
            validated its set-up once and passes arrays of the same shapes every tick (the
            controller's TaskHierarchy) may pass False to save about half the time; singular
            inverses and rank-deficient levels are still detected.
        nullspace_dot: with derivatives, also compute J̄̇_l of the null-space level; a
            controller that needs only the task-level biases (eq 26 needs none) saves the
            derivative of Z_{l-1} with False, and then ``levels[-1].Jbar_dot`` is None.
        sigma_start, sigma_end: singularity handling (0 = off). A level's direction whose
            relative σ (√ of the eigenvalue of J̄_i M⁻¹ J̄_iᵀ over the largest of J_i M⁻¹ J_iᵀ)
            falls below ``sigma_start`` leaves the task smoothly, and is gone below ``sigma_end``
            (`singular_weights`); `Level.singular_damping` then says where the controller damps
            instead, and `Level.sigma` reports the level's relative σ_min. Nothing raises: a
            rank-deficient level is handled, not refused. Its stack's Z uses the damped Ott block
            with δ = 0.2 ``sigma_end`` (relative), so eq 13 holds to O(δ²) there and exactly
            elsewhere.
        blocks: per level, the row counts of its tasks (e.g. (3, 2): an orientation task and a
            position task). With the singularity handling, each task's rows are first scaled
            to a unit mean of diag(J_t M⁻¹ J_tᵀ) (`task_scales`), so that the relative σ of a
            level mixing tasks does not depend on their units (rad against m); a level of one
            task is unchanged by it. None: no scaling.
        reselect_condition: re-choose a given Ott split when its A1 has condition number
            ‖A1‖_F ‖A1⁻¹‖_F above this (the new split is kept only if it is better
            conditioned). Z then jumps to another basis of the same null space: the null-space
            coordinates v jump; J̄_i, Λ̄_i, J̄_i^# of the task levels do not change.

    Returns:
        :class:`Hierarchy` with ``levels`` = (task levels 1..l-1, null-space level l).

    Raises:
        HierarchyError: naming the argument/level: non-finite input, wrong shapes, tasks using
            all n degrees of freedom, rank-deficient level (without damping).
    """
    if not check:
        with np.errstate(**ERRSTATE):
            return _hierarchy(
                M,
                jacobians,
                M_dot,
                jacobian_dots,
                list(columns) if columns is not None else [None] * len(jacobians),
                method,
                float(damping),
                rank_tol,
                reselect_condition,
                nullspace_dot,
                sigma_start,
                sigma_end,
                blocks,
            )
    check_method(method)
    M = as_matrix(M, "M")
    n = M.shape[0]
    if M.shape != (n, n):
        raise HierarchyError(f"M: expected a square (n, n) inertia matrix, got shape {M.shape}")
    if type(jacobians) not in (list, tuple) and (
        isinstance(jacobians, np.ndarray) or not isinstance(jacobians, Sequence)
    ):
        raise HierarchyError(
            "jacobians: expected a sequence (list/tuple) of (n_i, n) arrays, one per level, "
            f"got {type(jacobians).__name__}"
        )
    n_levels = len(jacobians)  # l - 1
    if n_levels == 0:
        raise HierarchyError("jacobians: expected at least one task level, got none")
    Js = []
    for i, J in enumerate(jacobians):
        J = as_matrix(J, "jacobians[{}] (level {})", i, i + 1)
        if J.shape[1] != n or J.shape[0] == 0:
            raise HierarchyError(
                f"jacobians[{i}] (level {i + 1}): expected shape (n_{i + 1}, {n}) with "
                f"n_{i + 1} ≥ 1 to match M {M.shape}, got {J.shape}"
            )
        Js.append(J)
    dims = [J.shape[0] for J in Js]
    used = sum(dims)
    if used >= n:
        raise HierarchyError(
            f"jacobians: tasks use {used} of {n} degrees of freedom (level dimensions {dims}), "
            "the null space needs at least 1"
        )
    with_dots = M_dot is not None or jacobian_dots is not None
    if with_dots:
        if M_dot is None or jacobian_dots is None:
            raise HierarchyError(
                "M_dot and jacobian_dots: give both (for Jbar_dot) or neither, got only "
                + ("M_dot" if jacobian_dots is None else "jacobian_dots")
            )
        Md = as_matrix(M_dot, "M_dot")
        if Md.shape != M.shape:
            raise HierarchyError(f"M_dot: expected shape {M.shape} like M, got {Md.shape}")
        if len(jacobian_dots) != n_levels:
            raise HierarchyError(
                f"jacobian_dots: expected {n_levels} arrays, one per level of jacobians, "
                f"got {len(jacobian_dots)}"
            )
        Jds = []
        for i, Jd in enumerate(jacobian_dots):
            Jd = as_matrix(Jd, "jacobian_dots[{}] (level {})", i, i + 1)
            if Jd.shape != Js[i].shape:
                raise HierarchyError(
                    f"jacobian_dots[{i}] (level {i + 1}): expected shape {Js[i].shape} like "
                    f"jacobians[{i}], got {Jd.shape}"
                )
            Jds.append(Jd)
    if columns is None:
        splits = [None] * n_levels
    else:
        if len(columns) != n_levels:
            raise HierarchyError(
                f"columns: expected {n_levels} entries (one Ott split per Z_i, i = 1..{n_levels})"
                f" or None, got {len(columns)}"
            )
        splits = []
        m = 0
        for i, cols in enumerate(columns):
            m += dims[i]
            if cols is None or method == "svd" or (isinstance(cols, tuple) and not cols):
                splits.append(None)
            else:
                splits.append(check_columns(cols, m, n, i))
    if not damping >= 0.0 or not math.isfinite(damping):
        raise HierarchyError(f"damping: expected a finite float ≥ 0, got {damping!r}")
    if blocks is not None and (
        len(blocks) != n_levels or any(sum(b) != d for b, d in zip(blocks, dims, strict=False))
    ):
        raise HierarchyError(
            f"blocks: expected the row counts of each level's tasks, summing to {dims}, got "
            f"{blocks!r}"
        )
    if sigma_start > 0.0 and not 0.0 <= sigma_end < sigma_start <= 1.0:
        raise HierarchyError(
            f"sigma_start, sigma_end: expected 0 ≤ sigma_end < sigma_start ≤ 1, got "
            f"{sigma_start!r}, {sigma_end!r}"
        )

    with np.errstate(**ERRSTATE):
        return _hierarchy(
            M,
            Js,
            Md if with_dots else None,
            Jds if with_dots else None,
            splits,
            method,
            float(damping),
            rank_tol,
            reselect_condition,
            nullspace_dot,
            float(sigma_start),
            float(sigma_end),
            blocks,
        )


def _hierarchy(
    M,
    Js,
    Md,
    Jds,
    splits,
    method,
    damping,
    rank_tol,
    reselect_condition,
    nullspace_dot=True,
    sigma_start=0.0,
    sigma_end=0.0,
    blocks=None,
):
    """The computation of :func:`prioritize` on validated inputs (under ``ERRSTATE``)."""
    n_levels = len(Js)

    def level_lambda(Linv, J, i):
        """(Λ̄, σ, D, singular) of level i, with or without the singularity handling."""
        if sigma_start > 0.0:
            sizes = blocks[i - 1] if blocks is not None else ()
            if len(sizes) > 1:
                raw = np.diag(Linv) if J is None else np.einsum("ij,ij->i", np.dot(J, M_inv), J)
                scale = task_scales(raw, sizes)
                Lam, sig, D, sing = lambda_singular(
                    Linv * np.outer(scale, scale),
                    None if J is None else scale[:, None] * J,
                    M_inv,
                    sigma_start,
                    sigma_end,
                )
                outer = np.outer(scale, scale)
                return Lam * outer, sig, None if D is None else D * outer, sing
            return lambda_singular(Linv, J, M_inv, sigma_start, sigma_end)
        Lam, sing = damped_lambda(Linv, J, M_inv, i, damping, rank_tol)
        return Lam, 1.0, None, sing

    # With the handling, a stack near a singularity gets the damped Ott block with this δ
    # (relative to the stack's size): small, so that Z barely moves when it switches on.
    z_damping = damping if sigma_start <= 0.0 else 0.2 * sigma_end
    with_dots = Md is not None
    M_inv = inverse(M)  # (n, n)
    if not math.isfinite(M_inv.trace()):
        raise HierarchyError(f"M: the inertia matrix {M.shape} is singular")

    # Level 1: J̄_1 = J_1.
    J = Js[0]
    JMinv = np.dot(J, M_inv)  # (n_1, n)
    Lam, sig, D, singular = level_lambda(np.dot(JMinv, J.T), None, 1)  # (n_1, n_1)
    levels = [Level(J, np.dot(JMinv.T, Lam), Lam, Jds[0] if with_dots else None, JMinv, sig, D)]

    Zs: list[np.ndarray] = []
    used_cols: list[tuple[int, ...]] = []
    A = J  # (m, n) stacked raw Jacobian [J_1; …; J_i]
    dA = Jds[0] if with_dots else None
    for i in range(1, n_levels + 1):
        # Z_i spans null([J_1; …; J_i]) = null(J_aug,i) (eq 8).
        what = f"Z_{i} (levels 1..{i})"
        delta = z_damping
        if sigma_start > 0.0 and singular:
            delta = z_damping * math.sqrt(float(np.vdot(A, A)) / A.shape[0])
        if method == "ott":
            b = ott_basis(A, splits[i - 1], reselect_condition, singular, delta, what)
        else:
            b = svd_basis(A, delta if singular else 0.0)
        Z = b.Z  # (r, n), r = n - Σ_{j≤i} n_j
        Zs.append(Z)
        used_cols.append(b.cols)
        ZM = np.dot(Z, M)  # (r, n)
        W = np.dot(ZM, Z.T)  # (r, r)  Z M Zᵀ
        W_inv = inverse(W)  # (r, r)
        if not math.isfinite(W_inv.trace()):
            raise HierarchyError(f"{what}: Z_{i} M Z_{i}ᵀ {W.shape} is singular (is M SPD?)")
        S = np.dot(W_inv, ZM)  # (r, n)  (Z M Zᵀ)⁻¹ Z M
        if with_dots and (i < n_levels or nullspace_dot):
            dZ = basis_dot(b, A, dA, method)  # (r, n)
            dZM = np.dot(dZ, M) + np.dot(Z, Md)  # (r, n)
            dW = np.dot(dZM, Z.T) + np.dot(ZM, dZ.T)  # (r, r)
            dS = np.dot(W_inv, dZM - np.dot(dW, S))  # (r, n)
        if i == n_levels:
            # Null-space level l: J̄_l = S, J̄_l^# = Zᵀ, Λ̄_l = Z M Zᵀ, J̄_l M⁻¹ = W⁻¹ Z.
            null_dot = dS if with_dots and nullspace_dot else None
            levels.append(Level(S, Z.T, W, null_dot, np.dot(W_inv, Z)))
            break
        J = Js[i]
        K = np.dot(J, Z.T)  # (n_i, r)
        KW = np.dot(K, W_inv)  # (n_i, r)
        Jbar = np.dot(K, S)  # (n_i, n)  eq 6
        JMinv = np.dot(KW, Z)  # (n_i, n)  J̄_i M⁻¹ = J_i Zᵀ W⁻¹ Z
        Linv = np.dot(KW, K.T)  # (n_i, n_i)  J̄_i M⁻¹ J̄_iᵀ = K W⁻¹ Kᵀ
        Lam, sig, D, sing_i = level_lambda(Linv, J, i + 1)
        singular = singular or sing_i
        Jbar_dot = None
        if with_dots:
            dK = np.dot(Jds[i], Z.T) + np.dot(J, dZ.T)  # (n_i, r)
            Jbar_dot = np.dot(dK, S) + np.dot(K, dS)  # (n_i, n)
        levels.append(Level(Jbar, np.dot(JMinv.T, Lam), Lam, Jbar_dot, JMinv, sig, D))
        A = np.concatenate((A, J), axis=0)
        if with_dots:
            dA = np.concatenate((dA, Jds[i]), axis=0)

    return Hierarchy(tuple(levels), tuple(Zs), tuple(used_cols), M_inv, method)
