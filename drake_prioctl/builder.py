"""The diagram builder: a resolved scenario wired into plant, controller–observer and pushes.

Imports run one way: builder → scenarios (data) → systems → tasks / hierarchy.
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, OutputPort
from pydrake.systems.primitives import (
    Adder,
    DiscreteTimeDelay,
    ZeroOrderHold,
)

from drake_prioctl.baselines.common import refuse_force_tasks
from drake_prioctl.baselines.impedance import CartesianImpedanceController
from drake_prioctl.baselines.joint_pd_id import JointPdInverseDynamics
from drake_prioctl.baselines.monitor import TaskErrorMonitor
from drake_prioctl.baselines.operational_space import OperationalSpaceController
from drake_prioctl.errors import ConfigError, HierarchyError
from drake_prioctl.models import get_robot
from drake_prioctl.robot_errors import friction_arrays
from drake_prioctl.scenarios import Scenario, finite_array, resolved
from drake_prioctl.scene import SENSOR_JOINT, TOOL_TIP_FRAME, add_scene, make_model_plant
from drake_prioctl.systems.controller import (
    ArmDynamicsSystem,
    GravityCoriolisCompensation,
    NullSpaceImpedance,
    TaskHierarchy,
    TaskLevelController,
)
from drake_prioctl.systems.friction import JointFriction
from drake_prioctl.systems.joint_limits import JointLimitGuard
from drake_prioctl.systems.observer import MomentumObserver
from drake_prioctl.systems.pushes import Push, PushSource
from drake_prioctl.systems.safety import SafetySupervisor, SingularityMonitor, TorqueLimiter
from drake_prioctl.systems.sensing import JitteredDelay, JointSensing, low_pass_filter
from drake_prioctl.systems.sensor import ForceTorqueSensor
from drake_prioctl.systems.tare import ResidualTare
from drake_prioctl.systems.watchdog import LoopWatchdog
from drake_prioctl.tasks import ForceTask, OrientationTask, PositionTask


def check_reach(plant: MultibodyPlant, scenario: Scenario, task, field: str) -> None:
    """Raise a ConfigError if a position target lies beyond the arm's reach.

    The point can be no farther from the shoulder (the origin of link 2, on the axis of joint 2)
    than at the stretched configuration q = 0; the target is checked on the controlled axes only.
    """
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.zeros(plant.num_positions()))
    shoulder_frame = plant.GetBodyByName(get_robot(scenario.robot).links[1]).body_frame()
    shoulder = shoulder_frame.CalcPoseInWorld(context).translation()
    reach = np.linalg.norm(task.frame.CalcPoseInWorld(context) @ task.point - shoulder)
    distance = np.linalg.norm((task.target - shoulder)[task.rows])
    if distance > reach:
        raise ConfigError(
            f"{field}.target",
            [float(x) for x in task.target],
            f"a point within reach on axes {task.axes!r}: {distance:.3f} m from the shoulder "
            f"at {np.round(shoulder, 4).tolist()}, farther than the {reach:.3f} m the point "
            "can reach",
        )


def check_joint_limits(plant: MultibodyPlant, scenario: Scenario) -> None:
    """Raise a ConfigError if a joint of q_initial or nullspace.q_desired (resolved) lies beyond
    the plant's position limits, naming the joint, its value and its range in degrees."""
    low, high = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    for field, q in (
        ("q_initial", scenario.q_initial),
        ("nullspace.q_desired", scenario.nullspace.q_desired),
    ):
        for k, value in enumerate(q):
            if not low[k] <= value <= high[k]:
                raise ConfigError(
                    f"{field}[{k}]",
                    float(value),
                    f"an angle within joint {k + 1}'s limits [{low[k]:.4f}, {high[k]:.4f}] rad "
                    f"([{np.degrees(low[k]):.1f}, {np.degrees(high[k]):.1f}] deg)",
                )


