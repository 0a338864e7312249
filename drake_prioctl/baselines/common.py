"""What every task-space baseline reads at a tick, and the LeafSystem shell they share."""

import dataclasses

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, LeafSystem

from drake_prioctl.baselines.laws import posture_torque
from drake_prioctl.controller.kinematics import TaskKinematics
from drake_prioctl.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class TaskFeedback:
    """The robot and its task levels at one state (eq 1's signs: h = C q̇ + g).

    Per level, the stacked J_i, J̇_i q̇, ẍ_c,i = K_p x̃ − K_d J_i q̇ and x̃.
    """

    q: np.ndarray  # (nv,)
    v: np.ndarray  # (nv,)
    M: np.ndarray  # (nv, nv)
    h: np.ndarray  # (nv,)
    jacobians: tuple[np.ndarray, ...]  # (k_i, nv) each
    biases: tuple[np.ndarray, ...]  # (k_i,)
    commands: tuple[np.ndarray, ...]  # (k_i,)
    errors: tuple[np.ndarray, ...]  # (k_i,)


def task_feedback(plant: MultibodyPlant, context: Context, x: np.ndarray, levels) -> TaskFeedback:
    """TaskFeedback at state x; `context` is scratch space, overwritten here."""
    plant.SetPositionsAndVelocities(context, x)
    n = plant.num_positions()
    q, v = x[:n], x[n:]
    jacobians, biases, commands, errors = [], [], [], []
    for tasks in levels:
        kins: list[TaskKinematics] = [task.kinematics(plant, context) for task in tasks]
        jacobians.append(np.vstack([k.J for k in kins]))
        biases.append(np.concatenate([k.bias for k in kins]))
        commands.append(
            np.concatenate([t.command(k, k.J @ v) for t, k in zip(tasks, kins, strict=True)])
        )
        errors.append(np.concatenate([t.error(k) for t, k in zip(tasks, kins, strict=True)]))
    return TaskFeedback(
        q=q,
        v=v,
        M=plant.CalcMassMatrix(context),
        h=plant.CalcBiasTerm(context) - plant.CalcGravityGeneralizedForces(context),
        jacobians=tuple(jacobians),
        biases=tuple(biases),
        commands=tuple(commands),
        errors=tuple(errors),
    )


def joint_gains(field: str, value, n: int) -> np.ndarray:
    """A positive scalar or n positive values, as (n,)."""
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ConfigError(field, value, f"a positive number or {n} positive numbers")
    return arr


def refuse_force_tasks(controller: str, levels) -> None:
    """The baselines hold position and orientation tasks; a force task is a ConfigError."""
    for i, tasks in enumerate(levels):
        for j, task in enumerate(tasks):
            if task.uses_force:
                raise ConfigError(
                    "controller",
                    controller,
                    f"a controller that can run levels[{i}].tasks[{j}] ({task.name!r}, a force "
                    "task): only 'prioritized' runs force tasks; the baselines run position "
                    "and orientation tasks",
                )


class StateFeedbackController(LeafSystem):
    """A baseline's shell: state_estimated in, one torque out, the law in `torque(x)`.

    The plant context held here is scratch space, overwritten before every use: the system has
    no hidden state. Subclasses set up their gains and implement `torque`.

    Args:
        plant: finalized plant of the robot.
        levels: task levels, highest priority first; each a list of tasks (tasks.py).
        q_desired: the posture q_d [rad], (nv,).
        stiffness: posture K_n [Nm/rad], scalar or (nv,).
        damping: posture D_n [Nm s/rad].

    .. pydrake_system::

        name: StateFeedbackController
        input_ports:
        - state_estimated
        output_ports:
        - generalized_force_commanded
    """

    def __init__(self, *, plant: MultibodyPlant, levels, q_desired, stiffness, damping: float):
        super().__init__()
        n = plant.num_velocities()
        self._plant = plant
        self._context = plant.CreateDefaultContext()
        self.levels = tuple(tuple(level) for level in levels)
        self.q_desired = np.asarray(q_desired, dtype=float).reshape(-1)
        if self.q_desired.shape != (n,) or not np.all(np.isfinite(self.q_desired)):
            raise ConfigError("nullspace.q_desired", list(q_desired), f"{n} finite joint angles")
        self.stiffness = joint_gains("nullspace.stiffness", stiffness, n)
        self.damping = float(joint_gains("nullspace.damping", damping, 1)[0])
        self._state_input = self.DeclareVectorInputPort(
            "state_estimated", plant.num_positions() + n
        )
        self.DeclareVectorOutputPort(
            "generalized_force_commanded",
            n,
            self._calc_torque,
            prerequisites_of_calc={self.input_port_ticket(self._state_input.get_index())},
        )

    def feedback(self, x: np.ndarray) -> TaskFeedback:
        return task_feedback(self._plant, self._context, np.asarray(x, dtype=float), self.levels)

    def posture(self, fb: TaskFeedback) -> np.ndarray:
        """τ_0 = K_n q̃ − D_n q̇ at the feedback's state."""
        return posture_torque(self.q_desired - fb.q, fb.v, self.stiffness, self.damping)

    def torque(self, x: np.ndarray) -> np.ndarray:
        """The law, (nv,); every subclass defines it."""
        raise NotImplementedError

    def _calc_torque(self, context: Context, output) -> None:
        output.SetFromVector(self.torque(self._state_input.Eval(context)))
