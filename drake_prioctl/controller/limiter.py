"""The torque limiter between the controller and the robot: effort and torque-rate limits that
keep priority (the lower levels give way first).

The per-tick math is in pure numpy functions (`limit_torque`), which the LeafSystem calls.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    LeafSystem,
    ValueProducer,
)

from drake_prioctl.errors import ConfigError
from drake_prioctl.fast import safety_kernel


def _max_scale(base: np.ndarray, term: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The largest α ∈ [0, 1] with lo ≤ base + α term ≤ hi on every joint; −1 if α = 0 fails.

    The constraint is linear in α, so each joint gives an interval of α; their intersection with
    [0, 1] is an interval [a, b] and b is returned when a ≤ b.
    """
    if np.any(base < lo) or np.any(base > hi):
        return -1.0
    alpha = 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(term > 0.0, (hi - base) / term, np.inf)
        down = np.where(term < 0.0, (lo - base) / term, np.inf)
    alpha = min(alpha, float(up.min()), float(down.min()))
    return max(alpha, 0.0)


def within(tau: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """`tau` scaled down (direction kept) so that |τ_j| ≤ limit_j (> 0) on every joint."""
    ratio = float((np.abs(tau) / limit).max())  # limit > 0 (see headroom)
    return tau / ratio if ratio > 1.0 else tau


def headroom(effort: np.ndarray, share: float, base: np.ndarray) -> np.ndarray:
    """The bound share · max(τ_max − |base|, 0) per joint [Nm]: one term's part of what the
    never-shed base (gravity, Coriolis) leaves. With shares summing to 1 over the terms, the
    demand base + Σ terms cannot exceed the limits."""
    return share * np.maximum(effort - np.abs(base), 1e-9)  # > 0: `within` divides by it


def limit_torque(
    base: np.ndarray,
    terms: list[np.ndarray],
    lo: np.ndarray,
    hi: np.ndarray,
    effort: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """The applied torque within [lo, hi], shedding `terms` from the last one to the first.

    `base` (nv,) is never shed (gravity and Coriolis compensation); `terms` are the torques in
    priority order, highest first (level 1, …, level l−1, then the null space). While the demand
    base + Σ terms leaves the box, the last term still in is scaled down (to zero if need be)
    before the one above it is touched: the null space goes first, then the lowest level, level 1
    last. A term scaled by α keeps its direction, so the levels above it are not disturbed
    (J̄_iᵀ of different levels are dynamically decoupled, eq 14). If even `base` alone leaves the
    box, each joint is clipped: the final guard. When the box is the rate limit's (`effort`
    given, the box inside [−effort, effort]) and `base` alone leaves it, the terms are shed
    against the effort limits only and the result is clipped to the box, so that a torque that
    may not change fast enough keeps its priority structure as far as it can.

    Returns (applied torque, the scale α of each term, whether joints had to be clipped).
    """
    scales = np.ones(len(terms))
    kept = base + sum(terms) if terms else base.copy()
    if np.all(kept >= lo) and np.all(kept <= hi):
        return kept, scales, False
    if effort is not None and (np.any(base < lo) or np.any(base > hi)):
        kept, scales, _ = limit_torque(base, terms, -effort, effort)
        return np.clip(kept, lo, hi), scales, True
    for k in range(len(terms) - 1, -1, -1):
        below = base + sum(terms[:k]) if k else base
        alpha = _max_scale(below, terms[k], lo, hi)
        if alpha >= 0.0:
            scales[k] = alpha
            return below + alpha * terms[k], scales, False
        scales[k] = 0.0
    return np.clip(base, lo, hi), scales, True


# How near its tick's bound a command counts as limited [Nm]: the bound is reached by a scale
# or a clip, exactly up to rounding.
_ON_THE_BOX = 1e-9


class TorqueLimiter(LeafSystem):
    """Effort and rate limits on the commanded torque that shed the lowest priority first.

    The demand is τ_d = base + Σ_k w_k term_k with w_k = `task_weight_commanded` (1 when not
    connected; the safety supervisor lowers it in its fallback); `limit_torque` brings it within
    [max(−τ_max, τ_prev − ρ h), min(τ_max, τ_prev + ρ h)], where τ_prev is the last command sent
    toward the motors (`torque_sent`, kept in the discrete state by the periodic update; the
    output does not feed through it) and ρ the rate limit. The first tick has no τ_prev: the
    rate limit starts from the first tick's command, so holding gravity at t = 0 is not clipped.

    Why τ_prev is the command sent and not the torque the motors apply: a rate limit bounds the
    change between two consecutive commands, and only the sender knows the last one. Between
    controller and motors there are k ticks of delay (one on every real robot); the torque
    applied over the step just taken is the command of k ticks before. A box centred on it is
    centred on where the arm was told to be k ticks ago: once the demand moves faster than ρ,
    every tick is clipped against a stale centre, the applied torque lags the demand by a
    growing amount, and that lag, fed back through the arm and the delay, is a phase lag the
    tasks' loop cannot absorb — a limit cycle of the whole arm at about the tasks' bandwidth,
    with torques well inside the effort limits, so nothing else sees it. Centred on the last
    command sent, the box clips only while the demand itself moves faster than ρ, and a loop
    that is stable without the limit stays stable with it (tests/test_rate_limit.py sweeps
    gains and delays). The builder connects `torque_sent` to the plant's net actuation when the
    command reaches the plant directly, and to the limiter's own output when a delay line takes
    it (the line samples that output in the same update).

    .. pydrake_system::

        name: TorqueLimiter
        input_ports:
        - base_generalized_force_commanded
        - term_1_generalized_force_commanded
        - ...
        - term_m_generalized_force_commanded
        - task_weight_commanded
        - torque_sent
        output_ports:
        - generalized_force_commanded
        - generalized_force_desired
        - limiting_estimated
        - command_limited_estimated

    `limiting_estimated` is [α_1 … α_m, clipped]: the scale of each term and 1 when the final
    per-joint guard acted. `command_limited_estimated` is [1] when the last command sent was
    limited (it lay on its tick's box), [0] otherwise.

    Args:
        num_velocities: nv.
        num_terms: m, the shed-able terms in priority order (the levels, then the null space).
        effort: τ_max per joint [Nm], (nv,).
        rate: ρ per joint [Nm/s], (nv,); 0 for no rate limit.
        time_step: the controller period h [s].
    """

    def __init__(self, *, num_velocities: int, num_terms: int, effort, rate, time_step: float):
        super().__init__()
        n = int(num_velocities)
        self._effort = np.broadcast_to(np.asarray(effort, dtype=float), (n,)).copy()
        self._rate = np.broadcast_to(np.asarray(rate, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(self._effort)) or np.any(self._effort <= 0):
            raise ConfigError("limits.effort", list(effort), f"{n} positive limits [Nm]")
        if not np.all(np.isfinite(self._rate)) or np.any(self._rate < 0):
            raise ConfigError("limits.rate", list(rate), f"{n} non-negative limits")
        self._step = self._rate * float(time_step)  # the largest change in one tick [Nm]
        self._all_rated = bool(np.all(self._step > 0.0))
        self._h = float(time_step)
        self.effort = self._effort
        self.rate = self._rate
        m = int(num_terms)
        self._tau_slot = slice(0, n)
        self._demand_slot, self._applied_slot = slice(0, n), slice(n, 2 * n)
        self._limiting_slot = slice(2 * n, 2 * n + m + 1)
        self._compiled = safety_kernel.prepare_limiter(m)  # compile or load it now, not in a tick
        self._base = self.DeclareVectorInputPort("base_generalized_force_commanded", n)
        self._terms = [
            self.DeclareVectorInputPort(f"term_{k + 1}_generalized_force_commanded", n)
            for k in range(int(num_terms))
        ]
        self._weight = self.DeclareVectorInputPort("task_weight_commanded", 1)
        self._sent = self.DeclareVectorInputPort("torque_sent", n)
        # [τ_prev (nv), started (1), whether τ_prev was limited (1)]
        self._previous = self.DeclareDiscreteState(n + 2)
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)
        tickets = {self.input_port_ticket(p.get_index()) for p in [self._base, *self._terms]}
        tickets |= {
            self.input_port_ticket(self._weight.get_index()),
            self.discrete_state_ticket(self._previous),
        }
        self.DeclareVectorOutputPort(
            "generalized_force_commanded", n, self._calc_applied, prerequisites_of_calc=tickets
        )
        self.DeclareVectorOutputPort(
            "generalized_force_desired", n, self._calc_demand, prerequisites_of_calc=tickets
        )
        self.DeclareVectorOutputPort(
            "limiting_estimated",
            len(self._terms) + 1,
            self._calc_limiting,
            prerequisites_of_calc=tickets,
        )
        # From the state alone, so a reader's update does not re-run the tick at the new state.
        self.DeclareVectorOutputPort(
            "command_limited_estimated",
            1,
            self._calc_command_limited,
            prerequisites_of_calc={self.discrete_state_ticket(self._previous)},
        )
        self._cache = self.DeclareCacheEntry(
            "limited",
            ValueProducer(allocate=lambda: AbstractValue.Make(None), calc=self._calc_limited),
            prerequisites_of_calc=tickets,
        )

    def box(self, previous: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The bounds [lo, hi] of this tick, (nv,) each, from the discrete state."""
        n = self._effort.size
        lo, hi = -self._effort, self._effort.copy()
        if previous[n] > 0.5:
            tau = previous[:n]
            if self._all_rated:  # the usual case: no np.where needed, the same bounds
                return np.maximum(lo, tau - self._step), np.minimum(hi, tau + self._step)
            rated = self._step > 0.0
            lo = np.where(rated, np.maximum(lo, tau - self._step), lo)
            hi = np.where(rated, np.minimum(hi, tau + self._step), hi)
        return lo, hi

    def _calc_limited(self, context: Context, value) -> None:
        # The cache holds [demand (nv), applied (nv), α_1 … α_m, clipped] in one array.
        previous = context.get_discrete_state().value(self._previous)
        weight = self._weight.Eval(context)[0] if self._weight.HasValue(context) else 1.0
        base = self._base.Eval(context)
        terms = [p.Eval(context) for p in self._terms]
        if self._compiled:  # the usual tick: the demand is inside the box, nothing is shed
            limited = safety_kernel.demand_within_box(
                base, tuple(terms), float(weight), previous, self._effort, self._step
            )
            if limited.size:
                value.set_value(limited)
                return
        if weight != 1.0:  # while the tasks run (1 · τ is τ) no product is needed
            terms = [weight * term for term in terms]
        lo, hi = self.box(previous)
        demand = base + sum(terms) if terms else base
        applied, scales, clipped = limit_torque(base, terms, lo, hi, self._effort)
        value.set_value(np.concatenate([demand, applied, scales, [float(clipped)]]))

    def _calc_applied(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._cache.Eval(context)[self._applied_slot])

    def _calc_demand(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._cache.Eval(context)[self._demand_slot])

    def _calc_limiting(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._cache.Eval(context)[self._limiting_slot])

    def _calc_command_limited(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state().value(self._previous)[-1:])

    def _update(self, context: Context, discrete_state) -> None:
        # The framework hands over a copy of the current state. The command sent was limited
        # when it lies on its tick's box: a shed term is scaled as far as the box allows, and a
        # clipped joint sits on it.
        previous = discrete_state.get_mutable_value(self._previous)
        sent = self._sent.Eval(context)
        lo, hi = self.box(previous)
        limited = bool(np.any(sent <= lo + _ON_THE_BOX) or np.any(sent >= hi - _ON_THE_BOX))
        previous[self._tau_slot] = sent
        previous[-2] = 1.0
        previous[-1] = float(limited)