def make_tasks(plant: MultibodyPlant, scenario: Scenario) -> list[list]:
    """The task objects of every level, targets filled in from the initial configuration."""
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, scenario.q_initial)
    levels = []
    for i, level in enumerate(scenario.levels):
        tasks = []
        for j, cfg in enumerate(level.tasks):
            field = f"levels[{i}].tasks[{j}]"
            common = dict(
                plant=plant, name=cfg.name, frame=cfg.frame, kp=cfg.kp, kd=cfg.kd, field=field
            )
            if cfg.kind == "force":
                tasks.append(
                    ForceTask(
                        axes=cfg.axes,
                        point=cfg.point,
                        target=finite_array(f"{field}.target", cfg.target, 3),
                        ki=cfg.ki,
                        integral_limit=cfg.integral_limit,
                        contact_threshold=cfg.contact_threshold,
                        kd_contact=cfg.kd_contact,
                        integral_band=cfg.integral_band,
                        **common,
                    )
                )
            elif cfg.kind == "position":
                probe = PositionTask(axes=cfg.axes, point=cfg.point, **common)
                if cfg.target:
                    target = finite_array(f"{field}.target", cfg.target, 3)
                else:
                    target = probe.frame.CalcPoseInWorld(context) @ probe.point
                task = PositionTask(axes=cfg.axes, point=cfg.point, target=target, **common)
                check_reach(plant, scenario, task, field)
                tasks.append(task)
            else:
                probe = OrientationTask(target=np.eye(3), **common)
                if cfg.target:
                    rpy = finite_array(f"{field}.target", cfg.target, 3)
                    target = RollPitchYaw(rpy).ToRotationMatrix().matrix()
                else:
                    target = probe.frame.CalcPoseInWorld(context).rotation().matrix()
                tasks.append(OrientationTask(target=target, **common))
        levels.append(tasks)
    return levels


