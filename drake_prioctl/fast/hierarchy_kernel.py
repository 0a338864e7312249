"""Eqs 6–15 with their derivatives as one compiled kernel, for any number of levels.

Arrays in, a status and one flat buffer out; nothing of the package is imported, and the numpy
reference (`drake_prioctl.controller.hierarchy`) is the definition this kernel is tested against.
`drake_prioctl.controller.stack.FixedStack` is the one place that chooses between the two: it
runs this kernel on the path the controller takes every tick — Ott's basis with given, fixed
column splits, no damping, every level healthy — and the reference whenever the kernel hands the
tick back (a status other than OK): a split's A1 ill-conditioned, a level near a singularity (the
cheap bound on its relative σ_min does not clear ``sigma_start``, or ``rank_tol`` without the
handling), a singular inverse.

The kernel repeats the reference step for step: M⁻¹; per level J̄_i, J̄_i M⁻¹, Λ̄_i, J̄_i^#,
J̄̇_i; per stack the split A1, X = A1⁻¹ A2, Z_i = [−Xᵀ, I] (columns put back), Z M Zᵀ and its
inverse, and dZ = [−dXᵀ, 0] with dX = A1⁻¹ (dA2 − dA1 X); the null-space level last. The stack
of levels 1..i is the first m_i rows of the stacked Jacobian, so nothing is concatenated per
level. Products are loops over the 7×7 matrices and inverses a Gauss–Jordan elimination with
partial pivoting (no BLAS or LAPACK call, hence no SciPy).

Inputs go in as one stacked (Σ n_i, n) array with the level sizes; results come out in one flat
buffer, whose layout (`Layout`) is fixed per stack shape; `Layout.views` says where each array is.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from drake_prioctl.fast import jit

__all__ = ["Layout", "OK", "layout", "params", "run", "warm_up"]

# Status codes of the kernel: 0 done; otherwise why the tick goes to the reference.
OK, SINGULAR_INVERSE, SPLIT_ILL_CONDITIONED, LEVEL_NEAR_SINGULAR = 0, 1, 2, 3


# ----------------------------------------------------------------------------------------------
# Small dense linear algebra (compiled)
# ----------------------------------------------------------------------------------------------


@jit.njit
def _mul(A, B, out):
    """out = A B (pass A.T or B.T for the transposed products: strided views, no copies)."""
    n, k = A.shape
    m = B.shape[1]
    for i in range(n):
        for j in range(m):
            s = 0.0
            for p in range(k):
                s += A[i, p] * B[p, j]
            out[i, j] = s


@jit.njit
def _prod(A, B):
    """A B as a new array."""
    out = np.empty((A.shape[0], B.shape[1]))
    _mul(A, B, out)
    return out


@jit.njit
def _inv(A, out, work):
    """out = A⁻¹ by Gauss–Jordan elimination with partial pivoting; False if a pivot is 0 or
    the result is not finite. `work` is (k, k) scratch."""
    k = A.shape[0]
    for i in range(k):
        for j in range(k):
            work[i, j] = A[i, j]
            out[i, j] = 1.0 if i == j else 0.0
    for c in range(k):
        p = c
        best = abs(work[c, c])
        for r in range(c + 1, k):
            if abs(work[r, c]) > best:
                best = abs(work[r, c])
                p = r
        if not best > 0.0:
            return False
        if p != c:
            for j in range(k):
                t = work[c, j]
                work[c, j] = work[p, j]
                work[p, j] = t
                t = out[c, j]
                out[c, j] = out[p, j]
                out[p, j] = t
        d = 1.0 / work[c, c]
        for j in range(k):
            work[c, j] *= d
            out[c, j] *= d
        for r in range(k):
            if r != c:
                f = work[r, c]
                if f != 0.0:
                    for j in range(k):
                        work[r, j] -= f * work[c, j]
                        out[r, j] -= f * out[c, j]
    s = 0.0
    for i in range(k):
        s += out[i, i]
    return math.isfinite(s)


@jit.njit
def _trace(A):
    s = 0.0
    for i in range(A.shape[0]):
        s += A[i, i]
    return s


@jit.njit
def _level_lambda(Linv, J, JMinv_raw, first, sizes, sigma_start, rank_tol, Lam, work):
    """Λ̄ = Linv⁻¹ into `Lam` and the level's σ, or -1 when the level is not healthy.

    The test of `level_inertia.lambda_singular` (with the handling, `sigma_start` > 0) or
    `level_inertia.damped_lambda` (without, against `rank_tol`), on their cheap bound
    tr(J M⁻¹ Jᵀ) tr(Linv⁻¹); with the handling and several tasks in the level, first scaled per
    task as `level_inertia.task_scales` does. `JMinv_raw` is J M⁻¹ of the raw J (lower levels).
    """
    k = Linv.shape[0]
    scale = np.ones(k)
    if sigma_start > 0.0 and sizes.shape[0] > 1:
        start = 0
        for b in range(sizes.shape[0]):
            mean = 0.0
            for r in range(start, start + sizes[b]):
                if first:
                    mean += Linv[r, r]
                else:
                    for c in range(J.shape[1]):
                        mean += JMinv_raw[r, c] * J[r, c]
            mean /= sizes[b]
            if mean > 0.0:
                for r in range(start, start + sizes[b]):
                    scale[r] = 1.0 / math.sqrt(mean)
            start += sizes[b]
    scaled = np.empty((k, k))
    for i in range(k):
        for j in range(k):
            scaled[i, j] = Linv[i, j] * scale[i] * scale[j]
    if first:
        tr_raw = _trace(scaled)
    else:
        tr_raw = 0.0
        for r in range(k):
            row = 0.0
            for c in range(J.shape[1]):
                row += JMinv_raw[r, c] * J[r, c]
            tr_raw += scale[r] * scale[r] * row
    if not _inv(scaled, Lam, work):
        return -1.0
    bound = tr_raw * _trace(Lam)
    for i in range(k):
        for j in range(k):
            Lam[i, j] *= scale[i] * scale[j]
    if sigma_start > 0.0:
        if bound > 0.0 and math.isfinite(bound) and bound <= 1.0 / (sigma_start * sigma_start):
            return 1.0 / math.sqrt(bound)
        return -1.0
    if bound > 0.0 and 1.0 / bound >= rank_tol:
        return 1.0
    return -1.0


# ----------------------------------------------------------------------------------------------
# The kernel
# ----------------------------------------------------------------------------------------------


@jit.njit
def _kernel(M, Md, Jst, Jdst, dims, cols, block_sizes, block_count, offsets, size, flags, params):
    """Eqs 6–15 (and the derivatives) into one flat buffer laid out by `offsets` (see `_plan`).

    flags = (with_dots, nullspace_dot); params = (sigma_start, rank_tol, reselect_condition).
    Returns (status, buffer); status ≠ 0 (see the codes above) means: use the reference.
    """
    n = M.shape[0]
    L = dims.shape[0]
    with_dots = flags[0] != 0
    nullspace_dot = flags[1] != 0
    sigma_start, rank_tol, reselect = params[0], params[1], params[2]
    buf = np.empty(size)
    work = np.empty((n, n))
    # offsets: [M_inv, then per task level i: JMinv, Jpinv, Lam, sigma, Jbar, Jbar_dot,
    #           then per stack i = 1..L: Z_i, then null level: S, W, WinvZ, dS]
    Minv = buf[offsets[0] : offsets[0] + n * n].reshape((n, n))
    if not _inv(M, Minv, work):
        return SINGULAR_INVERSE, buf

    def level_slots(i, d):
        o = offsets[1 + 6 * i : 7 + 6 * i]
        JMinv = buf[o[0] : o[0] + d * n].reshape((d, n))
        Jpinv = buf[o[1] : o[1] + n * d].reshape((n, d))
        Lam = buf[o[2] : o[2] + d * d].reshape((d, d))
        Jbar = buf[o[4] : o[4] + d * n].reshape((d, n))
        Jbar_dot = buf[o[5] : o[5] + d * n].reshape((d, n))
        return JMinv, Jpinv, Lam, o[3], Jbar, Jbar_dot

    # Level 1: J̄_1 = J_1.
    d = dims[0]
    J = Jst[0:d]
    JMinv, Jpinv, Lam, s_at, _, _ = level_slots(0, d)
    _mul(J, Minv, JMinv)
    bstart = 0
    sig = _level_lambda(
        _prod(JMinv, J.T), J, JMinv, True, block_sizes[bstart : bstart + block_count[0]],
        sigma_start, rank_tol, Lam, work,
    )  # fmt: skip
    if sig < 0.0:
        return LEVEL_NEAR_SINGULAR, buf
    buf[s_at] = sig
    _mul(JMinv.T, Lam, Jpinv)
    bstart += block_count[0]

    m = d  # rows of the stack [J_1; …; J_i]
    cstart = 0
    z_at = 1 + 6 * L
    for i in range(1, L + 1):
        r = n - m
        A = Jst[0:m]
        c = cols[cstart : cstart + m]
        cstart += m
        is_col = np.zeros(n, dtype=np.bool_)
        for k in range(m):
            is_col[c[k]] = True
        rest = np.empty(r, dtype=np.int64)
        k2 = 0
        for j in range(n):
            if not is_col[j]:
                rest[k2] = j
                k2 += 1
        # Ott's split: A1 (m, m), X = A1⁻¹ A2 (m, r), cond_F(A1) = ‖A1‖_F ‖A1⁻¹‖_F.
        A1 = np.empty((m, m))
        for a in range(m):
            for b in range(m):
                A1[a, b] = A[a, c[b]]
        A1inv = np.empty((m, m))
        wm = np.empty((m, m))
        if not _inv(A1, A1inv, wm):
            return SPLIT_ILL_CONDITIONED, buf
        fa = 0.0
        fi = 0.0
        for a in range(m):
            for b in range(m):
                fa += A1[a, b] * A1[a, b]
                fi += A1inv[a, b] * A1inv[a, b]
        cond = math.sqrt(fa * fi)
        if not cond <= reselect:
            return SPLIT_ILL_CONDITIONED, buf
        X = np.zeros((m, r))
        for a in range(m):
            for b in range(r):
                s = 0.0
                for p in range(m):
                    s += A1inv[a, p] * A[p, rest[b]]
                X[a, b] = s
        # Z_i = [−Xᵀ, I] with the columns put back in their order (eq 8).
        Z = buf[offsets[z_at + i - 1] : offsets[z_at + i - 1] + r * n].reshape((r, n))
        Z[:, :] = 0.0
        for b in range(r):
            for a in range(m):
                Z[b, c[a]] = -X[a, b]
            Z[b, rest[b]] = 1.0
        ZM = _prod(Z, M)  # (r, n)
        null = i == L
        o_null = z_at + L
        if null:
            W = buf[offsets[o_null + 1] : offsets[o_null + 1] + r * r].reshape((r, r))
            S = buf[offsets[o_null] : offsets[o_null] + r * n].reshape((r, n))
        else:
            W = np.empty((r, r))
            S = np.empty((r, n))
        _mul(ZM, Z.T, W)
        Winv = np.empty((r, r))
        wr = np.empty((r, r))
        if not _inv(W, Winv, wr):
            return SINGULAR_INVERSE, buf
        _mul(Winv, ZM, S)
        derivative = with_dots and (i < L or nullspace_dot)
        dZ = np.zeros((r, n))
        dS = np.empty((r, n))
        if derivative:
            dA = Jdst[0:m]
            T = np.empty((m, r))  # dA2 − dA1 X
            for a in range(m):
                for b in range(r):
                    s = dA[a, rest[b]]
                    for p in range(m):
                        s -= dA[a, c[p]] * X[p, b]
                    T[a, b] = s
            dX = _prod(A1inv, T)
            for b in range(r):
                for a in range(m):
                    dZ[b, c[a]] = -dX[a, b]
            dZM = _prod(dZ, M) + _prod(Z, Md)
            dW = _prod(dZM, Z.T) + _prod(ZM, dZ.T)
            if null:
                dS = buf[offsets[o_null + 3] : offsets[o_null + 3] + r * n].reshape((r, n))
            _mul(Winv, dZM - _prod(dW, S), dS)
        if null:
            WinvZ = buf[offsets[o_null + 2] : offsets[o_null + 2] + r * n].reshape((r, n))
            _mul(Winv, Z, WinvZ)
            break
        # Task level i + 1 (eq 6, 11).
        d = dims[i]
        J = Jst[m : m + d]
        JMinv, Jpinv, Lam, s_at, Jbar, Jbar_dot = level_slots(i, d)
        K = _prod(J, Z.T)  # (n_i, r)
        KW = _prod(K, Winv)  # (n_i, r)
        _mul(K, S, Jbar)  # eq 6
        _mul(KW, Z, JMinv)  # J̄_i M⁻¹ = J_i Zᵀ W⁻¹ Z
        sig = _level_lambda(
            _prod(KW, K.T), J, _prod(J, Minv), False,
            block_sizes[bstart : bstart + block_count[i]], sigma_start, rank_tol, Lam, work,
        )  # fmt: skip
        if sig < 0.0:
            return LEVEL_NEAR_SINGULAR, buf
        buf[s_at] = sig
        bstart += block_count[i]
        if with_dots:
            dK = _prod(Jdst[m : m + d], Z.T) + _prod(J, dZ.T)  # (n_i, r)
            _mul(dK, S, Jbar_dot)
            Jbar_dot += _prod(K, dS)
        _mul(JMinv.T, Lam, Jpinv)
        m += d
    return OK, buf


# ----------------------------------------------------------------------------------------------
# Layout and dispatch
# ----------------------------------------------------------------------------------------------


class Layout:
    """What a stack shape needs, computed once: the kernel's index arrays and buffer layout.

    `columns` are the Ott splits of Z_1 .. Z_L, each sorted and valid (the caller checks them).
    """

    __slots__ = (
        "dims",
        "cols",
        "columns",
        "block_sizes",
        "block_count",
        "offsets",
        "size",
        "flags",
        "n",
        "views",
    )

    def __init__(self, n, dims, columns, blocks, with_dots, nullspace_dot):
        self.n = n
        self.dims = np.array(dims, dtype=np.int64)
        self.columns = tuple(tuple(split) for split in columns)
        self.cols = np.array([j for split in self.columns for j in split], dtype=np.int64)
        sizes = [tuple(b) for b in blocks] if blocks is not None else [(d,) for d in dims]
        self.block_sizes = np.array([s for b in sizes for s in b], dtype=np.int64)
        self.block_count = np.array([len(b) for b in sizes], dtype=np.int64)
        offsets = []
        at = 0

        def take(count):
            nonlocal at
            offsets.append(at)
            at += count

        take(n * n)  # M⁻¹
        for d in dims:  # JMinv, Jpinv, Lam, sigma, Jbar, Jbar_dot
            for count in (d * n, n * d, d * d, 1, d * n, d * n):
                take(count)
        m = 0
        for d in dims:  # Z_1 .. Z_L
            m += d
            take((n - m) * n)
        r = n - m
        for count in (r * n, r * r, r * n, r * n):  # S, W, W⁻¹Z, dS
            take(count)
        self.offsets = np.array(offsets, dtype=np.int64)
        self.size = at
        self.flags = np.array([int(with_dots), int(nullspace_dot)], dtype=np.int64)
        self.views = self._views(with_dots, nullspace_dot)

    def _views(self, with_dots, nullspace_dot):
        """Per level, the (start, stop, shape) of each array in the buffer (None: not there)."""
        n, o = self.n, self.offsets.tolist()

        def spec(at, rows, cols):
            return (at, at + rows * cols, (rows, cols))

        tasks = []
        m = 0
        for i, d in enumerate(self.dims.tolist()):
            a = o[1 + 6 * i : 7 + 6 * i]
            tasks.append(
                (
                    spec(a[4], d, n) if i else None,  # J̄_i (level 1: J_1 itself)
                    spec(a[1], n, d),  # J̄_i^#
                    spec(a[2], d, d),  # Λ̄_i
                    spec(a[5], d, n) if i and with_dots else None,  # J̄̇_i (level 1: J̇_1)
                    spec(a[0], d, n),  # J̄_i M⁻¹
                    a[3],  # σ
                )
            )
        L = len(tasks)
        Zs = []
        for i, d in enumerate(self.dims.tolist()):
            m += d
            Zs.append(spec(o[1 + 6 * L + i], n - m, n))
        r = n - m
        s, w, wz, ds = o[1 + 7 * L : 5 + 7 * L]
        null = (
            spec(s, r, n),
            spec(w, r, r),
            spec(ds, r, n) if with_dots and nullspace_dot else None,
            spec(wz, r, n),
        )
        return tuple(tasks), tuple(Zs), null, spec(o[0], n, n)


def view(buf, spec):
    """The array `spec` = (start, stop, shape) of the kernel's buffer, a view."""
    return buf[spec[0] : spec[1]].reshape(spec[2])


