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
* Z_i is built by Ott's (2008) analytic construction: split the columns of the stacked Jacobian
  A (m, n) into an invertible, well-conditioned square A1 (m, m) and the rest A2 (m, n-m); then
  Z = [-(A1⁻¹ A2)ᵀ, I] with the columns put back in their original order satisfies A Zᵀ = 0
  (eq 8). Keeping the split fixed makes Z a smooth function of the configuration, as long as
  A1 stays invertible.

**Why Z_i may be built from the raw stack [J_1; …; J_i].** Eq 8 asks for the null space of
J_aug,i = [J̄_1; …; J̄_i]. Write T_{j-1} = Z_{j-1}ᵀ (Z_{j-1} M Z_{j-1}ᵀ)⁻¹ Z_{j-1} M, so that
J̄_j = J_j T_{j-1}. T_{j-1} fixes every vector of the form Z_{j-1}ᵀ a, i.e. every q̇ in
null(J_aug,j-1); hence J̄_j q̇ = J_j q̇ for q̇ in null(J_aug,j-1), and
null(J_aug,j) = null(J_aug,j-1) ∩ null(J̄_j) = null(J_aug,j-1) ∩ null(J_j). By induction from
J̄_1 = J_1, null(J_aug,i) = null([J_1; …; J_i]). So both stacks have the same null space, and the
raw one is cheaper and its time derivative is simply [J̇_1; …; J̇_i].

