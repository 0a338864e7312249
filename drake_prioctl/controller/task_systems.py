"""The prioritized controller as LeafSystems: one shared per-tick hierarchy, one system per level.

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

import dataclasses
import functools
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, LeafSystem

from drake_prioctl.controller.hierarchy import (
    Hierarchy,
    prioritize,
    protect_levels,
    record,
    uncovered,
)
from drake_prioctl.controller.joint_limits import in_margins, limit_torque_of
from drake_prioctl.controller.safety import headroom, within
from drake_prioctl.controller.tasks import StackKinematics, TaskKinematics
from drake_prioctl.errors import ConfigError, HierarchyError
from drake_prioctl.fast import hierarchy_kernel


@dataclasses.dataclass(frozen=True)
class ArmDynamics:
    """The robot's dynamics at one state, in Drake's sign convention.

    Eq 1's C q̇ is `Cv` (CalcBiasTerm) and its g is −`tau_g` (CalcGravityGeneralizedForces).
    With a task stack (`ArmDynamicsSystem(stack=...)`) it also carries the stack's kinematics,
    computed on the same plant contexts as M and Ṁ: `stack` is the StackKinematics they come
    from, `task_jacobians` its J_i at x, `task_kinematics` its TaskKinematics at x and
    `task_jacobian_dots` the J̇_i along q̇ (when the stack asks for derivatives).
    """

    q: np.ndarray  # (nq,)
    v: np.ndarray  # (nv,)
    M: np.ndarray  # (nv, nv)
    Cv: np.ndarray  # (nv,)
    tau_g: np.ndarray  # (nv,)
    M_dot: np.ndarray | None = None  # (nv, nv) Ṁ along q̇, when asked for
    stack: StackKinematics | None = None
    task_jacobians: list | None = None  # per level, (n_i, nv)
    task_kinematics: tuple | None = None  # per level, per task, TaskKinematics
    task_jacobian_dots: list | None = None  # per level, (n_i, nv)


#: The largest joint step [rad] of the finite difference along q̇ (see derivative_along_velocity).
STEP = 1e-6


def derivative_along_velocity(plant: MultibodyPlant, contexts, q, v, evaluate, at_rest):
    """The time derivative of `evaluate` along q(t) = q + t q̇, by a central difference.

    `evaluate` maps a plant context (positions set) to an array or a list of arrays; `contexts`
    are two scratch contexts, overwritten with q ± ε q̇, ε making the largest joint step `STEP`.
    At rest the derivative is zero and `at_rest()` is returned. Drake gives C q̇ and J̇ q̇ but not
    Ṁ or the matrices J̇: both come from here (`ArmDynamicsSystem` asks for all of them in one
    call, so they share the two contexts and their position kinematics).

    Why central: Drake's AutoDiffXd plant gives Ṁ and J̇ exactly but is too slow for the
    tick; the central difference is O(ε²) and agrees with it closely, while a
    one-sided difference reusing M and J_i at x is cheaper but only O(ε), and moved the shipped
    cases' metrics by more than they are held to (the comparison: docs/measurements.md).
    """
    speed = float(np.abs(v).max()) if v.size else 0.0
    if speed <= 1e-12:
        return at_rest()
    eps = STEP / speed
    plus, minus = contexts
    step = eps * v
    plant.SetPositions(plus, q + step)
    plant.SetPositions(minus, q - step)
    a, b = evaluate(plus), evaluate(minus)
    width = 2 * eps
    if isinstance(a, list):
        return [(x - y) / width for x, y in zip(a, b, strict=True)]
    return (a - b) / width


def compute_arm_dynamics(
    plant: MultibodyPlant,
    x: np.ndarray,
    contexts,
    with_M_dot: bool = False,
    stack: StackKinematics | None = None,
) -> ArmDynamics:
    """ArmDynamics at state x, using three scratch plant contexts (overwritten here).

    Ṁ comes from `derivative_along_velocity` of M: one direction, two mass matrices. With a
    `stack`, its kinematics at x and (when it asks) its J̇_i come from the same contexts: the ±
    pair evaluates M and every J_i together.
    """
    ctx, ctx_plus, ctx_minus = contexts
    nq = plant.num_positions()
    plant.SetPositionsAndVelocities(ctx, x)
    q, v = x[:nq], x[nq:]
    M = plant.CalcMassMatrix(ctx)
    jacobians = kinematics = None
    if stack is not None:
        jacobians, kinematics = stack.kinematics(plant, ctx)
    derive_J = stack is not None and stack.derivatives
    M_dot = jacobian_dots = None
    if with_M_dot or derive_J:

        def evaluate(c):  # M and the stack's Jacobian blocks (fewer arrays than its levels)
            return [plant.CalcMassMatrix(c), *(stack.blocks(plant, c) if derive_J else ())]

        dots = derivative_along_velocity(
            plant,
            (ctx_plus, ctx_minus),
            q,
            v,
            evaluate,
            lambda: None,  # at rest: every derivative is zero
        )
        if dots is None:
            M_dot = np.zeros_like(M) if with_M_dot else None
            jacobian_dots = [np.zeros_like(J) for J in jacobians] if derive_J else None
        else:
            M_dot = dots[0] if with_M_dot else None
            jacobian_dots = stack.levels_of(dots[1:]) if derive_J else None
    return record(  # ArmDynamics(...), built faster
        ArmDynamics,
        q=q,
        v=v,
        M=M,
        Cv=plant.CalcBiasTerm(ctx),
        tau_g=plant.CalcGravityGeneralizedForces(ctx),
        M_dot=M_dot,
        stack=stack,
        task_jacobians=jacobians,
        task_kinematics=kinematics,
        task_jacobian_dots=jacobian_dots,
    )


class ArmDynamicsSystem(LeafSystem):
    """M, C q̇, τ_g (and Ṁ) of the robot at the estimated state, once per tick for all readers.

    The observer, the hierarchy and the compensation all read this one port, so the dynamics are
    computed once per tick. The plant contexts held here are scratch space, overwritten before
    every use: the system has no hidden state.

    Every pydrake query of the tick is made here, on three plant contexts: x, and x ± ε q̇ for
    the derivatives. With `stack` (the `TaskHierarchy.stack` of the diagram) the task
    kinematics at x and the J̇_i go into `arm_dynamics` too, computed on the same contexts as M
    and Ṁ (a context caches its position kinematics, so M and every Jacobian on it share
    them); `TaskHierarchy` then only does the math of eqs 6–15. Without it, `TaskHierarchy`
    queries its own contexts: each system still works alone.

    .. pydrake_system::

        name: ArmDynamicsSystem
        input_ports:
        - state_estimated
        output_ports:
        - arm_dynamics

    Args:
        plant: finalized plant of the robot.
        with_M_dot: also compute Ṁ (the trapezoidal observer and levels below the first need it).
        stack: the task stack whose kinematics to compute with the dynamics, or None.
    """

    def __init__(
        self,
        *,
        plant: MultibodyPlant,
        with_M_dot: bool = True,
        stack: StackKinematics | None = None,
    ):
        super().__init__()
        self._plant = plant
        self._stack = stack
        self._contexts = tuple(plant.CreateDefaultContext() for _ in range(3))
        self._with_M_dot = bool(with_M_dot)
        self.with_M_dot = self._with_M_dot
        self._state_input = self.DeclareVectorInputPort(
            "state_estimated", plant.num_positions() + plant.num_velocities()
        )
        self.DeclareAbstractOutputPort(
            "arm_dynamics",
            lambda: AbstractValue.Make(None),
            self._calc,
            prerequisites_of_calc={self.input_port_ticket(self._state_input.get_index())},
        )

    def compute(self, x: np.ndarray) -> ArmDynamics:
        """The ArmDynamics at state x."""
        return compute_arm_dynamics(self._plant, x, self._contexts, self._with_M_dot, self._stack)

    def _calc(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self.compute(self._state_input.Eval(context)))


@dataclasses.dataclass(frozen=True)
class HierarchySnapshot:
    """Everything the level controllers need at one tick.

    Args:
        dynamics: M, C q̇, τ_g at x(k).
        hierarchy: eqs 6–15 (hierarchy.levels[-1] is the null-space level).
        kinematics: per task level, per task, its TaskKinematics (with its bias J̇ q̇ on level 1
            only, None below: see StackKinematics).
        bias: per task level, J̄̇_i q̇, (n_i,).
        xdot_bar: per task level, ẋ̄_i = J̄_i q̇ (eq 9), (n_i,).
    """

    dynamics: ArmDynamics
    hierarchy: Hierarchy
    kinematics: tuple[tuple[TaskKinematics, ...], ...]
    bias: tuple[np.ndarray, ...]
    xdot_bar: tuple[np.ndarray, ...]

    @functools.cached_property
    def any_singular(self) -> bool:
        """Whether the singularity handling acts on some task level this tick (computed once
        per snapshot, for every reader)."""
        return any(level.singular_damping is not None for level in self.hierarchy.levels[:-1])

    @functools.cached_property
    def _headrooms(self) -> dict:
        return {}

    def headroom(self, effort: np.ndarray, share: float) -> np.ndarray:
        """`safety.headroom`(effort, share, C q̇ − τ_g) at this tick, computed once per snapshot
        for each (effort, share): the levels and the null space share it."""
        key = (effort.tobytes(), share)
        bound = self._headrooms.get(key)
        if bound is None:
            dyn = self.dynamics
            bound = self._headrooms[key] = headroom(effort, share, dyn.Cv - dyn.tau_g)
        return bound


def _stack_levels(levels) -> list[list]:
    levels = [list(level) for level in levels]
    if not levels or any(not level for level in levels):
        raise ConfigError("levels", [len(level) for level in levels], "at least one task per level")
    return levels


class TaskHierarchy(LeafSystem):
    """Per tick: the task kinematics and the prioritized projections of eqs 6–15.

    The bias J̄̇_i q̇ of level 1 is Drake's exact J̇_1 q̇. Below level 1 it needs J̄̇_i, which
    involves Ṁ (from `arm_dynamics`) and the matrices J̇_j, from a central difference of the task
    Jacobians along q̇ (two extra configurations); `prioritize` differentiates eqs 6–11 exactly
    from them. The null-space level needs no bias (eq 26 as read in docs/paper_readings.md).

    The task kinematics (J_i, poses, J̇_1 q̇) and the J̇_i come from `stack` (a StackKinematics:
    one query per frame and point). In the builder's wiring the ArmDynamicsSystem computes them
    with M and Ṁ on its contexts (`ArmDynamicsSystem(stack=hierarchy.stack)`) and hands them
    over in `arm_dynamics`; fed an ArmDynamics without them, this system queries its own
    contexts — the same values, so it works alone with FixValue.

    The Ott column split of each Z_i is chosen once, at construction, from `q_reference`, and kept
    fixed so that Z_i is continuous along the trajectory; `prioritize` re-chooses it for a tick
    only when that split's A1 becomes ill-conditioned (see its docstring). The three plant contexts
    held here are scratch space: they are overwritten before every use and carry nothing from one
    call to the next, so the system has no hidden state.

    .. pydrake_system::

        name: TaskHierarchy
        input_ports:
        - arm_dynamics
        output_ports:
        - hierarchy

    Args:
        plant: finalized plant of the robot.
        levels: task levels 1..l−1, highest priority first; each a list of tasks (tasks.py).
        q_reference: configuration used to choose the Ott column splits, (nq,).
        method: "ott" (continuous) or "svd".
        damping: damped-least-squares λ of Remark 4 (0 = exact).
        sigma_start, sigma_end: the singularity handling of `prioritize` (0 = off): directions
            of a level whose relative σ falls below `sigma_start` leave the task smoothly, and are
            gone below `sigma_end`; each `Level.sigma` reports the level's relative σ_min.
    """

    def __init__(
        self,
        *,
        plant: MultibodyPlant,
        levels,
        q_reference,
        method: str = "ott",
        damping: float = 0.0,
        sigma_start: float = 0.0,
        sigma_end: float = 0.0,
    ):
        super().__init__()
        self._sigma = dict(sigma_start=float(sigma_start), sigma_end=float(sigma_end))
        self._plant = plant
        self._levels = tuple(tuple(level) for level in _stack_levels(levels))
        self._method = method
        self._damping = float(damping)
        self._ctx = plant.CreateDefaultContext()
        self._ctx_plus = plant.CreateDefaultContext()
        self._ctx_minus = plant.CreateDefaultContext()
        self._need_derivatives = len(self._levels) >= 2
        self.levels = self._levels
        #: The stack's kinematics, each frame queried once; give it to the ArmDynamicsSystem
        #: (`stack=`) to compute it there, on the contexts of M and Ṁ.
        self.stack = StackKinematics(
            plant=plant, levels=self._levels, derivatives=self._need_derivatives
        )
        # Choose the Ott splits at the reference configuration and keep them.
        q_reference = np.asarray(q_reference, dtype=float)
        plant.SetPositions(self._ctx, q_reference)
        M = plant.CalcMassMatrix(self._ctx)
        jacobians = self.stack.jacobians(plant, self._ctx)
        if self._sigma["sigma_start"] > 0.0:
            self._check_structural_rank(plant, q_reference, method)
        self._sigma["blocks"] = tuple(tuple(t.dim for t in level) for level in self._levels)
        reference = prioritize(M, jacobians, method=method, damping=self._damping, **self._sigma)
        self._columns = reference.columns
        hierarchy_kernel.warm_up()  # compile or load the compiled eqs 6–15 now, not in a tick
        # Eqs 6–15 for this fixed set-up, compiled on its path, else the reference.
        self._prioritize = hierarchy_kernel.FixedStack(
            n=plant.num_velocities(),
            dims=[J.shape[0] for J in jacobians],
            columns=self._columns,
            with_dots=self._need_derivatives,
            method=method,
            damping=self._damping,
            nullspace_dot=False,
            **self._sigma,
        )
        #: Each task level's relative σ_min at `q_reference` (1.0 when not measured).
        self.reference_sigma = tuple(float(level.sigma) for level in reference.levels[:-1])
        self._dynamics_input = self.DeclareAbstractInputPort(
            "arm_dynamics", AbstractValue.Make(None)
        )
        self.DeclareAbstractOutputPort(
            "hierarchy",
            lambda: AbstractValue.Make(None),
            self._calc_snapshot,
            prerequisites_of_calc={self.input_port_ticket(self._dynamics_input.get_index())},
        )

    def _check_structural_rank(self, plant, q_reference, method) -> None:
        """Refuse a stack that is rank-deficient everywhere (dependent rows, e.g. a duplicated
        task): the singularity handling is for configurations, not for a stack that cannot be
        prioritized. A stack singular at `q_reference` only (a singular start) is accepted."""
        ctx = plant.CreateDefaultContext()
        errors = []
        offset = 0.1 * np.sin(np.arange(1, q_reference.size + 1))  # a generic nearby config
        for q in (q_reference, q_reference + offset):
            plant.SetPositions(ctx, q)
            try:
                prioritize(
                    plant.CalcMassMatrix(ctx),
                    self.stack.jacobians(plant, ctx),
                    method=method,
                    damping=self._damping,
                )
                return
            except HierarchyError as e:
                errors.append(e)
        raise HierarchyError(
            f"{errors[0]}; the stack is rank-deficient at nearby configurations too, so its rows "
            "depend on each other (not a singularity the handling could leave)"
        )

    def _kinematics(self, dynamics: ArmDynamics):
        """(J_i, TaskKinematics, J̇_i or None) of the stack at the state of `dynamics`: from
        `dynamics` when its ArmDynamicsSystem computed them (`stack=self.stack`), else here."""
        if dynamics.stack is self.stack and (
            dynamics.task_jacobian_dots is not None or not self._need_derivatives
        ):
            return dynamics.task_jacobians, dynamics.task_kinematics, dynamics.task_jacobian_dots
        plant, ctx, q, v = self._plant, self._ctx, dynamics.q, dynamics.v
        plant.SetPositionsAndVelocities(ctx, np.concatenate([q, v]))
        jacobians, kinematics = self.stack.kinematics(plant, ctx)
        jacobian_dots = None
        if self._need_derivatives:
            jacobian_dots = derivative_along_velocity(
                plant,
                (self._ctx_plus, self._ctx_minus),
                q,
                v,
                lambda c: self.stack.jacobians(plant, c),
                lambda: [np.zeros_like(J) for J in jacobians],
            )
        return jacobians, kinematics, jacobian_dots

    def compute(self, dynamics: ArmDynamics) -> HierarchySnapshot:
        """The snapshot at the state of `dynamics` — the pure computation behind the port."""
        v = dynamics.v
        if self._need_derivatives and dynamics.M_dot is None:
            raise ConfigError("arm_dynamics.M_dot", None, "Ṁ (ArmDynamicsSystem(with_M_dot=True))")
        jacobians, kinematics, jacobian_dots = self._kinematics(dynamics)
        M_dot = dynamics.M_dot if self._need_derivatives else None
        # check=False: shapes fixed and validated at construction; inputs from the plant.
        hierarchy = self._prioritize(dynamics.M, jacobians, M_dot, jacobian_dots)
        first = kinematics[0]  # J̇_1 q̇ of the level's tasks (a copy, as a concatenation is)
        bias = [
            first[0].bias.copy() if len(first) == 1 else np.concatenate([k.bias for k in first])
        ]
        for level in hierarchy.levels[1:-1]:
            bias.append(level.Jbar_dot @ v)
        xdot_bar = tuple([level.Jbar @ v for level in hierarchy.levels[:-1]])
        return record(  # HierarchySnapshot(...), built faster
            HierarchySnapshot,
            dynamics=dynamics,
            hierarchy=hierarchy,
            kinematics=kinematics,
            bias=tuple(bias),
            xdot_bar=xdot_bar,
        )

    def _calc_snapshot(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self.compute(self._dynamics_input.Eval(context)))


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


def command_toward(ratio, kd, error, xdot, max_velocity: float, max_acceleration: float):
    """`saturated_command` with its ratio kp/kd given (a level computes it once)."""
    v_d = ratio * error
    if max_velocity > 0.0:
        v_d = bounded(v_d, max_velocity)
    return bounded(kd * (v_d - xdot), max_acceleration)


def lost_rank_command(level, command: np.ndarray) -> np.ndarray:
    """A lower level's command ẍ_c (n_i,) near a singularity: B⁴ ẍ_c, B = J̄_i M⁻¹ J̄_iᵀ Λ̄_i.

    B is the share of a commanded acceleration that the level realizes: U diag(w) U⁻¹ in the
    eigenbasis of the singularity handling (w of `hierarchy.singular_weights`; the identity
    when the level is healthy), so no threshold or eigen-decomposition is needed here. Λ̄_i
    already weights the force by w; weighting the command by w⁴ too keeps a lower level from
    pushing along a direction it is losing to the levels above: with a target out of reach
    (singular_reach's wrist at 1.0 of the reach) that push, amplified by Λ̄_i ∝ w/λ, swung the
    arm against level 1 until the rate limit clipped it. C¹ like w, and 1 in healthy directions.
    """
    B = level.Jbar_Minv @ level.Jbar.T @ level.Lambda
    B2 = B @ B
    return B2 @ (B2 @ command)


class TaskLevelController(LeafSystem):
    """Level i of the hierarchy: J̄_iᵀ [Λ̄_i (ẍ_c,i − J̄̇_i q̇) − J̄_i^#ᵀ r + f_f,i] (eqs 19, 23–25).

    ẍ_c,i stacks the command of each task of the level (eq 23 force, eq 24 position, eq 25
    orientation). With `compensate`, the observer term −Λ̄_i⁻¹ J̄_i^#ᵀ r of eqs 23–25 is added;
    since J̄_i^#ᵀ = Λ̄_i J̄_i M⁻¹ the torque term is −J̄_iᵀ Λ̄_i J̄_i M⁻¹ r. Without it the level
    runs the same gains and ignores r (the paper's comparison, Figs 7–8).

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
        self._force_tasks = [i for i, t in enumerate(self._tasks) if t.kind == "force"]
        # Per task, what its command needs, fixed at construction: (task, its rows of the level,
        # None or (kp/kd, kd, v_max, a_max, slowed) of `saturated_command`).
        self._plan = []
        for task, rows in zip(self._tasks, self._slices, strict=True):
            bounds = self._bounds.get(task.kind, (0.0, 0.0))
            saturated = None
            if task.kind != "force" and bounds != (0.0, 0.0):
                saturated = (task.kp / task.kd, task.kd, *bounds, task.kind == "position")
            self._plan.append((task, rows, saturated))
        self._single = len(self._tasks) == 1
        self._hierarchy_input = self.DeclareAbstractInputPort("hierarchy", AbstractValue.Make(None))
        self._residual_input = self.DeclareVectorInputPort(
            "external_generalized_force_estimated", num_velocities
        )
        hierarchy_ticket = self.input_port_ticket(self._hierarchy_input.get_index())
        torque_prerequisites = {hierarchy_ticket}
        error_prerequisites = {hierarchy_ticket}
        self._force_input = None
        self._integral = None
        if self._force_tasks:
            self._force_input = self.DeclareVectorInputPort("force_measured", 3)
            force_ticket = self.input_port_ticket(self._force_input.get_index())
            size = sum(self._tasks[i].dim for i in self._force_tasks)
            self._integral = self.DeclareDiscreteState(size)
            self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)
            torque_prerequisites |= {force_ticket, self.discrete_state_ticket(self._integral)}
            error_prerequisites.add(force_ticket)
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
        """The force integral of each force task, by task index."""
        out, start = {}, 0
        for i in self._force_tasks:
            d = self._tasks[i].dim
            out[i] = integral[start : start + d] if integral is not None else np.zeros(d)
            start += d
        return out

    def command(
        self,
        snapshot: HierarchySnapshot,
        force: np.ndarray | None = None,
        integral: np.ndarray | None = None,
    ) -> np.ndarray:
        """ẍ_c,i of the level without the observer term, (n_i,).

        `force` (3,) is the measured f_f and `integral` the stacked force integrals, both needed
        only when the level has force tasks.
        """
        level = self._level
        kinematics = snapshot.kinematics[level]
        xdot_bar = snapshot.xdot_bar[level]
        integrals = self._integrals(integral) if self._force_tasks else None
        slow = 1.0
        if self._slow_sigma > 0.0:  # near a singularity joint speeds grow as 1/σ: slow down
            sigma = snapshot.hierarchy.levels[level].sigma
            slow = min(1.0, max(sigma / self._slow_sigma, self._slowest))
        out = []
        for i, ((task, rows, saturated), kin) in enumerate(
            zip(self._plan, kinematics, strict=True)
        ):
            xd = xdot_bar if self._single else xdot_bar[rows]
            if task.kind == "force":
                out.append(task.command(kin, xd, force, integrals[i]))
            elif saturated is not None:  # saturated_command, its kp/kd computed once
                ratio, kd, v_max, a_max, slowed = saturated
                v_max = v_max * slow if slowed else v_max
                out.append(command_toward(ratio, kd, task.error(kin), xd, v_max, a_max))
            else:
                out.append(task.command(kin, xd))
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
    ) -> np.ndarray:
        """The level's joint-torque contribution, (nv,)."""
        level = snapshot.hierarchy.levels[self._level]
        f = level.Lambda @ (self.command(snapshot, force, integral) - snapshot.bias[self._level])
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
        if self._force_input is None:
            return None, None
        integral = context.get_discrete_state(self._integral).get_value()
        return self._force_input.Eval(context), integral

    def _calc_torque(self, context: Context, output) -> None:
        snapshot = self._hierarchy_input.Eval(context)
        r = self._residual_input.Eval(context) if self._compensate else None
        output.SetFromVector(self.torque(snapshot, r, *self._force(context)))

    def _calc_error(self, context: Context, output) -> None:
        snapshot = self._hierarchy_input.Eval(context)
        kinematics = snapshot.kinematics[self._level]
        force = self._force_input.Eval(context) if self._force_input is not None else None
        output.SetFromVector(
            np.concatenate(
                [
                    task.force_error(force) if task.kind == "force" else task.error(kin)
                    for task, kin in zip(self._tasks, kinematics, strict=True)
                ]
            )
        )

    def _update(self, context: Context, discrete_state) -> None:
        force, integral = self._force(context)
        integrals = self._integrals(integral)
        new = [self._tasks[i].integrate(integrals[i], force, self._h) for i in self._force_tasks]
        discrete_state.set_value(self._integral, np.concatenate(new))


class NullSpaceImpedance(LeafSystem):
    """Joint impedance acting only in the null space of the task levels (eq 26).

    With eq 26's v̇_c and μ̄_l v = Z C q̇ − Λ̄_l J̄̇_l q̇ (docs/paper_readings.md), the null-space force is
    f_l = Λ̄_l (v̇_c − J̄̇_l q̇) = Z K q̃ − B v − Z C q̇, with v = J̄_l q̇ and q̃ = q_d − q, so the
    closed loop is eq 36: Λ̄_l v̇ + (μ̄_l + B) v − Z K q̃ = −Z τ_ext — Coriolis is cancelled in the
    task spaces and left in the null space, which stays passive and yields to pushes. The torque is
    J̄_lᵀ f_l. With `full_joint_space` (Section 5.4: tasks suspended) Z is the identity and the
    torque is the joint impedance K q̃ − B q̇ through all joints.

    .. pydrake_system::

        name: NullSpaceImpedance
        input_ports:
        - hierarchy
        output_ports:
        - generalized_force_commanded

    Args:
        q_desired: q_d, (nv,) [rad].
        stiffness: K_l,p per joint [Nm/rad], scalar or (nv,).
        damping: B_l [Nm s/rad], a positive scalar (B_l = b I on the null-space coordinates).
        full_joint_space: Section 5.4's fallback, Z = I.
        torque_limit, torque_share: as for `TaskLevelController`: the torque is scaled down to
            its share of the effort limits (None) left by gravity and Coriolis (None: no bound).
        joint_limits: (lower, upper, margin, stiffness, damping) of the joint-limit potential
            (systems/joint_limits.py, layer 1), or None: within `margin` [rad] of a position
            limit a repulsive spring (stiffness [Nm/rad] at the margin's depth) and damper
            [Nm s/rad] join K q̃ in the joint space and are projected with Z like it, so they
            steer the redundancy away from the limits without touching the tasks.
    """

    def __init__(
        self,
        *,
        q_desired,
        stiffness,
        damping: float,
        full_joint_space: bool = False,
        torque_limit=None,
        torque_share: float = 1.0,
        joint_limits=None,
    ):
        super().__init__()
        self._torque_limit = None if torque_limit is None else np.asarray(torque_limit, float)
        self._torque_share = float(torque_share)
        self._joint_limits = None
        if joint_limits is not None:
            lower, upper, margin, k, b = joint_limits
            self._joint_limits = (
                np.asarray(lower, float),
                np.asarray(upper, float),
                float(margin),
                float(k) * float(margin),
                float(b),
            )
        q_desired = np.asarray(q_desired, dtype=float).reshape(-1)
        n = q_desired.size
        if not np.all(np.isfinite(q_desired)):
            raise ConfigError("nullspace.q_desired", q_desired.tolist(), "finite joint angles")
        K = np.atleast_1d(np.asarray(stiffness, dtype=float))
        if K.size == 1:
            K = np.full(n, float(K[0]))
        if K.shape != (n,) or not np.all(np.isfinite(K)) or np.any(K <= 0):
            raise ConfigError(
                "nullspace.stiffness", stiffness, f"a positive number or {n} positive numbers"
            )
        if not (np.isfinite(damping) and damping > 0):
            raise ConfigError("nullspace.damping", damping, "a positive number [Nm s/rad]")
        self.q_desired = q_desired
        self.stiffness = K
        self.damping = float(damping)
        self._full = bool(full_joint_space)
        self._hierarchy_input = self.DeclareAbstractInputPort("hierarchy", AbstractValue.Make(None))
        self.DeclareVectorOutputPort(
            "generalized_force_commanded",
            n,
            self._calc_torque,
            prerequisites_of_calc={self.input_port_ticket(self._hierarchy_input.get_index())},
        )

    def torque(self, snapshot: HierarchySnapshot) -> np.ndarray:
        """J̄_lᵀ (Z (K q̃ + τ_jl) − B v − Z C q̇), (nv,); τ_jl the joint-limit potential (or 0)."""
        dyn = snapshot.dynamics
        q_tilde = self.q_desired - dyn.q
        if self._full:
            return self.stiffness * q_tilde - self.damping * dyn.v
        null = snapshot.hierarchy.levels[-1]
        Z = null.Jbar_pinv.T  # J̄_l^# = Zᵀ
        spring = self.stiffness * q_tilde
        repulsion = None
        if self._joint_limits is not None and in_margins(dyn.q, *self._joint_limits[:3]):
            repulsion = limit_torque_of(dyn.q, dyn.v, *self._joint_limits)
            spring = spring + repulsion
        f = Z @ (spring - dyn.Cv) - self.damping * (null.Jbar @ dyn.v)
        tau = null.Jbar.T @ f
        if snapshot.any_singular:
            held = -self.damping * dyn.v  # what holds the directions no level acts on (below)
            if repulsion is not None:
                held = held + repulsion
            # Directions a singular level gave up are in no level (`uncovered`): the joint
            # damping and the joint-limit potential hold them, instead of leaving them free.
            # Not the posture spring K q̃: toward a far q_d it pulls the arm out of the
            # stretch, against the level that takes the direction back as σ recovers, and the
            # tug-of-war swings the arm along it (singular_reach at 1.0 of the reach).
            tau = tau + uncovered(snapshot.hierarchy, held)
            # Strict priority over every task level, which the damped basis alone no longer keeps.
            tau = protect_levels(snapshot.hierarchy, tau, len(snapshot.hierarchy.levels) - 1)
        if self._torque_limit is None:
            return tau
        return within(tau, snapshot.headroom(self._torque_limit, self._torque_share))

    def _calc_torque(self, context: Context, output) -> None:
        output.SetFromVector(self.torque(self._hierarchy_input.Eval(context)))


class GravityCoriolisCompensation(LeafSystem):
    """C q̇ + g of eq 19: in Drake's terms C q̇ − τ_g.

    .. pydrake_system::

        name: GravityCoriolisCompensation
        input_ports:
        - arm_dynamics
        output_ports:
        - generalized_force_commanded
    """

    def __init__(self, *, num_velocities: int):
        super().__init__()
        self._dynamics_input = self.DeclareAbstractInputPort(
            "arm_dynamics", AbstractValue.Make(None)
        )
        self.DeclareVectorOutputPort(
            "generalized_force_commanded",
            num_velocities,
            self._calc_torque,
            prerequisites_of_calc={self.input_port_ticket(self._dynamics_input.get_index())},
        )

    def _calc_torque(self, context: Context, output) -> None:
        dyn = self._dynamics_input.Eval(context)
        output.SetFromVector(dyn.Cv - dyn.tau_g)
