"""`TaskLevelController`: one task level of eq 19, with its observer term (eqs 23–25).

The prioritized controller is one LeafSystem per term, sharing one per-tick hierarchy.

The torque law is eq 19 as read in docs/paper_readings.md:

    τ = Σ_{i<l} J̄_iᵀ [Λ̄_i (ẍ_c,i − J̄̇_i q̇) − J̄_i^#ᵀ r] + J̄_lᵀ f_l + C q̇ + g,

one term per system: `TaskLevelController` (levels 1..l−1, eqs 23–25 with their observer term
−Λ̄_i⁻¹ J̄_i^#ᵀ r, so Λ̄_i times it is −J̄_i^#ᵀ r), `NullSpaceImpedance` (level l, eq 26) and
`GravityCoriolisCompensation` (C q̇ + g). `ArmDynamicsSystem` computes M, C q̇, τ_g and Ṁ once
per tick, `TaskHierarchy` the task kinematics and eqs 6–15; they hand them to the others on
abstract ports, so no stage recomputes them and none adds a delay: every output is a direct
function of x(k) (and of r(k), stored by the observer when the plant reached x(k)), evaluated when
the plant takes its next step. The observer's update at tick k−1 already evaluates both at x(k);
the controller at tick k reuses them from the cache.
"""

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

from drake_prioctl.controller.hierarchy_system import HierarchySnapshot
from drake_prioctl.controller.level_inertia import protect_levels
from drake_prioctl.controller.limiter import within
from drake_prioctl.controller.tasks import TaskInputs


def bounded(command: np.ndarray, limit: float) -> np.ndarray:
    """`command` scaled down to norm `limit` when longer (limit 0: unchanged); direction kept."""
    if limit <= 0.0:
        return command
    norm = math.sqrt(float(np.dot(command, command)))
    return command * (limit / norm) if norm > limit else command


def saturated_command(
    kp: np.ndarray,
    kd: np.ndarray,
    error: np.ndarray,
    xdot: np.ndarray,
    max_velocity: float,
    max_acceleration: float,
) -> np.ndarray:
    """kp e − kd ẋ written as kd (v_d − ẋ), v_d = (kp/kd) e bounded to |v_d| ≤ max_velocity.

    Identical to eqs 24–25 while |v_d| is within the bound (the shipped cases), so a far target
    is approached at a bounded speed instead of with a huge acceleration; the result is then
    bounded to |ẍ_c| ≤ max_acceleration. 0 turns a bound off.
    """
    return command_toward(kp / kd, kd, error, xdot, max_velocity, max_acceleration)


def command_toward(
    ratio, kd, error, xdot, max_velocity: float, max_acceleration: float, feedforward=None
):
    """`saturated_command` with its ratio kp/kd given (a level computes it once); with
    `feedforward` = (ẋ_d, ẍ_d) of a moving reference, kd (v_d + ẋ_d − ẋ) + ẍ_d, bounded."""
    v_d = ratio * error
    if max_velocity > 0.0:
        v_d = bounded(v_d, max_velocity)
    if feedforward is None:
        return bounded(kd * (v_d - xdot), max_acceleration)
    return bounded(kd * (v_d + feedforward[0] - xdot) + feedforward[1], max_acceleration)


def lost_rank_command(level, command: np.ndarray) -> np.ndarray:
    """A lower level's command ẍ_c (n_i,) near a singularity: B⁴ ẍ_c, B = J̄_i M⁻¹ J̄_iᵀ Λ̄_i.

    B is the share of a commanded acceleration that the level realizes: U diag(w) U⁻¹ in the
    eigenbasis of the singularity handling (w of `level_inertia.singular_weights`; the identity
    when the level is healthy), so no threshold or eigen-decomposition is needed here. Λ̄_i
    already weights the force by w; weighting the command by w⁴ too keeps a lower level from
    pushing along a direction it is losing to the levels above: with a target out of reach
    (singular_reach's wrist at 1.0 of the reach) that push, amplified by Λ̄_i ∝ w/λ, swung the
    arm against level 1 until the rate limit clipped it. C¹ like w, and 1 in healthy directions.
    """
    B = level.Jbar_Minv @ level.Jbar.T @ level.Lambda
    B2 = B @ B
    return B2 @ (B2 @ command)


