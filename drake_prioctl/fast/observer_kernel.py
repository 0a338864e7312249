"""One step of the momentum observer (eq 21, `MomentumObserver.step`) as a compiled kernel.

The same arithmetic as `MomentumObserver.reference_step`, element by element and in the same
order, in one call instead of about fifteen numpy calls on 7-vectors, whose per-call overhead
is most of the cost. The memory layout is the observer's:
[initialized, p(0), I(k), r(k), β(k), M(k) (n·n)].
"""

from __future__ import annotations

import numpy as np

from drake_prioctl.fast import jit

__all__ = ["available", "step"]


@jit.njit
def _step(memory, M, v, M_dot, Cv, tau_g, tau, contact, K, h, trapezoidal):
    n = v.shape[0]
    out = np.empty(memory.shape[0])
    out[0] = 1.0
    p0, I_prev, r_prev, beta_prev = 1, 1 + n, 1 + 2 * n, 1 + 3 * n
    M_prev = 1 + 4 * n
    for i in range(n):
        p = 0.0
        for j in range(n):
            p += M[i, j] * v[j]
        if trapezoidal:
            md = 0.0
            for j in range(n):
                md += M_dot[i, j] * v[j]
            beta = md - Cv[i] + tau_g[i]  # Cᵀq̇ − g
        else:
            beta = tau_g[i] - Cv[i]
        t = tau[i] - contact[i]
        if trapezoidal:
            known = (
                memory[I_prev + i]
                + h * t
                + 0.5 * h * (memory[beta_prev + i] + beta)
                + 0.5 * h * memory[r_prev + i]
            )
            r = 2.0 * K[i] * (p - memory[p0 + i] - known) / (2.0 + K[i] * h)
            integral = known + 0.5 * h * r
        else:
            dm = 0.0
            for j in range(n):
                dm += (M[i, j] - memory[M_prev + i * n + j]) * v[j]
            integral = (
                memory[I_prev + i] + h * t + h * memory[beta_prev + i] + dm + h * memory[r_prev + i]
            )
            r = K[i] * (p - memory[p0 + i] - integral)
        out[p0 + i] = memory[p0 + i]
        out[I_prev + i] = integral
        out[r_prev + i] = r
        out[beta_prev + i] = beta
        for j in range(n):
            out[M_prev + i * n + j] = M[i, j]
    return out


_state = {"ready": None}


def available() -> bool:
    """Whether the compiled step is in use (compiled or loaded on the first ask)."""
    if _state["ready"] is None:
        if not jit.enabled():
            return False
        n = 7
        z, M = np.zeros(n), np.eye(n)
        # The memory read from a Context is read-only, one from a caller may not be: numba
        # compiles a variant for each, so both are made here.
        frozen = np.zeros(1 + 4 * n + n * n)
        frozen.flags.writeable = False

        def call():
            for memory in (frozen, frozen.copy()):
                for trapezoidal in (True, False):
                    _step(memory, M, z, M, z, z, z, z, z + 1.0, 1e-3, trapezoidal)

        _state["ready"] = jit.first_call("the observer kernel", call)
    return _state["ready"] and jit.enabled()


def step(memory, M, v, M_dot, Cv, tau_g, tau, contact, K, h, trapezoidal) -> np.ndarray:
    """The observer memory after one step (see `MomentumObserver.step`); `M_dot` is ignored
    (any (n, n) array) for the momentum balance."""
    c = np.ascontiguousarray
    return _step(
        c(memory, dtype=float),
        c(M, dtype=float),
        c(v, dtype=float),
        c(M_dot, dtype=float),
        c(Cv, dtype=float),
        c(tau_g, dtype=float),
        c(tau, dtype=float),
        c(contact, dtype=float),
        K,
        float(h),
        bool(trapezoidal),
    )