def add_controller(
    builder: DiagramBuilder,
    plant: MultibodyPlant,
    scenario: Scenario,
    *,
    model_plant: MultibodyPlant | None = None,
) -> dict[str, object]:
    """Wire the whole controller–observer of `scenario` to `plant` (finalized, in `builder`).

    `plant` is the simulated robot; the controller computes with `model_plant`, a standalone
    plant of the nominal robot (by default `make_model_plant` of the scenario's robot and tool),
    never with `plant`: the simulated robot's `robot_errors` stay unknown to it. It reads the
    robot through the scenario's `sensing` (see `add_sensing`) and drives it through
    `connect_actuation`.

    Systems are added by name: "dynamics", "hierarchy", "level_1" … "level_{l-1}", "nullspace",
    "gravity_coriolis", "observer", "torque_sum", "limiter" (with `limits.enabled`),
    "supervisor" and "base_sum" (with `safety.enabled`), "singularity", and as the scenario asks
    "ft_sensor", "joint_sensing", "command_delay", "command_sent", "observer_actuation_hold",
    "observer_contact_hold", "contact_filter", "residual_tare". Returns the systems by name, with
    the model under "model_plant". This is always the prioritized controller;
    `add_selected_controller` follows `scenario.controller`.
    """
    s = resolved(scenario)
    if model_plant is None:
        model_plant = make_model_plant(robot=s.robot, time_step=s.time_step, tool=s.tool)
    sim_plant, plant = plant, model_plant  # below, `plant` is the controller's model
    check_joint_limits(plant, s)
    levels = make_tasks(plant, s)
    # Choosing the Ott splits at q_initial is a checked prioritize: a rank-deficient level or a
    # singular start is reported here, before anything is added to the builder.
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
            f"at q_initial = {q}: {e} (scenario fields hierarchy.damping, hierarchy.singular_start)"
        ) from e
    n = plant.num_velocities()
    systems: dict[str, object] = {"model_plant": model_plant}
    effort = effort_limits(plant, s)
    # Each torque term (the levels, the null space) gets an equal share of what gravity and
    # Coriolis leave of the limits: their sum, the demand, stays within the limits.
    bounded = s.limits.enabled and s.limits.term_bound
    share = dict(torque_limit=effort if bounded else None, torque_share=1.0 / (len(levels) + 1))
    needs_M_dot = s.observer.discretisation == "trapezoidal" or len(levels) >= 2
    dynamics = builder.AddNamedSystem(
        "dynamics",
        ArmDynamicsSystem(plant=plant, with_M_dot=needs_M_dot, stack=task_hierarchy.stack),
    )
    systems["dynamics"] = dynamics
    hierarchy = builder.AddNamedSystem("hierarchy", task_hierarchy)
    systems["hierarchy"] = hierarchy
    observer = builder.AddNamedSystem(
        "observer",
        MomentumObserver(
            num_velocities=n,
            gain=s.observer.gain,
            time_step=s.time_step,
            discretisation=s.observer.discretisation,
        ),
    )
    systems["observer"] = observer
    torque_sources = []
    for i, tasks in enumerate(levels):
        level = builder.AddNamedSystem(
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
            ),
        )
        builder.Connect(
            observer.get_output_port(), level.GetInputPort("external_generalized_force_estimated")
        )
        torque_sources.append(level)
        systems[f"level_{i + 1}"] = level
    nullspace = builder.AddNamedSystem(
        "nullspace",
        NullSpaceImpedance(
            q_desired=s.nullspace.q_desired,
            stiffness=s.nullspace.stiffness,
            damping=s.nullspace.damping,
            **share,
            joint_limits=null_space_limits(plant, s),
        ),
    )
    compensation = builder.AddNamedSystem(
        "gravity_coriolis", GravityCoriolisCompensation(num_velocities=n)
    )
    systems["nullspace"] = nullspace
    systems["gravity_coriolis"] = compensation
    torque_sources += [nullspace, compensation]
    total = builder.AddNamedSystem("torque_sum", Adder(len(torque_sources), n))
    systems["torque_sum"] = total
    for k, source in enumerate(torque_sources):
        builder.Connect(
            source.GetOutputPort("generalized_force_commanded"), total.get_input_port(k)
        )
    for reader in torque_sources[:-1]:  # the levels and the null space
        builder.Connect(hierarchy.GetOutputPort("hierarchy"), reader.GetInputPort("hierarchy"))
    for reader in (hierarchy, observer, compensation):
        builder.Connect(dynamics.GetOutputPort("arm_dynamics"), reader.GetInputPort("arm_dynamics"))
    state = add_sensing(builder, sim_plant, s, systems)  # what the controller measures
    builder.Connect(state, dynamics.GetInputPort("state_estimated"))
    force_levels = [systems[f"level_{i + 1}"] for i, t in enumerate(levels) if _has_force(t)]
    if sim_plant.HasJointNamed(SENSOR_JOINT):
        # The sensor is hardware: it reads the simulated robot's reaction forces.
        sensor = builder.AddNamedSystem(
            "ft_sensor",
            ForceTorqueSensor(
                plant=sim_plant,
                joint=SENSOR_JOINT,
                tip_frame=TOOL_TIP_FRAME,
                time_step=s.time_step,
                noise_std=s.sensor.noise_std,
                cutoff_hz=s.sensor.cutoff_hz,
                seed=s.sensor.seed,
                bias=s.sensor.bias,
            ),
        )
        systems["ft_sensor"] = sensor
        builder.Connect(sim_plant.get_state_output_port(), sensor.GetInputPort("state"))
        builder.Connect(
            sim_plant.get_reaction_forces_output_port(), sensor.GetInputPort("reaction_forces")
        )
        # The intentional contact is measured and excluded from the residual (eq 21).
        contact = observer_sample(
            builder,
            s,
            systems,
            "observer_contact_hold",
            sensor.GetOutputPort("contact_generalized_force_measured"),
        )
        if s.observer.contact_cutoff_hz > 0:
            contact_filter = builder.AddNamedSystem(
                "contact_filter",
                low_pass_filter(
                    size=n,
                    cutoff_hz=s.observer.contact_cutoff_hz,
                    time_step=s.time_step,
                    field="observer.contact_cutoff_hz",
                ),
            )
            builder.Connect(contact, contact_filter.get_input_port())
            contact = contact_filter.get_output_port()
            systems["contact_filter"] = contact_filter
        builder.Connect(contact, observer.GetInputPort("contact_generalized_force_measured"))
        for level in force_levels:
            builder.Connect(
                sensor.GetOutputPort("force_measured"), level.GetInputPort("force_measured")
            )
    elif force_levels:
        raise ConfigError("tool.enabled", False, "a tool with its sensor for the force tasks")
    command = add_limiter(builder, sim_plant, s, systems, len(levels), state, effort)
    connect_actuation(builder, sim_plant, s, systems, command)
    if s.hierarchy.singular_start > 0:
        monitor = builder.AddNamedSystem(
            "singularity",
            SingularityMonitor(
                num_levels=len(levels),
                threshold=s.hierarchy.singular_start,
                time_step=s.time_step,
            ),
        )
        systems["singularity"] = monitor
        builder.Connect(hierarchy.GetOutputPort("hierarchy"), monitor.GetInputPort("hierarchy"))
    if s.observer.tare_duration > 0:
        tare = builder.AddNamedSystem(
            "residual_tare",
            ResidualTare(
                num_velocities=n, duration=s.observer.tare_duration, time_step=s.time_step
            ),
        )
        builder.Connect(observer.get_output_port(), tare.get_input_port())
        systems["residual_tare"] = tare
    return systems


def add_selected_controller(
    builder: DiagramBuilder, plant: MultibodyPlant, scenario: Scenario
) -> dict[str, object]:
    """The scenario's `controller`: `add_controller` for "prioritized", else `add_baseline`."""
    s = resolved(scenario)
    if s.controller == "prioritized":
        return add_controller(builder, plant, s)
    return add_baseline(builder, plant, s)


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


