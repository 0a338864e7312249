"""`TaskHierarchy`: eqs 6–15 once per tick for every level, shared by the level systems, the
observer's compensation and the safety layer through one abstract output."""

import dataclasses
import functools

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, LeafSystem

from drake_prioctl.controller.dynamics import ArmDynamics, derivative_along_velocity
from drake_prioctl.controller.hierarchy import Hierarchy, prioritize
from drake_prioctl.controller.kinematics import StackKinematics, TaskKinematics
from drake_prioctl.controller.limiter import headroom
from drake_prioctl.controller.stack import FixedStack
from drake_prioctl.errors import ConfigError, HierarchyError
from drake_prioctl.fast.records import record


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
        """`limiter.headroom`(effort, share, C q̇ − τ_g) at this tick, computed once per snapshot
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
        # Eqs 6–15 for this fixed set-up, compiled on its path (compiled or loaded now, not in a
        # tick), else the reference.
        self._prioritize = FixedStack(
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
