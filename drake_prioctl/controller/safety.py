"""The safety layer between the controller and the robot: a torque limiter that keeps priority.

The per-tick math is in pure numpy functions (`limit_torque`), which the LeafSystems call.
"""

import json

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    EventStatus,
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


# The supervisor's discrete state, by slot: mode, β (blend, 0 → 1), calm time [s], then the last
# engagement: time, joint, value, reason; then q_hold (nv).
_MODE, _BLEND, _CALM, _T, _JOINT, _VALUE, _REASON, _HOLD = range(8)
#: The supervisor's modes: the tasks run, the §5.4 fallback, the approach from a singular start,
#: and the latched fallback after a loop fault (systems/watchdog.py).
TASKS, FALLBACK, APPROACH, LOOP_FAULT = 0.0, 1.0, 2.0, 3.0


def supervise(
    memory: np.ndarray,
    q: np.ndarray,
    ratio: np.ndarray,
    residual: np.ndarray,
    t: float,
    h: float,
    engage: float,
    release: float,
    dwell: float,
    blend: float,
    approach_tolerance: float = 0.1,
    fault: np.ndarray | None = None,
) -> np.ndarray:
    """One tick of the §5.4 supervisor: the next discrete state from this one (pure).

    `ratio` (nv,) is |r_j| / τ_max,j. A joint above `engage` switches to the fallback at once,
    holding the configuration q of this tick; the fallback is left once every joint has stayed
    below `release` for `dwell` seconds. β moves toward the mode at 1/`blend` per second, so
    the hand-over both ways is a ramp, not a jump.

    Mode APPROACH (2) is the start from a singular configuration: the same full-joint impedance,
    toward the held q_d instead of a q where it engaged, left once every joint is within
    `approach_tolerance` [rad] of it and the estimate has been calm for `dwell`; a push past
    `engage` during it switches to the ordinary fallback.

    Mode LOOP_FAULT (3) follows a latched `fault` of the loop watchdog ([faulted, time, reason,
    index, value], systems/watchdog.py): the same joint impedance, holding q of this tick, and
    never left — neither a residual nor a calm spell hands the tasks back.
    """
    m = memory.copy()
    j = int(np.argmax(ratio))
    if m[_MODE] == LOOP_FAULT:
        pass
    elif fault is not None and fault[0] > 0.5:
        m[_MODE], m[_CALM], m[_T] = LOOP_FAULT, 0.0, fault[1]
        m[_JOINT], m[_VALUE], m[_REASON] = fault[3], fault[4], fault[2]
        m[_HOLD:] = q
    elif m[_MODE] != FALLBACK and ratio[j] > engage:
        m[_MODE], m[_CALM], m[_T], m[_JOINT], m[_VALUE] = FALLBACK, 0.0, t, j, residual[j]
        m[_REASON] = 0.0
        m[_HOLD:] = q
    elif m[_MODE] != TASKS:  # FALLBACK, or the APPROACH from a singular start
        m[_CALM] = m[_CALM] + h if float(ratio.max()) < release else 0.0
        near = m[_MODE] == FALLBACK or float(np.max(np.abs(q - m[_HOLD:]))) < approach_tolerance
        if near and m[_CALM] >= dwell - 1e-12:
            m[_MODE], m[_CALM] = TASKS, 0.0
    step = h / blend if blend > 0.0 else 1.0
    m[_BLEND] = float(np.clip(m[_BLEND] + (step if m[_MODE] > 0.5 else -step), 0.0, 1.0))
    return m


# How near its limit a joint's residual may be the limit's reaction [rad]: the joint bounces off
# the constraint by a few degrees while the observer's estimate of it decays (1/K_obs ≈ 7 ms).
LIMIT_TOLERANCE = 0.05


def limit_reaction(
    q: np.ndarray, residual: np.ndarray, lower: np.ndarray, upper: np.ndarray, tolerance: float
) -> np.ndarray:
    """Which joints' residual is the plant's joint-limit reaction, (nv,) bool (pure).

    Drake's joint-limit constraint acts on that joint's coordinate alone, pushing away from the
    limit: a joint within `tolerance` [rad] of its lower limit with r_j > 0, or of its upper limit
    with r_j < 0, reads its own constraint in r_j, not a push. (A push on the same joint in the
    same direction is hidden with it; every other joint's estimate is unchanged.)
    """
    return ((q - lower < tolerance) & (residual > 0.0)) | (
        (upper - q < tolerance) & (residual < 0.0)
    )