def add_baseline(
    builder: DiagramBuilder, plant: MultibodyPlant, scenario: Scenario
) -> dict[str, object]:
    """Wire the baseline `scenario.controller` to `plant` (the simulated robot): "controller"
    computes with the nominal model (like the prioritized controller, it never reads the
    simulated robot's `robot_errors`), reads the scenario's `sensing` and drives the motors
    through `connect_actuation` with its one `generalized_force_commanded` port. One
    TaskErrorMonitor per level, "task_error_i" in the diagram, is returned as "level_i" so runs
    log and measure every controller alike. No observer: the baselines do not estimate the
    pushes; no torque limiter (the plant still clamps at the effort limits).
    """
    s = resolved(scenario)
    model = make_model_plant(robot=s.robot, time_step=s.time_step, tool=s.tool)
    check_joint_limits(model, s)
    levels = make_tasks(model, s)
    refuse_force_tasks(s.controller, levels)
    controller = builder.AddNamedSystem("controller", make_baseline(model, s, levels))
    systems: dict[str, object] = {"controller": controller, "model_plant": model}
    state = add_sensing(builder, plant, s, systems)
    for i, tasks in enumerate(levels):
        monitor = builder.AddNamedSystem(
            f"task_error_{i + 1}", TaskErrorMonitor(plant=model, tasks=tasks)
        )
        builder.Connect(state, monitor.GetInputPort("state_estimated"))
        systems[f"level_{i + 1}"] = monitor
    builder.Connect(state, controller.GetInputPort("state_estimated"))
    connect_actuation(
        builder, plant, s, systems, controller.GetOutputPort("generalized_force_commanded")
    )
    return systems


def task_bounds(s: Scenario) -> dict[str, float]:
    """The bounded task commands of `limits` as TaskLevelController arguments (0: none)."""
    lim = s.limits
    on = 1.0 if lim.enabled else 0.0
    return {
        "max_velocity": on * lim.task_velocity,
        "max_acceleration": on * lim.task_acceleration,
        "max_angular_velocity": on * lim.task_angular_velocity,
        "max_angular_acceleration": on * lim.task_angular_acceleration,
    }


def effort_limits(plant: MultibodyPlant, s: Scenario) -> np.ndarray:
    """|τ| limit per joint [Nm], (nv,): `limits.effort`, or the model's effort limits."""
    n = plant.num_velocities()
    effort = np.asarray(s.limits.effort or plant.GetEffortUpperLimits(), dtype=float)
    if not np.all(np.isfinite(effort)):
        raise ConfigError("limits.effort", [], "finite effort limits: the model has none; set them")
    return np.broadcast_to(effort, (n,)).copy()


def velocity_limits(plant: MultibodyPlant, s: Scenario) -> np.ndarray:
    """|q̇| limit per joint [rad/s], (nv,): `limits.velocity`, or the model's velocity limits."""
    n = plant.num_velocities()
    v = np.asarray(s.limits.velocity or plant.GetVelocityUpperLimits(), dtype=float)
    if not np.all(np.isfinite(v)):
        raise ConfigError("limits.velocity", [], "finite limits: the model has none; set them")
    return np.broadcast_to(v, (n,)).copy()


def add_watchdog(builder, state: OutputPort, s: Scenario, systems: dict, limiter, supervisor):
    """The LoopWatchdog ("watchdog") that hands the tasks to the supervisor's latched fallback
    when the loop goes wrong without a push; it watches level 1's position and orientation
    rows."""
    level = systems["level_1"]
    rows = np.concatenate([np.full(task.dim, task.units in ("m", "rad")) for task in level.tasks])
    sup = s.safety
    watchdog = builder.AddNamedSystem(
        "watchdog",
        LoopWatchdog(
            velocity_limits=velocity_limits(systems["model_plant"], s),
            num_terms=len(s.levels) + 1,
            error_rows=rows,
            limited_time=sup.limited_time,
            velocity_fraction=sup.velocity_fraction,
            error_bound=sup.error_bound,
            time_step=s.time_step,
        ),
    )
    systems["watchdog"] = watchdog
    builder.Connect(state, watchdog.GetInputPort("state_estimated"))
    builder.Connect(
        limiter.GetOutputPort("limiting_estimated"), watchdog.GetInputPort("limiting_estimated")
    )
    builder.Connect(
        supervisor.GetOutputPort("task_weight_commanded"),
        watchdog.GetInputPort("task_weight_commanded"),
    )
    builder.Connect(level.GetOutputPort("task_error"), watchdog.GetInputPort("task_error"))
    builder.Connect(
        watchdog.GetOutputPort("loop_fault_estimated"),
        supervisor.GetInputPort("loop_fault_estimated"),
    )


