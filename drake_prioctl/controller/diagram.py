"""The prioritized controller–observer as one Diagram, like Drake's InverseDynamicsController.

`PrioritizedController` is built from the controller part of a resolved scenario and the
controller's model plant; it reads the robot through the ports a robot provides and computes
only with its model. `BaselineController` (baselines/diagram.py) gives the comparison
controllers the same ports; setup.py holds what both are built from.
"""

from collections.abc import Sequence

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, OutputPort
from pydrake.systems.primitives import Adder, ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_prioctl.controller.dynamics import ArmDynamicsSystem, GravityCoriolisCompensation
from drake_prioctl.controller.hierarchy_system import TaskHierarchy
from drake_prioctl.controller.joint_limits import JointLimitGuard
from drake_prioctl.controller.limiter import TorqueLimiter
from drake_prioctl.controller.null_space import NullSpaceImpedance
from drake_prioctl.controller.observer import MomentumObserver
from drake_prioctl.controller.safety import SafetySupervisor
from drake_prioctl.controller.setup import (
    effort_limits,
    has_force,
    model_and_tasks,
    null_space_limits,
    singular_start,
    state_input,
    task_bounds,
    velocity_limits,
)
from drake_prioctl.controller.singularity import SingularityMonitor
from drake_prioctl.controller.tare import ResidualTare
from drake_prioctl.controller.task_level import TaskLevelController
from drake_prioctl.controller.tasks import Task
from drake_prioctl.controller.watchdog import LoopWatchdog
from drake_prioctl.errors import ConfigError, HierarchyError
from drake_prioctl.filters import low_pass_filter
from drake_prioctl.models import SENSOR_JOINT
from drake_prioctl.scenarios import Scenario