@functools.lru_cache(maxsize=64)
def layout(n, dims, columns, blocks, with_dots, nullspace_dot) -> Layout:
    """The `Layout` of one stack shape, made once per shape (its arguments are tuples)."""
    return Layout(n, dims, columns, blocks, with_dots, nullspace_dot)


_PARAMS_CACHE: dict = {}
_state = {"ready": False}


def params(sigma_start, rank_tol, reselect_condition) -> np.ndarray:
    """The kernel's parameter array, one read-only array per distinct value."""
    key = (sigma_start, rank_tol, reselect_condition)
    p = _PARAMS_CACHE.get(key)
    if p is None:
        p = _PARAMS_CACHE[key] = np.array(key, dtype=float)
        p.flags.writeable = False
    return p


def warm_up() -> bool:
    """Compile (or load from the cache) the kernel now, once per process, so that the first
    control tick does not pay for it; False when the JIT is off (the numpy reference then runs).
    FixedStack calls it at construction."""
    if _state["ready"] or not jit.enabled():
        return _state["ready"] and jit.enabled()

    def call():
        rng = np.random.default_rng(0)
        B = rng.standard_normal((7, 7))
        M = B @ B.T + 7.0 * np.eye(7)
        J = rng.standard_normal((4, 7))
        shape = layout(7, (3, 1), ((0, 1, 2), (0, 1, 2, 3)), None, True, True)
        run(shape, M, M, [J[:3], J[3:]], [J[:3], J[3:]], True, params(0.0, 1e-10, 1e3))

    _state["ready"] = jit.first_call("the eqs 6–15 kernel", call)
    return _state["ready"]


def run(plan: Layout, M, Md, Js, Jds, with_dots: bool, params: np.ndarray):
    """The kernel on the level Jacobians `Js` (and their derivatives `Jds`, with `Md` = Ṁ) for
    `plan`: (status, buffer); status OK means the buffer holds the hierarchy."""
    Jst = np.ascontiguousarray(Js[0] if len(Js) == 1 else np.concatenate(Js), dtype=float)
    if with_dots:
        Jdst = np.ascontiguousarray(Jds[0] if len(Jds) == 1 else np.concatenate(Jds), dtype=float)
        Md = np.ascontiguousarray(Md, dtype=float)
    else:
        Jdst, Md = Jst, M
    return _kernel(
        np.ascontiguousarray(M, dtype=float),
        Md,
        Jst,
        Jdst,
        plan.dims,
        plan.cols,
        plan.block_sizes,
        plan.block_count,
        plan.offsets,
        plan.size,
        plan.flags,
        params,
    )