def singular_start(s: Scenario, systems: dict) -> dict:
    """The supervisor's start: toward q_d in joint space when a task level is singular at
    q_initial (relative σ below `hierarchy.singular_start`), else nothing (see SafetySupervisor)."""
    sigma = min(systems["hierarchy"].reference_sigma)
    if s.hierarchy.singular_start <= 0.0 or sigma >= s.hierarchy.singular_start:
        return {}
    return {"start_toward": s.nullspace.q_desired, "start_sigma": sigma}


def add_supervisor(builder, state: OutputPort, s: Scenario, systems: dict, effort, limiter):
    """The §5.4 SafetySupervisor ("supervisor"): it weights the limiter's task terms and adds
    its fallback impedance to the never-shed base ("base_sum" = compensation + fallback), whose
    output port is returned. It reads the measured `state`; the joint limits it knows are the
    controller model's."""
    n = len(effort)
    model = systems["model_plant"]
    sup = s.safety
    supervisor = builder.AddNamedSystem(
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
    systems["supervisor"] = supervisor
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
        add_watchdog(builder, state, s, systems, limiter, supervisor)
    base = builder.AddNamedSystem("base_sum", Adder(2, n))
    systems["base_sum"] = base
    builder.Connect(
        systems["gravity_coriolis"].GetOutputPort("generalized_force_commanded"),
        base.get_input_port(0),
    )
    builder.Connect(supervisor.GetOutputPort("generalized_force_commanded"), base.get_input_port(1))
    return base.get_output_port()


def null_space_limits(plant: MultibodyPlant, s: Scenario):
    """The joint-limit potential of the null space (layer 1 of systems/joint_limits.py) as the
    `joint_limits` argument of NullSpaceImpedance, or None when `limits` turn it off."""
    lim = s.limits
    if not (lim.enabled and lim.joint_margin > 0.0):
        return None
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    return (lower, upper, lim.joint_margin, lim.joint_stiffness, lim.joint_damping)


def add_joint_guard(builder, plant, s: Scenario, systems: dict, effort, base):
    """The JointLimitGuard ("joint_guard", layer 2 of systems/joint_limits.py) added to the
    limiter's never-shed `base` ("guarded_base"); returns the output port of the sum, or `base`
    unchanged when `limits.guard_margin` is 0."""
    lim = s.limits
    if lim.guard_margin <= 0.0 or lim.guard_torque <= 0.0:
        return base
    n = plant.num_velocities()
    guard = builder.AddNamedSystem(
        "joint_guard",
        JointLimitGuard(
            lower=plant.GetPositionLowerLimits(),
            upper=plant.GetPositionUpperLimits(),
            margin=lim.guard_margin,
            peak=lim.guard_torque * effort,
        ),
    )
    systems["joint_guard"] = guard
    builder.Connect(systems["dynamics"].GetOutputPort("arm_dynamics"), guard.get_input_port())
    total = builder.AddNamedSystem("guarded_base", Adder(2, n))
    builder.Connect(base, total.get_input_port(0))
    builder.Connect(guard.get_output_port(), total.get_input_port(1))
    return total.get_output_port()


def add_limiter(
    builder: DiagramBuilder,
    plant: MultibodyPlant,
    s: Scenario,
    systems: dict,
    num_levels: int,
    state: OutputPort,
    effort: np.ndarray,
) -> OutputPort:
    """The torque limiter ("limiter") between the controller's terms and the motors; returns
    the command port that `connect_actuation` sends to the plant (`plant`, the simulated robot).

    Its base is the gravity–Coriolis compensation (plus the §5.4 fallback of `add_supervisor`,
    which reads the measured `state`), its shed-able terms the levels and then the null space;
    `effort` is the controller's `effort_limits`.
    Its rate limit refers to the last command sent toward the motors: the plant's net actuation
    when the command reaches it directly, the limiter's own output when a delay line takes it.
    With `limits.enabled: false` the plain sum is the command.
    """
    total = systems["torque_sum"]
    if not s.limits.enabled:
        return total.get_output_port()
    n = plant.num_velocities()
    limiter = builder.AddNamedSystem(
        "limiter",
        TorqueLimiter(
            num_velocities=n,
            num_terms=num_levels + 1,
            effort=effort,
            rate=np.broadcast_to(np.asarray(s.limits.rate, dtype=float) * 1e3, (n,)),
            time_step=s.time_step,
        ),
    )
    systems["limiter"] = limiter
    base = systems["gravity_coriolis"].GetOutputPort("generalized_force_commanded")
    if s.safety.enabled:
        base = add_supervisor(builder, state, s, systems, effort, limiter)
    base = add_joint_guard(builder, systems["model_plant"], s, systems, effort, base)
    builder.Connect(base, limiter.GetInputPort("base_generalized_force_commanded"))
    terms = [systems[f"level_{i + 1}"] for i in range(num_levels)] + [systems["nullspace"]]
    for k, term in enumerate(terms):
        builder.Connect(
            term.GetOutputPort("generalized_force_commanded"),
            limiter.GetInputPort(f"term_{k + 1}_generalized_force_commanded"),
        )
    command = limiter.GetOutputPort("generalized_force_commanded")
    # The rate box is centred on the last command sent. With a delay line that is the limiter's
    # own output, which the line samples in the same update; the plant's actuation would be the
    # command of k ticks before, and a box around a stale torque clips every tick and, fed back
    # through the delay, sustains a limit cycle (TorqueLimiter's docstring).
    sent = command if s.sensing.command_delay_ticks > 0 else plant.get_net_actuation_output_port()
    builder.Connect(sent, limiter.GetInputPort("torque_sent"))
    return command


def sensing_is_ideal(s: Scenario) -> bool:
    """Whether the controller reads the plant's true state (the default sensing)."""
    c = s.sensing
    return c.encoder_resolution == 0 and c.encoder_noise_std == 0 and c.velocity == "true"


def add_sensing(
    builder: DiagramBuilder, plant: MultibodyPlant, s: Scenario, systems: dict
) -> OutputPort:
    """The state the controller reads: the plant's, or the "joint_sensing" measurement.

    With the ideal defaults of `s.sensing` it is the plant's state port. Otherwise a
    `JointSensing` system samples encoders and the velocity estimate once a tick; the
    controller reads that sample when the plant next steps, and the observer, which updates after
    that step, one tick later — so `observer_sample` holds its torque and contact inputs for one
    tick too, and the three refer to the same step.
    """
    if sensing_is_ideal(s):
        return plant.get_state_output_port()
    c = s.sensing
    sensing = builder.AddNamedSystem(
        "joint_sensing",
        JointSensing(
            num_positions=plant.num_positions(),
            resolution=c.encoder_resolution,
            noise_std=c.encoder_noise_std,
            differentiate=c.velocity == "differentiated",
            cutoff_hz=c.velocity_cutoff_hz,
            time_step=s.time_step,
            seed=c.seed,
        ),
    )
    builder.Connect(plant.get_state_output_port(), sensing.GetInputPort("state"))
    systems["joint_sensing"] = sensing
    return sensing.GetOutputPort("state_measured")


def observer_sample(
    builder: DiagramBuilder, s: Scenario, systems: dict, name: str, port: OutputPort
) -> OutputPort:
    """`port` as the observer must read it: held one tick ("name", a ZeroOrderHold) when the
    state it reads is the sampled measurement of `add_sensing`, else unchanged."""
    if sensing_is_ideal(s):
        return port
    hold = builder.AddNamedSystem(name, ZeroOrderHold(s.time_step, port.size()))
    builder.Connect(port, hold.get_input_port())
    systems[name] = hold
    return hold.get_output_port()


def tick_delay(ticks: int, n: int, h: float):
    """A C++ system whose output when the plant steps is its input of `ticks` ticks before.

    Measured on drake 1.51.1: a ZeroOrderHold(h) delays by one tick as the plant's step sees it,
    and DiscreteTimeDelay(h, d) by d + 1 (its buffer holds the current sample too).
    """
    if ticks == 1:
        return ZeroOrderHold(h, n)
    return DiscreteTimeDelay(h, ticks - 1, n)


def connect_actuation(
    builder: DiagramBuilder, plant: MultibodyPlant, s: Scenario, systems: dict, command: OutputPort
) -> None:
    """The torque command to the motors, and the torque the observer integrates.

    The command reaches the plant's actuation input directly, or `sensing.command_delay_ticks`
    k later ("command_delay": `tick_delay`, or a JitteredDelay with `command_jitter_ticks`).

    The observer integrates what a real controller knows: the command it sent for the step just
    taken, k ticks late (the nominal FRI delay is known). That is the plant's net actuation
    whenever the plant applies the command as sent — with no jitter and no effort clamping. With
    jitter, it reads "command_sent", a jitter-free copy of the delay line, so the jitter is a
    disturbance it does not know. (It cannot sample the command itself: in this event order a
    system's update sees the plant's next state, not the one the command was computed from.)
    The delay line samples the command in its update, which with the sampled measurement of
    `add_sensing` sees exactly the controller's inputs of the step; with ideal sensing the force
    integral and r of that sample are one tick older than the state.
    """
    observer = systems.get("observer")
    n = plant.num_velocities()
    c = s.sensing
    k = int(c.command_delay_ticks)
    applied = command
    known = plant.get_net_actuation_output_port()
    if k > 0:
        if c.command_jitter_ticks > 0:
            delay = JitteredDelay(
                size=n,
                delay_ticks=k,
                jitter_ticks=c.command_jitter_ticks,
                time_step=s.time_step,
                seed=c.seed,
            )
            sent = builder.AddNamedSystem("command_sent", tick_delay(k, n, s.time_step))
            builder.Connect(command, sent.get_input_port())
            systems["command_sent"] = sent
            known = sent.get_output_port()
        else:
            delay = tick_delay(k, n, s.time_step)
        systems["command_delay"] = builder.AddNamedSystem("command_delay", delay)
        builder.Connect(command, delay.get_input_port())
        applied = delay.get_output_port()
    if observer is not None:  # a baseline has none
        builder.Connect(
            observer_sample(builder, s, systems, "observer_actuation_hold", known),
            observer.GetInputPort("actuation_measured"),
        )
    builder.Connect(applied, plant.get_actuation_input_port())


def add_joint_friction(
    builder: DiagramBuilder, plant: MultibodyPlant, s: Scenario, systems: dict
) -> None:
    """The simulated robot's Coulomb–Stribeck joint friction ("joint_friction"), when set.

    It drives the plant's applied generalized force input. The viscous part is already in the
    plant as joint damping (scene.add_true_robot).
    """
    f = s.robot_errors.friction
    n = plant.num_velocities()
    _, coulomb, static = friction_arrays(f, n)
    if not np.any(coulomb) and not np.any(static):
        return
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, s.q_initial)
    friction = builder.AddNamedSystem(
        "joint_friction",
        JointFriction(
            num_velocities=n,
            coulomb=coulomb,
            static=static,
            stribeck_velocity=f.stribeck_velocity,
            smoothing_velocity=f.smoothing_velocity,
            time_step=s.time_step,
            inertia=np.diag(plant.CalcMassMatrix(context)),
        ),
    )
    builder.Connect(plant.get_state_output_port(), friction.GetInputPort("state"))
    builder.Connect(
        friction.GetOutputPort("generalized_force"),
        plant.get_applied_generalized_force_input_port(),
    )
    systems["joint_friction"] = friction


