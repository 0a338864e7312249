"""The arm's dynamics once per tick: M, C q̇, τ_g, Ṁ and the task kinematics on one set of plant
contexts (`ArmDynamicsSystem`), and the C q̇ + g term of eq 19 (`GravityCoriolisCompensation`)."""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, LeafSystem

from drake_prioctl.controller.kinematics import StackKinematics
from drake_prioctl.fast.records import record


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