class SafetySupervisor(LeafSystem):
    """The fallback of §5.4: compliant joint impedance in the full joint space when the
    observer's estimate of the external torque passes a limit.

    Each tick `supervise` compares |r_j| with `engage` τ_max,j (a fraction of the torque limits).
    Past it, the tasks are handed over within one tick to K (q_hold − q) − B q̇ through all joints,
    holding the configuration of that tick, with β ramping over `blend` seconds:
    `task_weight_commanded` = 1 − β multiplies every task term in the `TorqueLimiter`, and
    `generalized_force_commanded` = β (K (q_hold − q) − B q̇) is added to its base. When every
    |r_j| has stayed below `release` τ_max,j for `dwell` seconds, β ramps back to 0 and the tasks
    re-approach their targets from where the arm is, through their bounded commands — no jump.
    All of it lives in the discrete state.

    .. pydrake_system::

        name: SafetySupervisor
        input_ports:
        - state_estimated
        - external_generalized_force_estimated
        - loop_fault_estimated
        output_ports:
        - task_weight_commanded
        - generalized_force_commanded
        - safety_state_estimated

    `safety_state_estimated` is [mode, β, time, joint, value, reason] of the last engagement
    (reason: 0 the residual, else the watchdog's reason code). `loop_fault_estimated` is the
    `LoopWatchdog`'s output; unconnected, no loop fault is ever seen.

    A singular start (`start_toward`, given by the builder when a task level is singular at
    q_initial): the tasks cannot choose a branch there — the healthy directions of a stretched
    arm drive the light distal joints, which can take the arm onto another solution (measured:
    from q = 0 joint 6 went toward −120° while q_d has +60°, 0.18 m off for good). So the
    supervisor starts in mode APPROACH, β = 1: the same compliant impedance K (q_d − q) − B q̇
    through all joints (its spring saturated at ±`approach_step`), toward q_d — which solves the
    tasks — and hands back to them once the arm
    is within `approach_tolerance` of q_d, through the same blend (`supervise`). Its event is
    {kind: "singular_start", joint: null, value: the smallest relative σ at q_initial}.

    Args:
        num_velocities: nv (= nq for the arm).
        effort: τ_max per joint [Nm], (nv,).
        engage, release: thresholds as fractions of τ_max (release < engage).
        dwell: time below `release` before the tasks resume [s].
        blend: duration of the hand-over ramp [s].
        stiffness: K per joint [Nm/rad], (nv,).
        damping: B [Nm s/rad].
        time_step: the controller period [s].
        start_toward: q_d [rad], (nv,), to start in mode APPROACH (a singular start), or None.
        start_sigma: the smallest relative σ of a level at q_initial (reported in the event).
        approach_tolerance: how near q_d the approach hands back to the tasks [rad].
        approach_step: the approach's spring acts on q_d − q clipped to ± this [rad], so the
            arm moves toward q_d at about K·step/B instead of swinging past it (from q = 0,
            the unclipped spring took joint 4 to its limit).
        position_limits: (lower, upper) [rad], (nv,) each, or None. With them, a joint at its
            limit whose residual is the limit's reaction (`limit_reaction`, within
            LIMIT_TOLERANCE)
            does not count toward `engage`: the observer sees the plant's joint-limit
            constraint as an external torque, and that is not a person pushing.
    """

    def __init__(
        self,
        *,
        num_velocities: int,
        effort,
        engage: float,
        release: float,
        dwell: float,
        blend: float,
        stiffness,
        damping: float,
        time_step: float,
        position_limits=None,
        start_toward=None,
        start_sigma: float = 0.0,
        approach_tolerance: float = 0.1,
        approach_step: float = 0.2,
    ):
        super().__init__()
        n = int(num_velocities)
        self._position_limits = None
        if position_limits is not None:
            lower, upper = position_limits
            self._position_limits = (np.asarray(lower, float), np.asarray(upper, float))
        self._effort = np.broadcast_to(np.asarray(effort, dtype=float), (n,)).copy()
        self._K = np.broadcast_to(np.asarray(stiffness, dtype=float), (n,)).copy()
        self._B = float(damping)
        self._approach_step = float(approach_step)
        self._h = float(time_step)
        self._args = dict(
            engage=engage,
            release=release,
            dwell=dwell,
            blend=blend,
            approach_tolerance=float(approach_tolerance),
        )
        self.effort = self._effort
        self._engage = float(engage)
        self._zeros = np.zeros(n)  # the torque while the tasks run (SetFromVector copies it)
        self._reported = np.array([_MODE, _BLEND, _T, _JOINT, _VALUE, _REASON])
        self._compiled = safety_kernel.available()
        self._state = self.DeclareVectorInputPort("state_estimated", 2 * n)
        self._residual = self.DeclareVectorInputPort("external_generalized_force_estimated", n)
        self._fault = self.DeclareVectorInputPort("loop_fault_estimated", 5)
        initial = np.zeros(_HOLD + n)
        if start_toward is not None:  # a singular start: approach q_d in joint space first
            initial[_MODE], initial[_BLEND], initial[_JOINT] = APPROACH, 1.0, -1.0
            initial[_VALUE] = float(start_sigma)
            initial[_HOLD:] = np.asarray(start_toward, dtype=float).reshape(n)
        self._memory = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)
        memory_ticket = {self.discrete_state_ticket(self._memory)}
        self.DeclareVectorOutputPort(
            "task_weight_commanded", 1, self._calc_weight, prerequisites_of_calc=memory_ticket
        )
        self.DeclareVectorOutputPort(
            "generalized_force_commanded",
            n,
            self._calc_torque,
            prerequisites_of_calc=memory_ticket | {self.input_port_ticket(self._state.get_index())},
        )
        self.DeclareVectorOutputPort(
            "safety_state_estimated", 6, self._calc_state, prerequisites_of_calc=memory_ticket
        )

    def _memory_value(self, context: Context) -> np.ndarray:
        return context.get_discrete_state().value(self._memory)

    def _calc_weight(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector([1.0 - self._memory_value(context)[_BLEND]])

    def _calc_torque(self, context: Context, output: BasicVector) -> None:
        m = self._memory_value(context)
        if m[_BLEND] <= 0.0:  # the tasks run: no torque, and no need to read the state
            output.SetFromVector(self._zeros)
            return
        n = self._effort.size
        x = self._state.Eval(context)
        q, v = x[:n], x[n:]
        error = m[_HOLD:] - q
        if m[_MODE] == APPROACH:  # a saturated spring, so the arm does not swing past q_d
            error = np.clip(error, -self._approach_step, self._approach_step)
        output.SetFromVector(m[_BLEND] * (self._K * error - self._B * v))

    def _calc_state(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._memory_value(context)[self._reported])

    def _update(self, context: Context, discrete_state) -> None:
        r = self._residual.Eval(context)
        memory = self._memory_value(context)
        fault = self._fault.Eval(context) if self._fault.HasValue(context) else None
        if fault is not None and fault[0] > 0.5 and memory[_MODE] != LOOP_FAULT:
            quiet = False  # a new loop fault: `supervise` takes it, whatever the residual says
        elif self._compiled:
            quiet = safety_kernel.supervisor_quiet(r, self._effort, memory, self._engage)
        else:
            quiet = memory[_MODE] == TASKS and memory[_BLEND] <= 0.0
            quiet = quiet and (np.abs(r) / self._effort).max() <= self._engage
        if quiet:
            # The tasks run and nothing engages (masking joint-limit reactions below only lowers
            # the ratio): `supervise` would return the state as it is, and the framework hands
            # this update a copy of it.
            return
        ratio = np.abs(r) / self._effort
        x = self._state.Eval(context)
        n = self._effort.size
        if self._position_limits is not None:
            ratio[limit_reaction(x[:n], r, *self._position_limits, LIMIT_TOLERANCE)] = 0.0
        memory = supervise(
            memory,
            x[:n],
            ratio,
            r,
            context.get_time(),
            self._h,
            **self._args,
            fault=fault,
        )
        discrete_state.set_value(self._memory, memory)


def track_singular(memory: np.ndarray, sigma: np.ndarray, t: float, threshold: float) -> np.ndarray:
    """One tick of the singularity events: per level [active, start, min σ] (pure).

    A level is in an event while its relative σ_min is below `threshold`; the event keeps its
    start time and the smallest σ seen, until σ comes back above the threshold.
    """
    m = memory.reshape(-1, 3).copy()
    below = sigma < threshold
    starting = below & (m[:, 0] < 0.5)
    m[starting, 1] = t
    m[starting, 2] = sigma[starting]
    m[below, 2] = np.minimum(m[below, 2], sigma[below])
    m[:, 0] = below
    return m.reshape(-1)


def closed_events(before: np.ndarray, after: np.ndarray, t: float) -> list[dict]:
    """The events that `track_singular` ended this tick (active in `before`, not in `after`), as
    {level (1-based), start, end, min_sigma}; `end` is the first tick back above the threshold."""
    a, b = before.reshape(-1, 3), after.reshape(-1, 3)
    return [
        {"level": int(k) + 1, "start": float(a[k, 1]), "end": float(t), "min_sigma": float(a[k, 2])}
        for k in np.flatnonzero((a[:, 0] > 0.5) & (b[:, 0] < 0.5))
    ]


def event_list(closed, memory: np.ndarray, t: float) -> list[dict]:
    """Every event so far, by start time: the `closed` ones and those still open at time `t`
    (their `end` is `t`)."""
    still = closed_events(memory, np.zeros_like(memory), t)  # every open event, ending at t
    return sorted([*closed, *still], key=lambda e: (e["start"], e["level"]))


class SingularityMonitor(LeafSystem):
    """Every level's conditioning and its singularity events, each tick (Remark 4).

    Reads each level's relative σ_min (`Level.sigma`, set by the hierarchy's singularity
    handling) and keeps, per level, whether it is in an event (σ below `threshold`), when the
    event started and the smallest σ so far, in its discrete state (`track_singular`), and the
    events that have ended in its abstract state (`closed_events`, kept as JSON text: pydrake
    deep-copies a Python object held in the state at every unrestricted update, that is every
    tick, while a str is copied in C++; JSON writes each float by its repr, so it reads back
    exactly). A lower level that loses
    rank to the levels above shows here: none vanishes silently.

    .. pydrake_system::

        name: SingularityMonitor
        input_ports:
        - hierarchy
        output_ports:
        - relative_sigma_estimated
        - singularity_events_estimated

    `singularity_events_estimated` is the list of events so far, each a dict {level, start,
    end, min_sigma} (an open event ends at the context's time): metrics.json's
    `singularity.events` is this port at the end of the run.

    Args:
        num_levels: the task levels (l − 1).
        threshold: the relative σ below which a level is singular (hierarchy.singular_start).
        time_step: the controller period [s].
    """

    def __init__(self, *, num_levels: int, threshold: float, time_step: float):
        super().__init__()
        self._levels = int(num_levels)
        self._threshold = float(threshold)
        self._compiled = safety_kernel.available()
        self._hierarchy = self.DeclareAbstractInputPort("hierarchy", AbstractValue.Make(None))
        self._memory = self.DeclareDiscreteState(3 * self._levels)
        self._closed = self.DeclareAbstractState(AbstractValue.Make("[]"))
        self.DeclarePeriodicUnrestrictedUpdateEvent(float(time_step), 0.0, self._update)
        # The same update as a forced event, which a simulation never triggers: `bench` times
        # the tick's updates with it (pydrake offers no call for one periodic unrestricted event).
        self.DeclareForcedUnrestrictedUpdateEvent(self._forced_update)
        self.DeclareVectorOutputPort(
            "relative_sigma_estimated",
            self._levels,
            self._calc_sigma,
            prerequisites_of_calc={self.input_port_ticket(self._hierarchy.get_index())},
        )
        self.DeclareAbstractOutputPort(
            "singularity_events_estimated",
            lambda: AbstractValue.Make([]),
            self._calc_events,
            prerequisites_of_calc={
                self.discrete_state_ticket(self._memory),
                self.abstract_state_ticket(self._closed),
                self.time_ticket(),
            },
        )

    def _sigma(self, context: Context) -> np.ndarray:
        levels = self._hierarchy.Eval(context).hierarchy.levels[: self._levels]
        return np.array([level.sigma for level in levels])

    def _calc_sigma(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._sigma(context))

    def _calc_events(self, context: Context, output) -> None:
        memory = context.get_discrete_state().value(self._memory)
        closed = json.loads(context.get_abstract_state(self._closed).get_value())
        output.set_value(event_list(closed, memory, context.get_time()))

    def _forced_update(self, context: Context, state) -> EventStatus:
        self._update(context, state)
        return EventStatus.Succeeded()

    def _update(self, context: Context, state) -> None:
        memory = context.get_discrete_state().value(self._memory)
        sigma = self._sigma(context)
        if self._compiled:
            quiet = safety_kernel.monitor_quiet(sigma, memory, self._threshold)
        else:
            quiet = sigma.min() >= self._threshold and not memory[::3].any()
        if quiet:
            # No event open and none starting: `track_singular` would return `memory` as it is,
            # and the framework hands this update a copy of the state.
            return
        t = context.get_time()
        after = track_singular(memory, sigma, t, self._threshold)
        ended = closed_events(memory, after, t)
        state.get_mutable_discrete_state(self._memory).set_value(after)
        if ended:
            closed = json.loads(context.get_abstract_state(self._closed).get_value())
            state.get_mutable_abstract_state(self._closed).set_value(json.dumps(closed + ended))