def _has_force(tasks) -> bool:
    return any(t.kind == "force" for t in tasks)


@dataclasses.dataclass
class BuiltScenario:
    """A built diagram and handles to its parts."""

    scenario: Scenario  # the resolved copy
    diagram: Diagram
    plant: MultibodyPlant  # the simulated robot
    systems: dict[str, object]  # with the controller's model under "model_plant"
    meshcat: object | None = None  # the Meshcat it draws in, if any


#: The systems that hold commands on their way to the motors (and the observer's copy of them).
COMMAND_LINES = ("command_delay", "command_sent", "observer_actuation_hold")


def start_command_lines(built: BuiltScenario, root_context) -> None:
    """Fill the command delay lines with the controller's first command, in `root_context`
    (the arm already at q_initial, the simulator initialized so that the sensing holds its
    first sample).

    Drake's delay lines start at zero: the plant would get no torque for the first k ticks and
    fall, and the controller's first reaction to that fall is the torque step that the rate
    limit then clips. A robot under its own gravity compensation before the controller starts
    holds itself; so does the simulated one, with the first command the controller sends.
    """
    lines = [built.systems[name] for name in COMMAND_LINES if name in built.systems]
    if not lines:
        return
    delay = built.systems.get("command_delay")
    if delay is not None:  # the command as it enters the delay line
        first = delay.get_input_port(0).Eval(delay.GetMyContextFromRoot(root_context))
    else:
        plant = built.plant
        first = plant.get_actuation_input_port().Eval(plant.GetMyContextFromRoot(root_context))
    for line in lines:
        context = line.GetMyMutableContextFromRoot(root_context)
        size = context.get_discrete_state(0).size()
        context.SetDiscreteState(0, np.tile(first, size // first.size))


def add_pushes(builder: DiagramBuilder, plant: MultibodyPlant, scenario: Scenario) -> PushSource:
    """The scenario's pushes as a PushSource named "pushes", driving the plant's applied spatial
    forces (the scenario is read as given: pass a resolved one)."""
    pushes = builder.AddNamedSystem(
        "pushes",
        PushSource(
            plant=plant,
            pushes=[
                Push(p.body, tuple(p.point), tuple(p.force), p.start, p.end, p.ramp)
                for p in scenario.pushes
            ],
        ),
    )
    builder.Connect(
        pushes.GetOutputPort("spatial_forces"), plant.get_applied_spatial_force_input_port()
    )
    builder.Connect(plant.get_state_output_port(), pushes.GetInputPort("state"))
    return pushes


def add_scenario_scene(builder: DiagramBuilder, s: Scenario):
    """The simulated scene of the resolved scenario `s` — its robot with its robot_errors, tool
    and environment: (plant, scene_graph). Every diagram that must simulate the same robot as
    `build_scenario` (the bench's C++ reference) builds it here."""
    plant, scene_graph, _ = add_scene(
        builder,
        robot=s.robot,
        time_step=s.time_step,
        environment=s.environment,
        tool=s.tool,
        robot_errors=s.robot_errors,
    )
    return plant, scene_graph


def build_scenario(scenario: Scenario, *, meshcat=None) -> BuiltScenario:
    """Scene, pushes and controller of `scenario` in one diagram; every error before simulating.

    With `meshcat` (a Meshcat, or a function that starts one, called only once the scenario
    has passed the checks that need no diagram), the diagram also draws the robot, the contact
    forces and the pushes there; it is `built.meshcat`.
    """
    s = resolved(scenario)
    builder = DiagramBuilder()
    plant, scene_graph = add_scenario_scene(builder, s)
    systems = add_selected_controller(builder, plant, s)
    add_joint_friction(builder, plant, s, systems)
    pushes = add_pushes(builder, plant, s)
    systems["pushes"] = pushes
    systems["scene_graph"] = scene_graph
    if meshcat is not None:
        from drake_prioctl.visualization import add_visualization

        meshcat = meshcat() if callable(meshcat) else meshcat
        systems.update(add_visualization(builder, {**systems, "plant": plant}, meshcat))
    diagram = builder.Build()
    diagram.set_name(s.name or "scenario")
    built = BuiltScenario(s, diagram, plant, systems, meshcat)
    check_initial_contact(built)
    check_force_directions(built)
    return built


def check_initial_contact(built: BuiltScenario) -> None:
    """Raise a ConfigError if an environment body intersects the robot or tool at q_initial."""
    s = built.scenario
    if not s.environment:
        return
    plant, scene_graph = built.plant, built.systems["scene_graph"]
    context = built.diagram.CreateDefaultContext()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), s.q_initial)
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    env = {box.name: i for i, box in enumerate(s.environment)}
    for pair in query.ComputePointPairPenetration():
        names = [
            plant.GetBodyFromFrameId(inspector.GetFrameId(g)).name() for g in (pair.id_A, pair.id_B)
        ]
        inside = [n for n in names if n in env]
        if len(inside) == 1 and pair.depth > 1e-4:
            other = names[1 - names.index(inside[0])]
            i = env[inside[0]]
            raise ConfigError(
                f"environment[{i}]",
                inside[0],
                f"a body clear of the robot at q_initial (it overlaps {other} by "
                f"{pair.depth * 1e3:.1f} mm)",
            )


