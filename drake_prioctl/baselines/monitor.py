"""The task errors of a level measured from the state, for controllers without task levels."""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, LeafSystem

from drake_prioctl.controller.kinematics import TaskKinematics


class TaskErrorMonitor(LeafSystem):
    """x̃ of a level's tasks (position [m], orientation ε [-]), as TaskLevelController reports it.

    The baselines' runs register one per level as "level_i" in the systems dict, so the run's
    logs and metrics are the same for every controller. The plant context is scratch space.

    .. pydrake_system::

        name: TaskErrorMonitor
        input_ports:
        - state_estimated
        output_ports:
        - task_error

    Args:
        plant: finalized plant of the robot.
        tasks: the level's position and orientation tasks.
    """

    def __init__(self, *, plant: MultibodyPlant, tasks):
        super().__init__()
        self._plant = plant
        self._context = plant.CreateDefaultContext()
        self.tasks = tuple(tasks)
        self._state_input = self.DeclareVectorInputPort(
            "state_estimated", plant.num_positions() + plant.num_velocities()
        )
        self.DeclareVectorOutputPort(
            "task_error",
            int(sum(t.dim for t in self.tasks)),
            self._calc_error,
            prerequisites_of_calc={self.input_port_ticket(self._state_input.get_index())},
        )

    def errors(self, x: np.ndarray) -> np.ndarray:
        """The stacked x̃ at state x."""
        self._plant.SetPositionsAndVelocities(self._context, x)
        out = []
        for task in self.tasks:
            X_WF = task.frame.CalcPoseInWorld(self._context)
            R_WF = X_WF.rotation().matrix()
            p_WP = R_WF @ getattr(task, "point", np.zeros(3)) + X_WF.translation()
            out.append(task.error(TaskKinematics(p_WP, R_WF, None, None)))
        return np.concatenate(out)

    def _calc_error(self, context: Context, output) -> None:
        output.SetFromVector(self.errors(self._state_input.Eval(context)))
