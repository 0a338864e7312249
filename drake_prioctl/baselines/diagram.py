"""The comparison controllers behind the same ports as PrioritizedController."""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder

from drake_prioctl.baselines.common import refuse_force_tasks
from drake_prioctl.baselines.impedance import CartesianImpedanceController
from drake_prioctl.baselines.joint_pd_id import JointPdInverseDynamics
from drake_prioctl.baselines.monitor import TaskErrorMonitor
from drake_prioctl.baselines.operational_space import OperationalSpaceController
from drake_prioctl.controller.setup import model_and_tasks, state_input
from drake_prioctl.scenarios import Scenario


def make_baseline(plant: MultibodyPlant, scenario: Scenario, levels):
    """The baseline system of `scenario.controller` (not "prioritized"), with its gains mapped
    from the scenario's (equivalent stiffness, see the README and each class)."""
    s = scenario
    null = s.nullspace
    posture = dict(q_desired=null.q_desired, stiffness=null.stiffness, damping=null.damping)
    if s.controller in ("osc", "osc_strict"):
        return OperationalSpaceController(
            plant=plant, levels=levels, strict=s.controller == "osc_strict", **posture
        )
    if s.controller == "impedance":
        return CartesianImpedanceController(
            plant=plant, levels=levels, q_reference=s.q_initial, **posture
        )
    first = levels[0]
    return JointPdInverseDynamics(
        plant=plant,
        q_desired=s.nullspace.q_desired,
        kp=float(np.mean(np.concatenate([t.kp for t in first]))),
        kd=float(np.mean(np.concatenate([t.kd for t in first]))),
    )


class BaselineController(Diagram):
    """A comparison controller (`scenario.controller`, not "prioritized") behind the ports of
    PrioritizedController, so that runs log and measure every controller alike.

    "controller" computes with the nominal model (it never reads the simulated robot's
    `robot_errors`); one TaskErrorMonitor per level ("task_error_i") gives the task errors.
    No observer: the baselines do not estimate the pushes; no torque limiter (the robot still
    clamps at its effort limits).

    .. pydrake_system::

        name: BaselineController
        input_ports:
        - position_measured
        - velocity_estimated
        output_ports:
        - torque_commanded
        - level_1_task_error … level_{l-1}_task_error

    Attributes as PrioritizedController's: `model_plant`, `tasks`, `levels` (the monitors),
    `hierarchy`, `observer` and `limiter` (None), `effort` (the model's effort limits),
    `command_source` and `systems` (the monitors also as "level_i").
    """

    def __init__(self, *, scenario: Scenario, model_plant: MultibodyPlant | None = None):
        super().__init__()
        s = scenario
        model, levels = model_and_tasks(s, model_plant)
        refuse_force_tasks(s.controller, levels)
        builder = DiagramBuilder()
        controller = builder.AddNamedSystem("controller", make_baseline(model, s, levels))
        systems: dict[str, object] = {"controller": controller, "model_plant": model}
        state = state_input(builder, model)
        monitors = []
        for i, tasks in enumerate(levels):
            monitor = builder.AddNamedSystem(
                f"task_error_{i + 1}", TaskErrorMonitor(plant=model, tasks=tasks)
            )
            builder.Connect(state, monitor.GetInputPort("state_estimated"))
            builder.ExportOutput(monitor.GetOutputPort("task_error"), f"level_{i + 1}_task_error")
            systems[f"level_{i + 1}"] = monitor
            monitors.append(monitor)
        builder.Connect(state, controller.GetInputPort("state_estimated"))
        command = controller.GetOutputPort("generalized_force_commanded")
        builder.ExportOutput(command, "torque_commanded")
        builder.BuildInto(self)
        self.set_name("controller")
        self.model_plant = model
        self.levels = monitors
        self.tasks = levels
        self.hierarchy = None
        self.observer = None
        self.limiter = None
        self.effort = model.GetEffortUpperLimits()
        self.command_source = command  # the leaf port behind `torque_commanded`
        self.systems = systems
