"""The loop watchdog: a controller loop that has gone wrong without a large external torque.

The §5.4 supervisor watches the observer's residual, which a person's push raises. A loop can
also fail with no push at all — gains too stiff for the sampled loop and its delay, a limit that
the demand keeps running into — and then the residual stays small while the arm swings. The
watchdog sees such a loop by three signs, each of which a healthy run never shows:

- **sustained limiting**: the torque limiter shedding or clipping on most ticks. A leaky
  counter rises by h on a limited tick and falls by h on a free one; it passes `limited_time`
  only after that much more limited than free time (all ticks limited: `limited_time` s);
  isolated clipped ticks, such as encoder noise causes, keep it near zero. A third of it is
  enough while level 1 is held (below) and off its target by more than SETTLE_BAND: a loop
  whose normal operation needs more torque rate than the limit allows swings from the start,
  while the healthy transients that the limit clips for longer — a re-approach after the
  fallback — are not held yet;
- **joint velocity**: |q̇_j| beyond `velocity_fraction` of the model's velocity limit;
- **task error**: level 1's error (its position and orientation rows, in m and in ε ≈ half
  the angle) beyond `error_bound` while the level is held to its target: from the first tick
  of the tasks when they start within the bound (a regulation case, where a loop unstable from
  the start must be caught), else once the level has settled, within SETTLE_BAND for
  SETTLE_TIME. Nothing may disturb level 1, and the observer cancels what pushes it, so a held
  level 1 stays near its target, even in a push. An approach from farther, or a re-approach
  after the fallback that overshoots its target, is not judged before it settles: that is the
  transient of a healthy loop. Lower levels are not watched, since they may legitimately lose
  their targets to the levels above (Remark 3, a singular level).

None of them counts while the supervisor has the tasks weighted down (its fallback or its
approach from a singular start): the minima follow the errors then. The first sign latches a
fault, which the supervisor turns into its joint impedance for good (`SafetySupervisor`, mode
LOOP_FAULT): a loop that failed once would fail again if the tasks came back with the same
gains.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from drake_prioctl.controller.task_level import desired_value
from drake_prioctl.controller.tasks import TaskInputs

#: The reasons of a fault, as reported in `loop_fault_estimated`.
REASONS = {1.0: "sustained_limiting", 2.0: "joint_velocity", 3.0: "task_error"}
LIMITING, VELOCITY, TASK_ERROR = 1.0, 2.0, 3.0

#: Level 1 has settled once its error has stayed within SETTLE_BAND [m, ε] for SETTLE_TIME [s].
SETTLE_BAND, SETTLE_TIME = 1e-3, 0.1

# The watchdog's discrete state, by slot: the leaky counter [s], then the fault [faulted, time,
# reason, index (the joint, 0-based, or −1), value], then whether the tasks ran last tick,
# whether level 1 is held to its target (its error judged), and how long it has been within
# the settle band [s].
_COUNTER, _FAULTED, _T, _REASON, _INDEX, _VALUE, _RUNNING, _HELD, _SETTLE = range(9)
_FAULT = slice(_FAULTED, _RUNNING)


def watch(
    memory: np.ndarray,
    *,
    limited: bool,
    v: np.ndarray,
    v_max: np.ndarray,
    error: float,
    tasks_run: bool,
    t: float,
    h: float,
    limited_time: float,
    velocity_fraction: float,
    error_bound: float,
) -> np.ndarray:
    """One tick of the watchdog: the next discrete state from this one (pure).

    `error` is the norm of level 1's watched rows, `v` (nv,) the measured joint velocities and
    `v_max` (nv,) their limits. A latched fault is kept as it is.
    """
    m = memory.copy()
    if m[_FAULTED] > 0.5:
        return m
    if not tasks_run:
        m[_COUNTER], m[_RUNNING], m[_HELD], m[_SETTLE] = 0.0, 0.0, 0.0, 0.0
        return m
    if m[_RUNNING] < 0.5:  # the tasks (re)start: held at once if they start near the target
        m[_RUNNING], m[_HELD] = 1.0, float(error <= error_bound)
    held = m[_HELD] > 0.5
    if not held:
        m[_SETTLE] = m[_SETTLE] + h if error <= SETTLE_BAND else 0.0
        m[_HELD] = float(m[_SETTLE] >= SETTLE_TIME - 1e-12)
    m[_COUNTER] = max(0.0, m[_COUNTER] + (h if limited else -h))
    speed = np.abs(v) / v_max
    off_target = held and error > SETTLE_BAND
    if m[_COUNTER] >= (limited_time / 3.0 if off_target else limited_time) - 1e-12:
        m[_FAULT] = [1.0, t, LIMITING, -1.0, m[_COUNTER]]
    elif speed.size and speed.max() > velocity_fraction:
        j = int(np.argmax(speed))
        m[_FAULT] = [1.0, t, VELOCITY, j, v[j]]
    elif held and error > error_bound:
        m[_FAULT] = [1.0, t, TASK_ERROR, -1.0, error]
    return m


def quiet(memory: np.ndarray, limited: bool, error: float, weight: float) -> bool:
    """Whether `watch` leaves `memory` as it is on a tick whose joints are all within their
    velocity bound: the tasks run and hold level 1 within the settle band, nothing is limited
    and the counter is empty (the usual tick)."""
    return (
        weight >= 1.0
        and not limited
        and error <= SETTLE_BAND
        and memory[_COUNTER] == 0.0
        and memory[_RUNNING] > 0.5
        and memory[_HELD] > 0.5
    )


def initial_memory() -> np.ndarray:
    """No fault, an empty counter, the tasks not started yet."""
    return np.zeros(_SETTLE + 1)


class LoopWatchdog(LeafSystem):
    """Watches the controller's own loop for the signs of a failure without a push (see the
    module docstring) and latches a fault.

    .. pydrake_system::

        name: LoopWatchdog
        input_ports:
        - state_estimated
        - arm_dynamics
        - command_limited_estimated
        - task_weight_commanded
        - <task>_desired (one per watched task with a reference)
        output_ports:
        - loop_fault_estimated

    `loop_fault_estimated` is [faulted, time, reason, index, value]: reason 1 sustained limiting
    (value: the counter [s]), 2 joint velocity (index: the joint, 0-based, value: q̇ [rad/s]),
    3 level 1's task error (value: its norm); index is −1 where no joint applies.

    It reads what the periodic updates read anyway at the new state — the measured state, the
    `ArmDynamicsSystem`'s `arm_dynamics` (level 1's task kinematics are in it) and the
    limiter's state-only `command_limited_estimated` — never a port of the tick's torque, which
    an update would otherwise compute a second time.

    Args:
        velocity_limits: the model's joint velocity limits [rad/s], (nv,).
        tasks: level 1's task objects; its position and orientation tasks are watched (by
            their `units`, m or rad).
        limited_time, velocity_fraction, error_bound: the thresholds (module docstring).
        time_step: the controller period [s].
    """

    def __init__(
        self,
        *,
        velocity_limits,
        tasks,
        limited_time: float,
        velocity_fraction: float,
        error_bound: float,
        time_step: float,
    ):
        super().__init__()
        self._v_max = np.asarray(velocity_limits, dtype=float).copy()
        n = self._v_max.size
        self._tasks = [(k, task) for k, task in enumerate(tasks) if task.units in ("m", "rad")]
        #: The tasks watched; each with a reference reads it on its own `<task>_desired` input.
        self.tasks = [task for _, task in self._tasks]
        self._h = float(time_step)
        self._args = dict(
            limited_time=float(limited_time),
            velocity_fraction=float(velocity_fraction),
            error_bound=float(error_bound),
        )
        self._velocity_bound = float(velocity_fraction) * self._v_max
        self._state = self.DeclareVectorInputPort("state_estimated", 2 * n)
        self._dynamics = self.DeclareAbstractInputPort("arm_dynamics", AbstractValue.Make(None))
        self._limited = self.DeclareVectorInputPort("command_limited_estimated", 1)
        self._weight = self.DeclareVectorInputPort("task_weight_commanded", 1)
        self._desired = {
            k: self.DeclareVectorInputPort(f"{task.name}_desired", task.desired_size)
            for k, task in self._tasks
            if task.desired_size > 0
        }
        self._memory = self.DeclareDiscreteState(initial_memory())
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "loop_fault_estimated",
            _RUNNING - _FAULTED,
            self._calc_fault,
            prerequisites_of_calc={self.discrete_state_ticket(self._memory)},
        )

    def _calc_fault(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state().value(self._memory)[_FAULT])

    def _error(self, context: Context) -> float:
        """The norm of level 1's position and orientation errors at the new state."""
        kinematics = self._dynamics.Eval(context).task_kinematics[0]
        errors = [task.error(kinematics[k], self._inputs(context, k)) for k, task in self._tasks]
        return float(np.linalg.norm(np.concatenate(errors))) if errors else 0.0

    def _inputs(self, context: Context, k: int) -> TaskInputs | None:
        value = desired_value(self._desired.get(k), context)
        return None if value is None else TaskInputs(desired=value)

    def _slow(self, x: np.ndarray) -> bool:
        """Every joint within its share of the velocity limit."""
        v = x[self._v_max.size :]
        return bool(np.all(np.abs(v) <= self._velocity_bound))

    def _update(self, context: Context, discrete_state) -> None:
        memory = context.get_discrete_state().value(self._memory)
        if memory[_FAULTED] > 0.5:  # latched: nothing changes any more
            return
        limited = self._limited.Eval(context)[0] > 0.5
        x = self._state.Eval(context)
        error = self._error(context)
        weight = self._weight.Eval(context)[0] if self._weight.HasValue(context) else 1.0
        if quiet(memory, limited, error, weight) and self._slow(x):
            return  # `watch` would return the state as it is; the update holds a copy of it
        after = watch(
            memory,
            limited=limited,
            v=x[self._v_max.size :],
            v_max=self._v_max,
            error=error,
            tasks_run=weight >= 1.0,
            t=context.get_time(),
            h=self._h,
            **self._args,
        )
        discrete_state.set_value(self._memory, after)
