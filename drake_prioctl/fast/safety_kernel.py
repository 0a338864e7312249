"""The per-tick tests of the safety layer (systems/safety.py, systems/joint_limits.py) as
compiled kernels.

Each tick the limiter, the supervisor, the singularity monitor and the joint-limit guard first
ask whether anything has to be done: the demand inside the limiter's box, no joint past the
supervisor's `engage`, no level singular, no joint inside the guard's margin. Almost always
nothing has, and the answer takes about ten numpy calls on 7-vectors, most of their time call
overhead. Each kernel here gives that answer in one call, with the same arithmetic
element by element, so that on the usual path the systems return exactly what their general
numpy functions (`limit_torque`, `supervise`, `track_singular`, `limit_torque_of`) would; when
the answer is "something happens" (or a value is NaN) the system runs the general function.
"""

from __future__ import annotations

import numpy as np

from drake_prioctl.fast import jit

__all__ = ["available", "demand_within_box", "in_margins", "monitor_quiet", "supervisor_quiet"]


@jit.njit
def demand_within_box(base, terms, weight, previous, effort, step):
    """The limiter's result when the demand base + Σ_k w term_k lies in the tick's box
    (`TorqueLimiter.box` of `previous` = [τ_prev, started]): [demand, applied (= demand),
    α_k = 1 …, clipped = 0], (2 nv + m + 1,); an empty array when it does not (or is NaN).
    `terms` is a non-empty tuple of (nv,) arrays, `weight` a float."""
    n = base.shape[0]
    m = len(terms)
    out = np.empty(2 * n + m + 1)
    started = previous[n] > 0.5
    for i in range(n):
        s = 0.0  # sum(terms) starts from 0, as Python's sum does
        for term in terms:
            s += weight * term[i]  # 1 · τ is τ: the same as the unweighted sum when w = 1
        demand = base[i] + s
        lo, hi = -effort[i], effort[i]
        if started and step[i] > 0.0:  # the rate limit around τ_prev (np.maximum/minimum)
            below, above = previous[i] - step[i], previous[i] + step[i]
            if below > lo or below != below:
                lo = below
            if above < hi or above != above:
                hi = above
        if not (demand >= lo and demand <= hi):  # outside the box, or NaN
            return np.empty(0)
        out[i] = demand
        out[n + i] = demand
    for k in range(m):
        out[2 * n + k] = 1.0
    out[2 * n + m] = 0.0
    return out


@jit.njit
def _supervisor_quiet(residual, effort, memory, engage):
    if memory[0] != 0.0 or not memory[1] <= 0.0:  # not TASKS, or β still ramping
        return False
    for j in range(residual.shape[0]):
        ratio = abs(residual[j]) / effort[j]
        if not ratio <= engage:  # past `engage`, or NaN
            return False
    return True


def supervisor_quiet(residual, effort, memory, engage: float) -> bool:
    """Whether `supervise` would leave the supervisor's `memory` as it is because the tasks
    run (mode TASKS, β = 0) and max_j |r_j| / τ_max,j ≤ `engage` (NaN is not quiet)."""
    return bool(_supervisor_quiet(residual, effort, memory, float(engage)))


@jit.njit
def _monitor_quiet(sigma, memory, threshold):
    for k in range(sigma.shape[0]):
        if not sigma[k] >= threshold:  # below, or NaN
            return False
    for k in range(0, memory.shape[0], 3):
        if memory[k] != 0.0:  # an event is open
            return False
    return True


def monitor_quiet(sigma, memory, threshold: float) -> bool:
    """Whether `track_singular` would leave the monitor's `memory` as it is: every σ at or
    above `threshold` and no event open (memory[::3] all zero)."""
    return bool(_monitor_quiet(sigma, memory, float(threshold)))


@jit.njit
def _in_margins(q, lower, upper, margin):
    for j in range(q.shape[0]):
        if q[j] - lower[j] < margin or upper[j] - q[j] < margin:
            return True
    return False


def in_margins(q, lower, upper, margin: float) -> bool:
    """`joint_limits.in_margins` in one call: whether some joint is inside `margin` of a limit
    (a NaN joint is not, as there)."""
    return bool(_in_margins(q, lower, upper, float(margin)))


_state: dict = {"ready": None, "terms": set()}


def available() -> bool:
    """Whether the compiled kernels are in use (compiled or loaded on the first ask)."""
    if _state["ready"] is None:
        if not jit.enabled():
            return False
        z = np.zeros(7)
        frozen = np.zeros(14)  # a memory read from a Context is read-only, a caller's may not be
        frozen.flags.writeable = False

        def call():
            for memory in (frozen, frozen.copy()):
                _supervisor_quiet(z, z + 1.0, memory, 0.5)
                _monitor_quiet(np.ones(2), memory, 0.1)
                _in_margins(memory[:7], z, z, 0.1)

        _state["ready"] = jit.first_call("the safety kernels", call)
    return bool(_state["ready"]) and jit.enabled()


def prepare_limiter(num_terms: int) -> bool:
    """Compile (or load) `demand_within_box` for `num_terms` terms, as the limiter calls it:
    its inputs read from ports, `previous` read-only from the Context. True when in use."""
    if num_terms < 1 or not available():
        return False
    if num_terms not in _state["terms"]:
        z = np.zeros(7)
        previous = np.zeros(8)
        previous.flags.writeable = False

        def call():
            for memory in (previous, previous.copy()):
                demand_within_box(z, (z,) * num_terms, 1.0, memory, z + 1.0, z)

        if not jit.first_call(f"the limiter kernel ({num_terms} terms)", call):
            return False
        _state["terms"].add(num_terms)
    return jit.enabled()
