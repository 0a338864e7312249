"""The minimal null-space bases Z_i of eq 8 and their time derivatives (Karami et al. 2019).

Z_i is built by Ott's (2008) analytic construction: split the columns of the stacked Jacobian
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
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from drake_prioctl.errors import HierarchyError

METHODS = ("ott", "svd")

# inverse() returns NaNs for a singular matrix; prioritize runs under this error state so that
# no warning is emitted, and checks the results instead.
ERRSTATE = dict(invalid="ignore", divide="ignore", over="ignore")


def inverse(a: np.ndarray) -> np.ndarray:
    """a⁻¹, or an array of NaNs when `a` is singular (the callers test the result)."""
    try:
        return np.linalg.inv(a)
    except np.linalg.LinAlgError:
        return np.full(a.shape, np.nan)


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


def _split_indices(cols: tuple[int, ...], n: int):
    """Index arrays of an Ott split: A1 columns, A2 columns, inverse permutation, I and 0."""
    c = np.array(cols, dtype=np.intp)
    rest = np.array([j for j in range(n) if j not in set(cols)], dtype=np.intp)
    perm = np.concatenate((c, rest))
    inv_perm = np.empty(n, dtype=np.intp)
    inv_perm[perm] = np.arange(n)
    r = n - len(cols)
    return c, rest, inv_perm, np.eye(r), np.zeros((r, r))


def check_columns(cols, m: int, n: int, name) -> tuple[int, ...]:
    """The split ``cols`` validated and sorted; ``name`` is the argument name or, for
    prioritize, the index i of ``columns[i]``."""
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
    A1inv = inverse(A1)  # (m, m), NaN if singular
    cond = math.sqrt(np.vdot(A1, A1) * np.vdot(A1inv, A1inv))
    if not math.isfinite(cond):
        return None, None, math.inf
    X = np.dot(A1inv, A.take(rest, axis=1))  # (m, n - m)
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


def ott_basis(A, cols, reselect_condition, damped, damping, what) -> _Basis:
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
        G_inv = inverse(A1.T @ A1 + (damping * damping) * np.eye(m))  # (m, m)
        X = G_inv @ (A1.T @ A.take(rest, axis=1))  # (m, n - m)
    Z = np.concatenate((-X.T, eye), axis=1).take(inv_perm, axis=1)  # (n - m, n)
    return _Basis(Z, cols, A1inv, X, G_inv)


def svd_basis(A, damping) -> _Basis:
    m = A.shape[0]
    _, _, Vt = np.linalg.svd(A)  # Vt (n, n)
    return _Basis(Vt[m:].copy(), (), damping=damping)  # (n - m, n), orthonormal rows


def basis_dot(b: _Basis, A, dA, method) -> np.ndarray:
    """dZ/dt (r, n) of the basis b of null(A), given dA/dt."""
    m, n = A.shape
    if method == "svd":
        # dZ = -Z dAᵀ (A Aᵀ)⁻¹ A keeps A Zᵀ = 0 and Z Zᵀ = I to first order.
        AAt = A @ A.T  # (m, m)
        if b.damping > 0.0:
            AAt = AAt + (b.damping * b.damping) * np.eye(m)
        return -(b.Z @ dA.T) @ (inverse(AAt) @ A)  # (n - m, n)
    c, rest, inv_perm, _, zeros = _split_indices(b.cols, n)
    dA1 = dA.take(c, axis=1)  # (m, m)
    dA2 = dA.take(rest, axis=1)  # (m, n - m)
    if b.G_inv is None:
        dX = np.dot(b.A1inv, dA2 - np.dot(dA1, b.X))  # (m, n - m)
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
    A = as_matrix(A, "A")
    m, n = A.shape
    if m == 0 or m >= n:
        raise HierarchyError(
            f"A: expected (m, n) with 1 ≤ m < n so that the null space is not trivial, "
            f"got shape {A.shape}"
        )
    check_method(method)
    if method == "svd":
        return svd_basis(A, 0.0).Z, ()
    cols = None if columns is None else check_columns(columns, m, n, "columns")
    with np.errstate(**ERRSTATE):
        b = ott_basis(A, cols, reselect_condition, False, 0.0, "A")
    return b.Z, b.cols


def check_method(method):
    if method not in METHODS:
        raise HierarchyError(f"method: expected one of {METHODS}, got {method!r}")


def as_matrix(x, name: str, *args) -> np.ndarray:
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