**Basis independence.** Replacing Z by G Z (G invertible) leaves T unchanged, so J̄_i, Λ̄_i and
J̄_i^# of the task levels (i < l) depend on the null space only, not on its basis; only the
null-space level (J̄_l, Λ̄_l, J̄_l^# = Zᵀ, hence the coordinates v) depends on the basis.

**Column split and re-selection.** :func:`choose_columns` picks the split by greedy column
pivoting. The split used for each Z_i is returned in :attr:`Hierarchy.columns`; pass it back
(``columns=``) at the next control step to keep Z continuous along the trajectory. A given
split is re-chosen only when its A1 becomes ill-conditioned (condition number ‖A1‖_F ‖A1⁻¹‖_F
above ``reselect_condition``; the Frobenius norm is cheap and within a factor m of the 2-norm
one). At a re-selection Z jumps to another basis of the same null space: the null-space
coordinates v (and J̄_l, Λ̄_l) jump, while J̄_i, Λ̄_i, J̄_i^# of the task levels do not.
Without ``columns`` the split is chosen afresh at every call (slower, and Z may jump).
``method="svd"`` uses orthonormal rows from the SVD instead; that basis is not continuous.

**Time derivatives.** With ``M_dot`` and ``jacobian_dots`` given, J̄̇_i is obtained by forward-mode
differentiation of the same formulas (product rule, d(B⁻¹) = -B⁻¹ dB B⁻¹). For Ott's Z with a
fixed split, dZ = [-(dX)ᵀ, 0] with X = A1⁻¹ A2 and dX = A1⁻¹ (dA2 - dA1 X) — the exact derivative
of the basis along the trajectory. For the SVD basis, dZ = -Z dAᵀ (A Aᵀ)⁻¹ A is used (the basis
moved without rotating inside the null space); the task-level J̄̇_i are the same for both methods,
J̄̇_l refers to that transported basis.

**Singular levels and damping (Remarks 3, 4).** A level whose rows depend on each other or on
higher levels makes J̄_i M⁻¹ J̄_iᵀ singular and raises :class:`HierarchyError`, unless
``damping`` δ > 0: then Λ̄_i = (J̄_i M⁻¹ J̄_iᵀ + δ² I)⁻¹ (damped least squares) and, for a
rank-deficient stack, Z uses the damped block (A1ᵀA1 + δ²I)⁻¹A1ᵀA2; see :func:`prioritize`.

Everything is numpy; the functions are written for a 1 kHz control loop (n = 7): M⁻¹ is computed
once, only small inverses are taken (with the LAPACK gufunc behind ``np.linalg.inv``, skipping
its Python wrapper) and no SVD is used on the Ott path.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence

import numpy as np

from drake_prioctl.errors import HierarchyError

__all__ = [
    "Hierarchy",
    "Level",
    "choose_columns",
    "null_space_basis",
    "prioritize",
    "uncovered",
]

METHODS = ("ott", "svd")

try:  # The LAPACK gufunc behind np.linalg.inv, without its Python wrapping (costly on 7×7).
    from numpy.linalg import _umath_linalg

    _inv = functools.partial(_umath_linalg.inv, signature="d->d")
    _inv(np.eye(2))
except Exception:  # pragma: no cover - other numpy layouts

    def _inv(a: np.ndarray) -> np.ndarray:
        try:
            return np.linalg.inv(a)
        except np.linalg.LinAlgError:
            return np.full(a.shape, np.nan)


_dot = np.dot  # for small matrices np.dot is faster than the @ operator

# _inv returns NaNs for a singular matrix (raising the "invalid" FP flag); prioritize runs under
# this error state so that no warning is emitted, and checks the results instead.
_ERRSTATE = dict(invalid="ignore", divide="ignore", over="ignore")


def record(cls, /, **fields):
    """``cls(**fields)`` for a frozen dataclass `cls` with no ``__post_init__``, every field
    given, built without the generated ``__init__``.

    That ``__init__`` sets each field through ``object.__setattr__``, and the controller builds
    several records per tick (`ArmDynamics`, each task's `TaskKinematics`, each `Level`, the
    `HierarchySnapshot`). This makes the same object — same class, same instance ``__dict__`` —
    faster (tests/test_controller_fast_paths checks each record kind against its constructor).
    """
    obj = object.__new__(cls)
    obj.__dict__.update(fields)
    return obj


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
# Null-space bases
# ----------------------------------------------------------------------------------------------


def choose_columns(A: np.ndarray) -> tuple[int, ...]:
    """Pick m columns of A (m, n), m ≤ n, that form a well-conditioned square A1 (Ott's split).

    Greedy column pivoting (modified Gram-Schmidt, as in QR with column pivoting): repeatedly
    take the column with the largest component orthogonal to the columns already taken. This
    greedily maximizes |det A1| and gives a well-conditioned A1 whenever A has full row rank.
    Returns the chosen column indices, sorted. Used for Z in eq 8 by :func:`null_space_basis`.
    """
    R = np.array(A, dtype=float)  # (m, n) working copy
    if R.ndim != 2 or R.shape[0] > R.shape[1] or R.shape[0] == 0:
        raise HierarchyError(
            f"choose_columns: expected a (m, n) array with 1 ≤ m ≤ n, got shape {R.shape}"
        )
    m = R.shape[0]
    chosen: list[int] = []
    for _ in range(m):
        norms = np.einsum("ij,ij->j", R, R)  # (n,) squared residual column norms
        norms[chosen] = -1.0
        j = int(np.argmax(norms))
        chosen.append(j)
        nrm = math.sqrt(norms[j])
        if nrm > 0.0:
            q = R[:, j] / nrm  # (m,)
            R -= np.outer(q, q @ R)
    return tuple(sorted(chosen))


@functools.lru_cache(maxsize=256)
def _split_indices(cols: tuple[int, ...], n: int):
    """Index arrays of an Ott split: A1 columns, A2 columns, inverse permutation, I and 0."""
    c = np.array(cols, dtype=np.intp)
    rest = np.array([j for j in range(n) if j not in set(cols)], dtype=np.intp)
    perm = np.concatenate((c, rest))
    inv_perm = np.empty(n, dtype=np.intp)
    inv_perm[perm] = np.arange(n)
    r = n - len(cols)
    for a in (c, rest, inv_perm):
        a.flags.writeable = False
    eye = np.eye(r)
    zeros = np.zeros((r, r))
    eye.flags.writeable = False
    zeros.flags.writeable = False
    return c, rest, inv_perm, eye, zeros


def _check_columns(cols, m: int, n: int, name) -> tuple[int, ...]:
    """The split ``cols`` validated and sorted; ``name`` is the argument name or, for
    prioritize, the index i of ``columns[i]``."""
    if type(cols) is tuple:
        try:
            return _check_columns_cached(cols, m, n, name)
        except TypeError:  # unhashable entries
            pass
    return _check_columns_uncached(cols, m, n, name)


@functools.lru_cache(maxsize=256)
def _check_columns_cached(cols, m, n, name):
    return _check_columns_uncached(cols, m, n, name)


def _check_columns_uncached(cols, m: int, n: int, name) -> tuple[int, ...]:
    if isinstance(name, int):
        name = f"columns[{name}] (Z_{name + 1})"
    try:
        t = tuple(int(j) for j in cols)
    except (TypeError, ValueError):
        raise HierarchyError(
            f"{name}: expected {m} distinct column indices in 0..{n - 1}, got {cols!r}"
        ) from None
    if len(t) != m or len(set(t)) != m or any(j < 0 or j >= n for j in t):
        raise HierarchyError(
            f"{name}: expected {m} distinct column indices in 0..{n - 1} (one per row of the "
            f"stacked Jacobian ({m}, {n})), got {cols!r}"
        )
    return tuple(sorted(t))


def _ott_split(A: np.ndarray, cols: tuple[int, ...]):
    """A1⁻¹, X = A1⁻¹ A2 and cond_F(A1) for a split; cond = inf when A1 is singular.

    cond_F = ‖A1‖_F ‖A1⁻¹‖_F (Frobenius), cheap and within a factor m of the 2-norm one.
    """
    c, rest, _, _, _ = _split_indices(cols, A.shape[1])
    A1 = A.take(c, axis=1)  # (m, m)
    A1inv = _inv(A1)  # (m, m), NaN if singular
    cond = math.sqrt(np.vdot(A1, A1) * np.vdot(A1inv, A1inv))
    if not math.isfinite(cond):
        return None, None, math.inf
    X = _dot(A1inv, A.take(rest, axis=1))  # (m, n - m)
    return A1inv, X, cond


class _Basis:
    """Z (r, n), its split and what the derivative needs (internal)."""

    __slots__ = ("Z", "cols", "A1inv", "X", "G_inv", "damping")

    def __init__(self, Z, cols, A1inv=None, X=None, G_inv=None, damping=0.0):
        self.Z = Z
        self.cols = cols
        self.A1inv = A1inv
        self.X = X
        self.G_inv = G_inv  # damped Ott: (A1ᵀA1 + δ²I)⁻¹
        self.damping = damping  # svd: δ used in the derivative's (A Aᵀ + δ²I)⁻¹


def _ott_basis(A, cols, reselect_condition, damped, damping, what) -> _Basis:
    m, n = A.shape
    if cols is None:
        cols = choose_columns(A)
        A1inv, X, cond = (None, None, math.inf) if damped else _ott_split(A, cols)
    else:
        A1inv, X, cond = (None, None, math.inf) if damped else _ott_split(A, cols)
        if not damped and not cond <= reselect_condition:
            new = choose_columns(A)
            if new != cols:
                A1inv_n, X_n, cond_n = _ott_split(A, new)
                if cond_n < cond:
                    cols, A1inv, X, cond = new, A1inv_n, X_n, cond_n
    c, rest, inv_perm, eye, zeros = _split_indices(cols, n)
    G_inv = None
    if X is None:
        if not damped and damping <= 0.0:
            raise HierarchyError(
                f"{what}: the stacked Jacobian ({m}, {n}) has no invertible {m}x{m} column block "
                f"(columns {cols}); the tasks are dependent — pass damping > 0 (Remark 4)"
            )
        # Damped least squares for the singular stack: X = (A1ᵀA1 + δ²I)⁻¹ A1ᵀ A2, so A Zᵀ ≈ 0.
        A1 = A.take(c, axis=1)
        G_inv = _inv(A1.T @ A1 + (damping * damping) * np.eye(m))  # (m, m)
        X = G_inv @ (A1.T @ A.take(rest, axis=1))  # (m, n - m)
    Z = np.concatenate((-X.T, eye), axis=1).take(inv_perm, axis=1)  # (n - m, n)
    return _Basis(Z, cols, A1inv, X, G_inv)


def _svd_basis(A, damping) -> _Basis:
    m = A.shape[0]
    _, _, Vt = np.linalg.svd(A)  # Vt (n, n)
    return _Basis(Vt[m:].copy(), (), damping=damping)  # (n - m, n), orthonormal rows


def _basis_dot(b: _Basis, A, dA, method) -> np.ndarray:
    """dZ/dt (r, n) of the basis b of null(A), given dA/dt."""
    m, n = A.shape
    if method == "svd":
        # dZ = -Z dAᵀ (A Aᵀ)⁻¹ A keeps A Zᵀ = 0 and Z Zᵀ = I to first order.
        AAt = A @ A.T  # (m, m)
        if b.damping > 0.0:
            AAt = AAt + (b.damping * b.damping) * np.eye(m)
        return -(b.Z @ dA.T) @ (_inv(AAt) @ A)  # (n - m, n)
    c, rest, inv_perm, _, zeros = _split_indices(b.cols, n)
    dA1 = dA.take(c, axis=1)  # (m, m)
    dA2 = dA.take(rest, axis=1)  # (m, n - m)
    if b.G_inv is None:
        dX = _dot(b.A1inv, dA2 - _dot(dA1, b.X))  # (m, n - m)
    else:
        A1 = A.take(c, axis=1)
        A2 = A.take(rest, axis=1)
        dG = dA1.T @ A1
        dG = dG + dG.T
        dX = b.G_inv @ (dA1.T @ A2 + A1.T @ dA2 - dG @ b.X)
    return np.concatenate((-dX.T, zeros), axis=1).take(inv_perm, axis=1)  # (n - m, n)


def null_space_basis(
    A: np.ndarray,
    *,
    method: str = "ott",
    columns: Sequence[int] | None = None,
    reselect_condition: float = 1e3,
) -> tuple[np.ndarray, tuple[int, ...]]:
    """A basis Z (n - m, n) of the null space of A (m, n) of full row rank: A Zᵀ = 0 (eq 8).

    ``method="ott"``: Ott's construction Z = [-(A1⁻¹ A2)ᵀ, I] (columns put back in order), with
    A1 the columns ``columns`` of A (chosen by :func:`choose_columns` when None, or when the given
    A1 has condition number ‖A1‖_F ‖A1⁻¹‖_F above ``reselect_condition``). Z is continuous in A
    as long as the split is kept and A1 stays invertible. ``method="svd"``: the last n - m right
    singular vectors (orthonormal rows, not continuous). Returns (Z, split used) — the split is
    () for svd.
    """
    A = _as_matrix(A, "A")
    m, n = A.shape
    if m == 0 or m >= n:
        raise HierarchyError(
            f"A: expected (m, n) with 1 ≤ m < n so that the null space is not trivial, "
            f"got shape {A.shape}"
        )
    _check_method(method)
    if method == "svd":
        return _svd_basis(A, 0.0).Z, ()
    cols = None if columns is None else _check_columns(columns, m, n, "columns")
    with np.errstate(**_ERRSTATE):
        b = _ott_basis(A, cols, reselect_condition, False, 0.0, "A")
    return b.Z, b.cols


# ----------------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------------


def _check_method(method):
    if method not in METHODS:
        raise HierarchyError(f"method: expected one of {METHODS}, got {method!r}")


def _as_matrix(x, name: str, *args) -> np.ndarray:
    """x as a finite 2-D float array; the error names ``name.format(*args)``."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as e:
        raise HierarchyError(
            f"{name.format(*args)}: expected a 2-D array of floats, got {type(x).__name__}"
        ) from e
    if a.ndim != 2:
        raise HierarchyError(f"{name.format(*args)}: expected a 2-D array, got shape {a.shape}")
    # One reduction on the fast path (‖a‖² is NaN/inf if an entry is); exact test if it fails.
    if not math.isfinite(np.vdot(a, a)) and not np.isfinite(a).all():
        raise HierarchyError(
            f"{name.format(*args)}: contains non-finite values (NaN or inf), shape {a.shape}"
        )
    return a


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


def uncovered(hierarchy: Hierarchy, tau: np.ndarray) -> np.ndarray:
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


def protect_levels(hierarchy: Hierarchy, tau: np.ndarray, upto: int) -> np.ndarray:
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


def _lambda_singular(Linv, J, M_inv, start, end):
    """Λ̄ that acts only on the healthy directions of a level: (Λ̄, σ, D, near_singular).

    The cheap bound of `_lambda` decides first: if even the lower bound
    √(1 / (tr(Linv⁻¹) tr(J M⁻¹ Jᵀ))) of the relative σ_min clears `start`, Λ̄ = Linv⁻¹ exactly and
    that bound is returned as σ (no eigen-decomposition: the per-tick cost stays one small
    inverse). Otherwise Linv = U diag(λ) Uᵀ and Λ̄ = U diag(w/λ) Uᵀ with the weights of
    `singular_weights` on σ_k = √(λ_k / λ_max(J M⁻¹ Jᵀ)): the healthy directions stay exact, the
    singular ones leave the task smoothly and are handed to the joint damping D.
    """
    tr_raw = Linv.trace() if J is None else float(np.vdot(_dot(J, M_inv), J))
    Lam = _inv(Linv)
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
        else float(np.linalg.eigvalsh(_dot(_dot(J, M_inv), J.T)).max())
    )
    sig = np.sqrt(np.clip(lam, 0.0, None) / top)
    w = singular_weights(sig, start, end)
    inv_lam = np.divide(w, lam, out=np.zeros_like(lam), where=w > 0.0)
    Lam = _dot(U * inv_lam, U.T)
    singular = bool((w < 1.0).any())
    # D is exactly 0 when every weight is 1 (the bound was merely loose): None then, so the
    # controllers' singular-only terms (`protect_levels`, `uncovered`) run only when it acts.
    D = _dot(U * ((1.0 - w) / top), U.T) if singular else None
    return Lam, float(sig.min()), D, singular


def _lambda(Linv, J, M_inv, level, damping, rank_tol):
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
    tr_raw = Linv.trace() if J is None else float(np.vdot(_dot(J, M_inv), J))
    if damping > 0.0:
        d2 = damping * damping
        Lam = _inv(Linv + d2 * np.eye(k))  # (k, k)
        # λ_min(Linv) ≥ 1/tr((Linv + δ²I)⁻¹) - δ²
        if tr_raw > 0.0 and (1.0 / Lam.trace() - d2) >= rank_tol * tr_raw:
            return Lam, False
        return Lam, _relative_sigma_min(Linv, J, M_inv) < rank_tol
    Lam = _inv(Linv)  # (k, k), NaN if singular
    bound = tr_raw * Lam.trace()
    if bound > 0.0 and 1.0 / bound >= rank_tol:  # False for NaN
        return Lam, False
    ratio = _relative_sigma_min(Linv, J, M_inv)
    if ratio < rank_tol or not np.isfinite(Lam).all():
        ref = "the largest" if J is None else f"the largest of J_{level} M⁻¹ J_{level}ᵀ"
        raise HierarchyError(
            f"level {level}: J̄_{level} M⁻¹ J̄_{level}ᵀ ({k}x{k}) is rank-deficient: its smallest "
            f"singular value relative to {ref} is {ratio:.3g} < rank_tol={rank_tol:g}; the rows "
            f"of level {level} are dependent on each other or on higher-priority levels "
            f"(Remark 3). Pass damping > 0 (Remark 4) to use damped least squares"
        )
    return Lam, False


def _relative_sigma_min(Linv, J, M_inv) -> float:
    """σ_min(Linv) / σ_max(J M⁻¹ Jᵀ) (J None: of Linv itself); 0 when not finite or all zero."""
    if not np.isfinite(Linv).all():
        return 0.0
    ev = np.abs(np.linalg.eigvalsh(Linv))
    top = float(ev.max()) if J is None else float(np.linalg.eigvalsh(J @ M_inv @ J.T).max())
    return float(ev.min()) / top if top > 0.0 else 0.0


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
        with np.errstate(**_ERRSTATE):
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
    _check_method(method)
    M = _as_matrix(M, "M")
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
        J = _as_matrix(J, "jacobians[{}] (level {})", i, i + 1)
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
        Md = _as_matrix(M_dot, "M_dot")
        if Md.shape != M.shape:
            raise HierarchyError(f"M_dot: expected shape {M.shape} like M, got {Md.shape}")
        if len(jacobian_dots) != n_levels:
            raise HierarchyError(
                f"jacobian_dots: expected {n_levels} arrays, one per level of jacobians, "
                f"got {len(jacobian_dots)}"
            )
        Jds = []
        for i, Jd in enumerate(jacobian_dots):
            Jd = _as_matrix(Jd, "jacobian_dots[{}] (level {})", i, i + 1)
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
                splits.append(_check_columns(cols, m, n, i))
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

    with np.errstate(**_ERRSTATE):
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
    """The computation of :func:`prioritize` on validated inputs (under ``_ERRSTATE``)."""
    n_levels = len(Js)

    def level_lambda(Linv, J, i):
        """(Λ̄, σ, D, singular) of level i, with or without the singularity handling."""
        if sigma_start > 0.0:
            sizes = blocks[i - 1] if blocks is not None else ()
            if len(sizes) > 1:
                raw = np.diag(Linv) if J is None else np.einsum("ij,ij->i", _dot(J, M_inv), J)
                scale = task_scales(raw, sizes)
                Lam, sig, D, sing = _lambda_singular(
                    Linv * np.outer(scale, scale),
                    None if J is None else scale[:, None] * J,
                    M_inv,
                    sigma_start,
                    sigma_end,
                )
                outer = np.outer(scale, scale)
                return Lam * outer, sig, None if D is None else D * outer, sing
            return _lambda_singular(Linv, J, M_inv, sigma_start, sigma_end)
        Lam, sing = _lambda(Linv, J, M_inv, i, damping, rank_tol)
        return Lam, 1.0, None, sing

    # With the handling, a stack near a singularity gets the damped Ott block with this δ
    # (relative to the stack's size): small, so that Z barely moves when it switches on.
    z_damping = damping if sigma_start <= 0.0 else 0.2 * sigma_end
    with_dots = Md is not None
    M_inv = _inv(M)  # (n, n)
    if not math.isfinite(M_inv.trace()):
        raise HierarchyError(f"M: the inertia matrix {M.shape} is singular")

    # Level 1: J̄_1 = J_1.
    J = Js[0]
    JMinv = _dot(J, M_inv)  # (n_1, n)
    Lam, sig, D, singular = level_lambda(_dot(JMinv, J.T), None, 1)  # (n_1, n_1)
    levels = [Level(J, _dot(JMinv.T, Lam), Lam, Jds[0] if with_dots else None, JMinv, sig, D)]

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
            b = _ott_basis(A, splits[i - 1], reselect_condition, singular, delta, what)
        else:
            b = _svd_basis(A, delta if singular else 0.0)
        Z = b.Z  # (r, n), r = n - Σ_{j≤i} n_j
        Zs.append(Z)
        used_cols.append(b.cols)
        ZM = _dot(Z, M)  # (r, n)
        W = _dot(ZM, Z.T)  # (r, r)  Z M Zᵀ
        W_inv = _inv(W)  # (r, r)
        if not math.isfinite(W_inv.trace()):
            raise HierarchyError(f"{what}: Z_{i} M Z_{i}ᵀ {W.shape} is singular (is M SPD?)")
        S = _dot(W_inv, ZM)  # (r, n)  (Z M Zᵀ)⁻¹ Z M
        if with_dots and (i < n_levels or nullspace_dot):
            dZ = _basis_dot(b, A, dA, method)  # (r, n)
            dZM = _dot(dZ, M) + _dot(Z, Md)  # (r, n)
            dW = _dot(dZM, Z.T) + _dot(ZM, dZ.T)  # (r, r)
            dS = _dot(W_inv, dZM - _dot(dW, S))  # (r, n)
        if i == n_levels:
            # Null-space level l: J̄_l = S, J̄_l^# = Zᵀ, Λ̄_l = Z M Zᵀ, J̄_l M⁻¹ = W⁻¹ Z.
            null_dot = dS if with_dots and nullspace_dot else None
            levels.append(Level(S, Z.T, W, null_dot, _dot(W_inv, Z)))
            break
        J = Js[i]
        K = _dot(J, Z.T)  # (n_i, r)
        KW = _dot(K, W_inv)  # (n_i, r)
        Jbar = _dot(K, S)  # (n_i, n)  eq 6
        JMinv = _dot(KW, Z)  # (n_i, n)  J̄_i M⁻¹ = J_i Zᵀ W⁻¹ Z
        Linv = _dot(KW, K.T)  # (n_i, n_i)  J̄_i M⁻¹ J̄_iᵀ = K W⁻¹ Kᵀ
        Lam, sig, D, sing_i = level_lambda(Linv, J, i + 1)
        singular = singular or sing_i
        Jbar_dot = None
        if with_dots:
            dK = _dot(Jds[i], Z.T) + _dot(J, dZ.T)  # (n_i, r)
            Jbar_dot = _dot(dK, S) + _dot(K, dS)  # (n_i, n)
        levels.append(Level(Jbar, _dot(JMinv.T, Lam), Lam, Jbar_dot, JMinv, sig, D))
        A = np.concatenate((A, J), axis=0)
        if with_dots:
            dA = np.concatenate((dA, Jds[i]), axis=0)

    return Hierarchy(tuple(levels), tuple(Zs), tuple(used_cols), M_inv, method)
