"""The safety supervisor: it watches the residual and the limiter, and fades the tasks out to the
joint impedance when a limit or a fault calls for it.

The per-tick math is in pure numpy functions (`supervise`), which the LeafSystem calls.
"""

import numpy as np
from pydrake.systems.framework import (
    BasicVector,
    Context,
    LeafSystem,
)

from drake_prioctl.fast import safety_kernel

# The supervisor's discrete state, by slot: mode, β (blend, 0 → 1), calm time [s], then the last
# engagement: time, joint, value, reason; then q_hold (nv).
_MODE, _BLEND, _CALM, _T, _JOINT, _VALUE, _REASON, _HOLD = range(8)
#: The supervisor's modes: the tasks run, the §5.4 fallback, the approach from a singular start,
#: and the latched fallback after a loop fault (watchdog.py).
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