class PrioritizedController(Diagram):
    """The prioritized controller–observer of a resolved scenario (eqs 6–26, §5.4).

    It computes with `model_plant` only (by default `make_model_plant` of the scenario's robot
    and tool), never with the robot it drives. Its systems are added by name: "dynamics",
    "hierarchy", "level_1" … "level_{l-1}", "nullspace", "gravity_coriolis", "observer",
    "torque_sum", and as the scenario asks "limiter", "supervisor", "watchdog", "base_sum",
    "joint_guard", "guarded_base", "singularity", "residual_tare", "contact_filter".

    .. pydrake_system::

        name: PrioritizedController
        input_ports:
        - position_measured
        - velocity_estimated
        - torque_applied
        - torque_measured (with limits, when the command reaches the motors undelayed)
        - ft_measured (with a tool)
        - ft_generalized_force_measured (with a tool)
        output_ports:
        - torque_commanded
        - torque_desired
        - torque_unlimited
        - external_torque_estimated
        - level_1_task_error … level_{l-1}_task_error
        - hierarchy
        - limiting_estimated (with limits)
        - safety_state_estimated (with safety)
        - relative_sigma_estimated (with hierarchy.singular_start > 0)
        - singularity_events_estimated (with hierarchy.singular_start > 0)
        - external_torque_estimated_tared (with observer.tare_duration > 0)

    `torque_applied` is the torque the motors applied over the step the measured state closes,
    which the observer integrates; `ft_measured` the tool's force f_f and
    `ft_generalized_force_measured` J_fᵀ f_f, which the residual excludes (eq 21).
    `torque_measured` is the last command the motors received: the rate limit is centred on it
    when the command reaches them directly; with a delay line (`sensing.command_delay_ticks`)
    the limiter reads its own output instead, inside (TorqueLimiter's docstring).
    `torque_desired` is the demand before the limits, `torque_unlimited` the plain sum τ of
    eq 19 (both equal to `torque_commanded` without limits).

    Attributes: `model_plant`, `scenario` (the resolved scenario it was built from), `tasks`
    (the task objects of each level), `levels` (their
    TaskLevelControllers), `hierarchy`, `observer`, `limiter` (or None), `effort`,
    `command_source` (the leaf output port behind `torque_commanded`) and `systems`, its parts
    by name with the model under "model_plant".
    """

    def __init__(
        self,
        *,
        scenario: Scenario,
        model_plant: MultibodyPlant | None = None,
        levels: Sequence[Sequence[Task]] | None = None,
        desired_inputs: Sequence[str] = (),
    ):
        super().__init__()
        s = scenario
        if levels is None:
            plant, levels = model_and_tasks(s, model_plant)
            configs = [level.tasks for level in s.levels]
        else:  # task objects of one's own, on `model_plant`, in place of the scenario's levels
            if model_plant is None:
                raise ConfigError("model_plant", None, "the plant the given tasks were made on")
            plant, levels, configs = model_plant, [list(level) for level in levels], None
        names = [task.name for level in levels for task in level]
        for name in desired_inputs:
            if name not in names:
                raise ConfigError("desired_inputs", name, f"the name of a task, one of {names}")
        model_plant = plant
        # Choosing the Ott splits at q_initial is a checked prioritize: a rank-deficient level
        # or a singular start is reported here, before anything is added to the builder.
        try:
            task_hierarchy = TaskHierarchy(
                plant=plant,
                levels=levels,
                q_reference=s.q_initial,
                method=s.hierarchy.method,
                damping=s.hierarchy.damping,
                sigma_start=s.hierarchy.singular_start,
                sigma_end=s.hierarchy.singular_end,
            )
        except HierarchyError as e:
            q = [round(float(x), 4) for x in s.q_initial]
            raise HierarchyError(
                f"at q_initial = {q}: {e} (scenario fields hierarchy.damping, "
                "hierarchy.singular_start)"
            ) from e
        if any(has_force(t) for t in levels) and not plant.HasJointNamed(SENSOR_JOINT):
            raise ConfigError("tool.enabled", False, "a tool with its sensor for the force tasks")
        builder = DiagramBuilder()
        n = plant.num_velocities()
        systems: dict[str, object] = {"model_plant": model_plant}
        self._s, self._builder, self._systems = s, builder, systems
        effort = effort_limits(plant, s)
        # Each torque term (the levels, the null space) gets an equal share of what gravity and
        # Coriolis leave of the limits: their sum, the demand, stays within the limits.
        bounded = s.limits.enabled and s.limits.term_bound
        share = dict(torque_limit=effort if bounded else None, torque_share=1.0 / (len(levels) + 1))
        needs_M_dot = s.observer.discretisation == "trapezoidal" or len(levels) >= 2
        dynamics = self._add(
            "dynamics",
            ArmDynamicsSystem(plant=plant, with_M_dot=needs_M_dot, stack=task_hierarchy.stack),
        )
        hierarchy = self._add("hierarchy", task_hierarchy)
        observer = self._add(
            "observer",
            MomentumObserver(
                num_velocities=n,
                gain=s.observer.gain,
                time_step=s.time_step,
                discretisation=s.observer.discretisation,
            ),
        )
        residual = observer.get_output_port()
        # The tasks whose reference can move: a trajectory, or an input of the diagram's.
        self._moving = {
            task.name
            for i, tasks in enumerate(levels)
            for j, task in enumerate(tasks)
            if task.name in desired_inputs or (configs is not None and configs[i][j].waypoints)
        }
        level_systems = []
        for i, tasks in enumerate(levels):
            level = self._add(
                f"level_{i + 1}",
                TaskLevelController(
                    level=i,
                    tasks=tasks,
                    num_velocities=n,
                    compensate=s.observer.compensate,
                    time_step=s.time_step,
                    singular_damping=s.hierarchy.singular_damping,
                    **task_bounds(s),
                    **share,
                    slow_sigma=5.0 * s.hierarchy.singular_start,
                    above=levels[:i],
                    moving_above=self._moving,
                ),
            )
            builder.Connect(residual, level.GetInputPort("external_generalized_force_estimated"))
            level_systems.append(level)
        self._desired = self._add_desired(levels, configs, desired_inputs)
        self._exported: dict = {}
        for i, level in enumerate(level_systems):
            self._connect_desired(level, [task for tasks in levels[: i + 1] for task in tasks])
        nullspace = self._add(
            "nullspace",
            NullSpaceImpedance(
                q_desired=s.nullspace.q_desired,
                stiffness=s.nullspace.stiffness,
                damping=s.nullspace.damping,
                **share,
                joint_limits=null_space_limits(plant, s),
            ),
        )
        compensation = self._add("gravity_coriolis", GravityCoriolisCompensation(num_velocities=n))
        torque_sources = [*level_systems, nullspace, compensation]
        total = self._add("torque_sum", Adder(len(torque_sources), n))
        for k, source in enumerate(torque_sources):
            builder.Connect(
                source.GetOutputPort("generalized_force_commanded"), total.get_input_port(k)
            )
        for reader in torque_sources[:-1]:  # the levels and the null space
            builder.Connect(hierarchy.GetOutputPort("hierarchy"), reader.GetInputPort("hierarchy"))
        for reader in (hierarchy, observer, compensation):
            builder.Connect(
                dynamics.GetOutputPort("arm_dynamics"), reader.GetInputPort("arm_dynamics")
            )
        state = state_input(builder, plant)
        builder.Connect(state, dynamics.GetInputPort("state_estimated"))
        builder.ExportInput(observer.GetInputPort("actuation_measured"), "torque_applied")
        if plant.HasJointNamed(SENSOR_JOINT):
            self._connect_sensor(level_systems, levels, observer)
        command = self._add_limiter(len(levels), state, effort)
        builder.ExportOutput(command, "torque_commanded")
        limiter = systems.get("limiter")
        demand = limiter.GetOutputPort("generalized_force_desired") if limiter else command
        builder.ExportOutput(demand, "torque_desired")
        builder.ExportOutput(total.get_output_port(), "torque_unlimited")
        builder.ExportOutput(residual, "external_torque_estimated")
        for i, level in enumerate(level_systems):
            builder.ExportOutput(level.GetOutputPort("task_error"), f"level_{i + 1}_task_error")
        builder.ExportOutput(hierarchy.GetOutputPort("hierarchy"), "hierarchy")
        if limiter is not None:
            builder.ExportOutput(limiter.GetOutputPort("limiting_estimated"), "limiting_estimated")
        if "supervisor" in systems:
            builder.ExportOutput(
                systems["supervisor"].GetOutputPort("safety_state_estimated"),
                "safety_state_estimated",
            )
        if s.hierarchy.singular_start > 0:
            monitor = self._add(
                "singularity",
                SingularityMonitor(
                    num_levels=len(levels),
                    threshold=s.hierarchy.singular_start,
                    time_step=s.time_step,
                ),
            )
            builder.Connect(hierarchy.GetOutputPort("hierarchy"), monitor.GetInputPort("hierarchy"))
            for name in ("relative_sigma_estimated", "singularity_events_estimated"):
                builder.ExportOutput(monitor.GetOutputPort(name), name)
        if s.observer.tare_duration > 0:
            tare = self._add(
                "residual_tare",
                ResidualTare(
                    num_velocities=n, duration=s.observer.tare_duration, time_step=s.time_step
                ),
            )
            builder.Connect(residual, tare.get_input_port())
            builder.ExportOutput(tare.get_output_port(), "external_torque_estimated_tared")
        builder.BuildInto(self)
        self.set_name("controller")
        del self._builder
        self.model_plant = model_plant
        self.scenario = s
        self.levels = level_systems
        self.tasks = levels
        self.hierarchy = hierarchy
        self.observer = observer
        self.limiter = limiter
        self.effort = effort
        self.command_source = command  # the leaf port behind `torque_commanded`
        self.systems = systems

    def _add(self, name: str, system):
        self._systems[name] = self._builder.AddNamedSystem(name, system)
        return system

    def _add_desired(self, levels, configs, exported) -> dict:
        """Each task's reference, by task name: an exported input `<task>_desired` for the tasks
        in `exported`, else a source inside — the scenario's waypoints as a TrajectorySource
        [x_d, ẋ_d, ẍ_d], or the task's fixed target as a ConstantVectorSource."""
        out = {}
        for i, tasks in enumerate(levels):
            for j, task in enumerate(tasks):
                if task.desired_size == 0 or task.name in exported:
                    continue
                config = configs[i][j] if configs is not None else None
                if config is not None and config.waypoints:
                    path = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
                        config.waypoint_times,
                        np.asarray(config.waypoints, dtype=float).T,
                        np.zeros(3),
                        np.zeros(3),
                    )
                    source = TrajectorySource(path, 2, zero_derivatives_beyond_limits=True)
                else:
                    source = ConstantVectorSource(task.desired())
                out[task.name] = self._add(f"{task.name}_desired", source).get_output_port()
        return out

    def _connect_desired(self, system, tasks) -> None:
        """`system`'s `<task>_desired` inputs from the task's source, or from the diagram's input
        of that name (several systems may read one exported input)."""
        for task in tasks:
            if task.desired_size == 0 or not system.HasInputPort(f"{task.name}_desired"):
                continue
            port = system.GetInputPort(f"{task.name}_desired")
            if task.name in self._desired:
                self._builder.Connect(self._desired[task.name], port)
            elif task.name in self._exported:  # one exported input feeds every reader
                self._builder.ConnectToSame(self._exported[task.name], port)
            else:
                self._builder.ExportInput(port, f"{task.name}_desired")
                self._exported[task.name] = port

    def _connect_sensor(self, level_systems, levels, observer) -> None:
        """The F/T inputs: f_f to the force levels, J_fᵀ f_f (low-passed with
        `observer.contact_cutoff_hz`) to the observer, which excludes the intentional contact
        from the residual (eq 21)."""
        s, builder = self._s, self._builder
        contact_inputs = [observer.GetInputPort("contact_generalized_force_measured")]
        if s.observer.contact_cutoff_hz > 0:
            contact_filter = self._add(
                "contact_filter",
                low_pass_filter(
                    size=observer.GetInputPort("contact_generalized_force_measured").size(),
                    cutoff_hz=s.observer.contact_cutoff_hz,
                    time_step=s.time_step,
                    field="observer.contact_cutoff_hz",
                ),
            )
            builder.Connect(contact_filter.get_output_port(), contact_inputs[0])
            contact_inputs = [contact_filter.get_input_port()]
        builder.ExportInput(contact_inputs[0], "ft_generalized_force_measured")
        force_inputs = [
            level.GetInputPort("force_measured")
            for level, tasks in zip(level_systems, levels, strict=True)
            if has_force(tasks)
        ]
        if force_inputs:
            builder.ExportInput(force_inputs[0], "ft_measured")
            for port in force_inputs[1:]:
                builder.ConnectInput("ft_measured", port)

    def _add_limiter(self, num_levels: int, state: OutputPort, effort: np.ndarray) -> OutputPort:
        """The torque limiter ("limiter") between the controller's terms and the motors; returns
        the command port.

        Its base is the gravity–Coriolis compensation (plus the §5.4 fallback of
        `_add_supervisor`, which reads the measured `state`, and the joint guard), its shed-able
        terms the levels and then the null space. Its rate limit refers to the last command sent
        toward the motors: the exported `torque_measured` when the command reaches them
        directly, its own output when a delay line takes it. With `limits.enabled: false` the
        plain sum is the command.
        """
        s, builder, systems = self._s, self._builder, self._systems
        total = systems["torque_sum"]
        if not s.limits.enabled:
            return total.get_output_port()
        n = len(effort)
        limiter = self._add(
            "limiter",
            TorqueLimiter(
                num_velocities=n,
                num_terms=num_levels + 1,
                effort=effort,
                rate=np.broadcast_to(np.asarray(s.limits.rate, dtype=float) * 1e3, (n,)),
                time_step=s.time_step,
            ),
        )
        base = systems["gravity_coriolis"].GetOutputPort("generalized_force_commanded")
        if s.safety.enabled:
            base = self._add_supervisor(state, effort, limiter)
        base = self._add_joint_guard(effort, base)
        builder.Connect(base, limiter.GetInputPort("base_generalized_force_commanded"))
        terms = [systems[f"level_{i + 1}"] for i in range(num_levels)] + [systems["nullspace"]]
        for k, term in enumerate(terms):
            builder.Connect(
                term.GetOutputPort("generalized_force_commanded"),
                limiter.GetInputPort(f"term_{k + 1}_generalized_force_commanded"),
            )
        command = limiter.GetOutputPort("generalized_force_commanded")
        # The rate box is centred on the last command sent. With a delay line that is the
        # limiter's own output, which the line samples in the same update; the motors' torque
        # would be the command of k ticks before, and a box around a stale torque clips every
        # tick and, fed back through the delay, sustains a limit cycle (TorqueLimiter).
        if s.sensing.command_delay_ticks > 0:
            builder.Connect(command, limiter.GetInputPort("torque_sent"))
        else:
            builder.ExportInput(limiter.GetInputPort("torque_sent"), "torque_measured")
        return command

    def _add_supervisor(self, state: OutputPort, effort, limiter) -> OutputPort:
        """The §5.4 SafetySupervisor ("supervisor"): it weights the limiter's task terms and
        adds its fallback impedance to the never-shed base ("base_sum" = compensation +
        fallback), whose output port is returned. It reads the measured `state`; the joint
        limits it knows are the controller model's."""
        s, builder, systems = self._s, self._builder, self._systems
        n = len(effort)
        model = systems["model_plant"]
        sup = s.safety
        supervisor = self._add(
            "supervisor",
            SafetySupervisor(
                num_velocities=n,
                effort=effort,
                engage=sup.engage,
                release=sup.release,
                dwell=sup.dwell,
                blend=sup.blend,
                stiffness=np.broadcast_to(np.asarray(sup.stiffness, dtype=float), (n,)),
                damping=sup.damping,
                time_step=s.time_step,
                position_limits=(model.GetPositionLowerLimits(), model.GetPositionUpperLimits()),
                **singular_start(s, systems),
            ),
        )
        builder.Connect(state, supervisor.GetInputPort("state_estimated"))
        builder.Connect(
            systems["observer"].get_output_port(),
            supervisor.GetInputPort("external_generalized_force_estimated"),
        )
        builder.Connect(
            supervisor.GetOutputPort("task_weight_commanded"),
            limiter.GetInputPort("task_weight_commanded"),
        )
        if sup.watch_loop:
            self._add_watchdog(state, limiter, supervisor)
        base = self._add("base_sum", Adder(2, n))
        builder.Connect(
            systems["gravity_coriolis"].GetOutputPort("generalized_force_commanded"),
            base.get_input_port(0),
        )
        builder.Connect(
            supervisor.GetOutputPort("generalized_force_commanded"), base.get_input_port(1)
        )
        return base.get_output_port()

    def _add_watchdog(self, state: OutputPort, limiter, supervisor) -> None:
        """The LoopWatchdog ("watchdog") that hands the tasks to the supervisor's latched
        fallback when the loop goes wrong without a push; it watches level 1's position and
        orientation tasks."""
        s, builder, systems = self._s, self._builder, self._systems
        watchdog = self._add(
            "watchdog",
            LoopWatchdog(
                velocity_limits=velocity_limits(systems["model_plant"], s),
                tasks=systems["level_1"].tasks,
                limited_time=s.safety.limited_time,
                velocity_fraction=s.safety.velocity_fraction,
                error_bound=s.safety.error_bound,
                time_step=s.time_step,
            ),
        )
        builder.Connect(state, watchdog.GetInputPort("state_estimated"))
        self._connect_desired(watchdog, watchdog.tasks)
        builder.Connect(
            systems["dynamics"].GetOutputPort("arm_dynamics"), watchdog.GetInputPort("arm_dynamics")
        )
        builder.Connect(
            limiter.GetOutputPort("command_limited_estimated"),
            watchdog.GetInputPort("command_limited_estimated"),
        )
        builder.Connect(
            supervisor.GetOutputPort("task_weight_commanded"),
            watchdog.GetInputPort("task_weight_commanded"),
        )
        builder.Connect(
            watchdog.GetOutputPort("loop_fault_estimated"),
            supervisor.GetInputPort("loop_fault_estimated"),
        )

    def _add_joint_guard(self, effort, base: OutputPort) -> OutputPort:
        """The JointLimitGuard ("joint_guard", layer 2 of systems/joint_limits.py) added to the
        limiter's never-shed `base` ("guarded_base"); returns the output port of the sum, or
        `base` unchanged when `limits.guard_margin` is 0."""
        s, builder, systems = self._s, self._builder, self._systems
        lim = s.limits
        if lim.guard_margin <= 0.0 or lim.guard_torque <= 0.0:
            return base
        plant = systems["model_plant"]
        guard = self._add(
            "joint_guard",
            JointLimitGuard(
                lower=plant.GetPositionLowerLimits(),
                upper=plant.GetPositionUpperLimits(),
                margin=lim.guard_margin,
                peak=lim.guard_torque * effort,
            ),
        )
        builder.Connect(systems["dynamics"].GetOutputPort("arm_dynamics"), guard.get_input_port())
        total = self._add("guarded_base", Adder(2, plant.num_velocities()))
        builder.Connect(base, total.get_input_port(0))
        builder.Connect(guard.get_output_port(), total.get_input_port(1))
        return total.get_output_port()