def check_force_directions(built: BuiltScenario) -> None:
    """Raise a ConfigError if a force target points away from the surface it should press.

    The surface is the environment box nearest to the contact point at q_initial; pressing means
    the tool's force on it points from the tip into the box (f_d · d > 0, d toward the box).
    """
    s = built.scenario
    plant = built.systems["model_plant"]  # the tasks' frames are the model's
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, s.q_initial)
    for k in range(len(s.levels)):
        for j, task in enumerate(built.systems[f"level_{k + 1}"].tasks):
            if task.kind != "force":
                continue
            p = task.frame.CalcPoseInWorld(context) @ task.point
            best = None
            for box in s.environment:
                X = RigidTransform(RollPitchYaw(box.rpy), np.asarray(box.position, dtype=float))
                local = X.inverse() @ p
                half = 0.5 * np.asarray(box.size)
                closest = X @ np.clip(local, -half, half)
                d = closest - p
                if best is None or np.linalg.norm(d) < np.linalg.norm(best[1]):
                    best = (box.name, d)
            field = f"levels[{k}].tasks[{j}].target"
            if best is None:
                raise ConfigError(field, list(task.target), "a surface to press: add a panel")
            name, d = best
            f_d = np.zeros(3)
            f_d[task.rows] = task.target[task.rows]
            if np.linalg.norm(d) > 1e-9 and f_d @ d <= 0:
                direction = d / np.linalg.norm(d)
                raise ConfigError(
                    field,
                    list(task.target),
                    f"a force pointing into {name!r} (from the tip toward it: "
                    f"{np.round(direction, 3).tolist()}); the target is the force the tool "
                    "exerts on the environment",
                )


__all__ = [
    "BuiltScenario",
    "add_baseline",
    "add_pushes",
    "add_controller",
    "add_selected_controller",
    "add_joint_friction",
    "add_sensing",
    "build_scenario",
    "check_force_directions",
    "check_initial_contact",
    "check_reach",
    "make_baseline",
    "connect_actuation",
    "observer_sample",
    "sensing_is_ideal",
    "make_tasks",
]