def desired_value(port, context: Context):
    """The value on a `<task>_desired` input, or None when there is none or it is unconnected
    (asked only then: a connected input is the usual case, and HasValue costs a call per tick)."""
    if port is None:
        return None
    try:
        return port.Eval(context)
    except RuntimeError:
        if port.HasValue(context):
            raise
        return None


class TaskLevelController(LeafSystem):
    """Level i of the hierarchy: J̄_iᵀ [Λ̄_i (ẍ_c,i − J̄̇_i q̇) − J̄_i^#ᵀ r + f_f,i] (eqs 19, 23–25).

    ẍ_c,i stacks the command of each task of the level (eq 23 force, eq 24 position, eq 25
    orientation, or a task of the user's: `tasks.Task`), each from its `{name}_desired` input
    (the task reference: target, velocity, acceleration) when it has one. With `compensate`,
    the observer term −Λ̄_i⁻¹ J̄_i^#ᵀ r of eqs 23–25 is added; since J̄_i^#ᵀ = Λ̄_i J̄_i M⁻¹ the
    torque term is −J̄_iᵀ Λ̄_i J̄_i M⁻¹ r. Without it the level runs the same gains and ignores r
    (the paper's comparison, Figs 7–8).

    A level with force tasks (hybrid force/position in one level, Case I) also reads the measured
    tool force: f_f,i holds it on the force rows (the J̄_fᵀ f_f of eq 19, which cancels the
    contact's reaction in the level's dynamics) and zero elsewhere, and the integral ∫f̃ of eq 23
    is its discrete state, advanced by the periodic update — which sees the force of the step just
    taken, the one the controller uses at the next tick.

    .. pydrake_system::

        name: TaskLevelController
        input_ports:
        - hierarchy
        - external_generalized_force_estimated
        - force_measured (levels with a force task only)
        - <task>_desired (one per task with a reference; unconnected: its own target), and
          those of the levels above (`above`)
        output_ports:
        - generalized_force_commanded
        - task_error

    Args:
        level: index of this level in the hierarchy, 0 for the highest priority.
        tasks: the level's tasks, in the order TaskHierarchy stacks them.
        num_velocities: nv of the robot.
        compensate: add the observer term.
        time_step: the controller period [s], for the force integral.
        singular_damping: b_s [1/s]: near a singularity, the directions the hierarchy takes from
            the task are damped instead, −b_s J̄_iᵀ D ẋ̄_i with D = `Level.singular_damping`
            (an inertia, zero away from singularities): passive, bounded, and only there.
        max_velocity, max_acceleration: bounds on the commanded speed (kp/kd) e and on |ẍ_c| of
            each position task [m/s, m/s²] (0 = none), see `saturated_command`: a far target
            cannot demand more than the limits allow.
        max_angular_velocity, max_angular_acceleration: the same for orientation tasks, on the
            rate of ε (≈ half the angle) [rad/s, rad/s²].
        slow_sigma, slowest: below relative σ `slow_sigma` the speed bound of the position tasks
            shrinks in proportion to the level's σ, down to the fraction `slowest` of it (0: no
            slowing): near a singularity the same task speed needs joint speeds growing as 1/σ.
            (Orientation tasks are not slowed. The level's σ is measured with each task's rows
            normalised, `prioritize(blocks=...)`, so a level mixing rad and m rows is not
            slowed by its units.)
        above: the task lists of the levels above, whose references this level reads: a lower
            level's feed-forward is its reference less what the desired motion of the levels
            above brings about (`carried`), so a target moving with them is not pushed twice.
        moving_above: the names of the tasks, of this level and above, whose reference can move
            (None: all); the others are read as at rest (no feed-forward), and the ones above
            have no input here.
        torque_limit, torque_share: with the effort limits τ_max (nv,) [Nm] (None: no bound),
            the level's torque is scaled down as a whole to within `headroom`(τ_max,
            torque_share, C q̇ − τ_g): its share of what gravity and Coriolis leave. Scaling keeps
            it in the range of J̄_iᵀ, so the levels above are not disturbed (eq 13).
    """

    def __init__(
        self,
        *,
        level: int,
        tasks,
        num_velocities: int,
        compensate: bool = True,
        time_step: float = 1e-3,
        singular_damping: float = 0.0,
        max_velocity: float = 0.0,
        max_acceleration: float = 0.0,
        max_angular_velocity: float = 0.0,
        max_angular_acceleration: float = 0.0,
        torque_limit=None,
        torque_share: float = 1.0,
        slow_sigma: float = 0.0,
        slowest: float = 0.2,
        above=(),
        moving_above=None,
    ):
        super().__init__()
        self._slow_sigma = float(slow_sigma)
        self._slowest = float(slowest)
        self._bounds = {
            "position": (float(max_velocity), float(max_acceleration)),
            "orientation": (float(max_angular_velocity), float(max_angular_acceleration)),
        }
        self._torque_limit = None if torque_limit is None else np.asarray(torque_limit, float)
        self._torque_share = float(torque_share)
        self._singular_damping = float(singular_damping)
        self._level = int(level)
        self._tasks = tuple(tasks)
        dims = [t.dim for t in self._tasks]
        self._slices = [slice(a - d, a) for a, d in zip(np.cumsum(dims), dims, strict=True)]
        self._compensate = bool(compensate)
        self._h = float(time_step)
        self.compensate = self._compensate
        self.tasks = self._tasks
        self._force_tasks = [i for i, t in enumerate(self._tasks) if t.uses_force]
        self._state_tasks = [i for i, t in enumerate(self._tasks) if t.state_size > 0]
        # Per task, what its command needs, fixed at construction: (task, its rows of the level,
        # None or (kp/kd, kd, v_max, a_max, slowed) of `saturated_command`).
        self._plan = []
        for task, rows in zip(self._tasks, self._slices, strict=True):
            bounds = self._bounds.get(task.limits, (0.0, 0.0))
            saturated = None
            if bounds != (0.0, 0.0):
                saturated = (task.kp / task.kd, task.kd, *bounds, task.limits == "position")
            self._plan.append((task, rows, saturated))
        self._single = len(self._tasks) == 1
        self._hierarchy_input = self.DeclareAbstractInputPort("hierarchy", AbstractValue.Make(None))
        self._residual_input = self.DeclareVectorInputPort(
            "external_generalized_force_estimated", num_velocities
        )
        hierarchy_ticket = self.input_port_ticket(self._hierarchy_input.get_index())
        torque_prerequisites = {hierarchy_ticket}
        error_prerequisites = {hierarchy_ticket}
        self._moving = [moving_above is None or t.name in moving_above for t in self._tasks]
        self._desired = []
        for task in self._tasks:
            port = None
            if task.desired_size > 0:
                port = self.DeclareVectorInputPort(f"{task.name}_desired", task.desired_size)
                ticket = self.input_port_ticket(port.get_index())
                torque_prerequisites.add(ticket)
                error_prerequisites.add(ticket)
            self._desired.append(port)
        # The references of the levels above, whose desired motion carries this level's tasks.
        self._above = []
        for tasks_above in above if self._level > 0 else ():
            ports = []
            for task in tasks_above:
                port = None
                if task.desired_size > 0 and (moving_above is None or task.name in moving_above):
                    port = self.DeclareVectorInputPort(f"{task.name}_desired", task.desired_size)
                    torque_prerequisites.add(self.input_port_ticket(port.get_index()))
                ports.append(port)
            self._above.append((tuple(tasks_above), ports))
        if not any(port for _, ports in self._above for port in ports):
            self._above = []  # nothing above can move: no reading, no `carried`
        self._force_input = None
        self._integral = None
        if self._force_tasks:
            self._force_input = self.DeclareVectorInputPort("force_measured", 3)
            force_ticket = self.input_port_ticket(self._force_input.get_index())
            torque_prerequisites.add(force_ticket)
            error_prerequisites.add(force_ticket)
        if self._state_tasks:
            size = sum(self._tasks[i].state_size for i in self._state_tasks)
            self._integral = self.DeclareDiscreteState(size)
            self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)
            torque_prerequisites.add(self.discrete_state_ticket(self._integral))
        if self._compensate:
            torque_prerequisites.add(self.input_port_ticket(self._residual_input.get_index()))
        self.DeclareVectorOutputPort(
            "generalized_force_commanded",
            num_velocities,
            self._calc_torque,
            prerequisites_of_calc=torque_prerequisites,
        )
        self.DeclareVectorOutputPort(
            "task_error",
            int(sum(dims)),
            self._calc_error,
            prerequisites_of_calc=error_prerequisites,
        )

    def _integrals(self, integral: np.ndarray | None) -> dict[int, np.ndarray]:
        """The discrete state of each task that keeps one (the force integral), by task index."""
        out, start = {}, 0
        for i in self._state_tasks:
            d = self._tasks[i].state_size
            out[i] = integral[start : start + d] if integral is not None else np.zeros(d)
            start += d
        return out

    def inputs(self, force=None, integral=None, desired=None) -> list:
        """Each task's `TaskInputs`: its desired vector (None: its own target), the force, its
        state."""
        states = self._integrals(integral) if self._state_tasks else {}
        desired = desired if desired is not None else [None] * len(self._tasks)
        moving = self._moving
        return [
            TaskInputs(desired[i], force, states.get(i), None, moving[i])
            for i in range(len(self._tasks))
        ]

    def carried(self, snapshot: HierarchySnapshot, above_desired) -> tuple | None:
        """(u_v, u_a) (nv,): the joint velocity and acceleration Σ_{j<i} J̄_j^# ẋ̄_d,j of the
        desired motion of the levels above (each level's reference less what the ones above it
        carry), or None when they hold still (every ẋ_d, ẍ_d above zero or absent)."""
        if not any(
            value is not None and value[task.target_size :].any()
            for (tasks, _), values in zip(self._above, above_desired, strict=True)
            for task, value in zip(tasks, values, strict=True)
        ):
            return None  # the levels above hold still
        moving, feedforward = False, []
        for (tasks, _), values in zip(self._above, above_desired, strict=True):
            level = []
            for task, value in zip(tasks, values, strict=True):
                ff = task.velocity_feedforward(TaskInputs(value)) if value is not None else None
                if ff is None:
                    ff = (np.zeros(task.dim), np.zeros(task.dim))
                moving = moving or bool(np.any(ff[0]) or np.any(ff[1]))
                level.append(ff)
            feedforward.append(level)
        if not moving:
            return None
        n = snapshot.dynamics.v.size
        u_v, u_a = np.zeros(n), np.zeros(n)
        for j, level in enumerate(feedforward):
            kinematics = snapshot.kinematics[j]
            v = np.concatenate(
                [ff[0] - kin.J @ u_v for ff, kin in zip(level, kinematics, strict=True)]
            )
            a = np.concatenate(
                [ff[1] - kin.J @ u_a for ff, kin in zip(level, kinematics, strict=True)]
            )
            pinv = snapshot.hierarchy.levels[j].Jbar_pinv
            u_v, u_a = u_v + pinv @ v, u_a + pinv @ a
        return u_v, u_a

    def _desired_values(self, context: Context, ports=None) -> list:
        """Each task's desired vector; None where the task has no input, or it is left
        unconnected (the task's own target: the system is usable alone)."""
        return [
            desired_value(port, context) for port in (self._desired if ports is None else ports)
        ]

    def _above_values(self, context: Context) -> list:
        return [self._desired_values(context, ports) for _, ports in self._above]

    def command(
        self,
        snapshot: HierarchySnapshot,
        force: np.ndarray | None = None,
        integral: np.ndarray | None = None,
        desired: list | None = None,
        above_desired: list | None = None,
    ) -> np.ndarray:
        """ẍ_c,i of the level without the observer term, (n_i,).

        `force` (3,) is the measured f_f and `integral` the stacked task states (the force
        integrals), both needed only when the level has force tasks; `desired` holds each
        task's desired vector (None, or None for a task: its own target), `above_desired`
        those of the levels above (for `carried`).
        """
        level = self._level
        kinematics = snapshot.kinematics[level]
        xdot_bar = snapshot.xdot_bar[level]
        inputs = self.inputs(force, integral, desired)
        carried = self.carried(snapshot, above_desired) if above_desired else None
        if carried is not None:
            for given, kin in zip(inputs, kinematics, strict=True):
                given.carried = (kin.J @ carried[0], kin.J @ carried[1])
        slow = 1.0
        if self._slow_sigma > 0.0:  # near a singularity joint speeds grow as 1/σ: slow down
            sigma = snapshot.hierarchy.levels[level].sigma
            slow = min(1.0, max(sigma / self._slow_sigma, self._slowest))
        out = []
        for (task, rows, saturated), kin, given in zip(self._plan, kinematics, inputs, strict=True):
            xd = xdot_bar if self._single else xdot_bar[rows]
            if saturated is not None:  # saturated_command, its kp/kd computed once
                ratio, kd, v_max, a_max, slowed = saturated
                v_max = v_max * slow if slowed else v_max
                error = task.error(kin, given)
                feedforward = task.velocity_feedforward(given)
                out.append(command_toward(ratio, kd, error, xd, v_max, a_max, feedforward))
            else:
                out.append(task.command(kin, xd, given))
        command = out[0] if self._single else np.concatenate(out)
        level = snapshot.hierarchy.levels[level]
        if self._level > 0 and level.singular_damping is not None:
            command = lost_rank_command(level, command)
        return command

    def torque(
        self,
        snapshot: HierarchySnapshot,
        r: np.ndarray | None,
        force: np.ndarray | None = None,
        integral: np.ndarray | None = None,
        desired: list | None = None,
        above_desired: list | None = None,
    ) -> np.ndarray:
        """The level's joint-torque contribution, (nv,)."""
        level = snapshot.hierarchy.levels[self._level]
        command = self.command(snapshot, force, integral, desired, above_desired)
        f = level.Lambda @ (command - snapshot.bias[self._level])
        if self._compensate and r is not None:
            f -= level.Lambda @ (level.Jbar_Minv @ r)
        for i in self._force_tasks:
            f[self._slices[i]] += self._tasks[i].measured(force)
        if level.singular_damping is not None and self._singular_damping > 0.0:
            f -= self._singular_damping * (level.singular_damping @ snapshot.xdot_bar[self._level])
        tau = level.Jbar.T @ f
        if self._level > 0 and snapshot.any_singular:
            tau = protect_levels(snapshot.hierarchy, tau, self._level)  # strict priority
        if self._torque_limit is None:
            return tau
        return within(tau, snapshot.headroom(self._torque_limit, self._torque_share))

    def _force(self, context: Context):
        force = None if self._force_input is None else self._force_input.Eval(context)
        if self._integral is None:
            return force, None
        return force, context.get_discrete_state(self._integral).get_value()

    def _calc_torque(self, context: Context, output) -> None:
        snapshot = self._hierarchy_input.Eval(context)
        r = self._residual_input.Eval(context) if self._compensate else None
        desired = self._desired_values(context)
        above = self._above_values(context) if self._above else None
        output.SetFromVector(self.torque(snapshot, r, *self._force(context), desired, above))

    def _calc_error(self, context: Context, output) -> None:
        snapshot = self._hierarchy_input.Eval(context)
        kinematics = snapshot.kinematics[self._level]
        force = self._force_input.Eval(context) if self._force_input is not None else None
        inputs = self.inputs(force, None, self._desired_values(context))
        output.SetFromVector(
            np.concatenate(
                [
                    task.error(kin, given)
                    for task, kin, given in zip(self._tasks, kinematics, inputs, strict=True)
                ]
            )
        )

    def _update(self, context: Context, discrete_state) -> None:
        force, integral = self._force(context)
        inputs = self.inputs(force, integral, self._desired_values(context))
        new = [
            self._tasks[i].integrate(inputs[i].state, inputs[i], self._h) for i in self._state_tasks
        ]
        discrete_state.set_value(self._integral, np.concatenate(new))
