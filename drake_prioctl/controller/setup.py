"""What a controller is built from: the scenario's tasks on the model plant, checked, its
limits, and the measured state it reads (shared by PrioritizedController and the baselines)."""

import numpy as np
from pydrake.math import RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder, OutputPort
from pydrake.systems.primitives import Selector, SelectorParams

from drake_prioctl.controller.force_task import ForceTask
from drake_prioctl.controller.tasks import OrientationTask, PositionTask
from drake_prioctl.errors import ConfigError
from drake_prioctl.models import get_robot, make_model_plant
from drake_prioctl.scenarios import Scenario, finite_array


def _reach(plant: MultibodyPlant, context, frame, point: np.ndarray, shoulder_joint):
    """An upper bound of the distance from the shoulder (the origin of joint 2) to `point` of
    `frame` over every configuration: the lengths of the links between, joint origin to joint
    origin (each fixed in its link, whatever the joints do), or None when the point does not
    lie beyond the shoulder."""
    inboard = {}
    for index in plant.GetJointIndices():
        joint = plant.get_joint(index)
        inboard[joint.child_body().index()] = joint
    body, p = frame.body(), frame.CalcPoseInWorld(context) @ point
    reach = 0.0
    while body.index() in inboard:
        joint = inboard[body.index()]
        o_child = joint.frame_on_child().CalcPoseInWorld(context).translation()
        o_parent = joint.frame_on_parent().CalcPoseInWorld(context).translation()
        reach += np.linalg.norm(p - o_child)
        if joint.index() == shoulder_joint.index():
            return reach
        reach += np.linalg.norm(o_child - o_parent)
        if joint.type_name() == "prismatic":
            reach += max(
                abs(joint.position_lower_limits()[0]), abs(joint.position_upper_limits()[0])
            )
        body, p = joint.parent_body(), o_parent
    return None


def check_reach(plant: MultibodyPlant, scenario: Scenario, task, field: str, target=None) -> None:
    """Raise a ConfigError if a position target (`target`, by default the task's) lies beyond
    the arm's reach.

    The point can be no farther from the shoulder (the origin of joint 2) than the lengths of
    the links between (at q = 0 on the LWR and the iiwa, stretched, exactly that far; an arm
    whose q = 0 is folded, as the xArm7's, is measured the same way). The target is checked on
    the controlled axes only.
    """
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.zeros(plant.num_positions()))
    shoulder_joint = plant.GetJointByName(get_robot(scenario.robot).joints[1])
    shoulder = shoulder_joint.frame_on_child().CalcPoseInWorld(context).translation()
    reach = _reach(plant, context, task.frame, task.point, shoulder_joint)
    if reach is None:
        return
    target = task.target if target is None else np.asarray(target, dtype=float)
    distance = np.linalg.norm((target - shoulder)[task.rows])
    if distance > reach:
        raise ConfigError(
            field if target is not task.target else f"{field}.target",
            [float(x) for x in target],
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
            moving = dict(feedforward=cfg.feedforward)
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
                if cfg.waypoints:  # a moving target: the path's first point stands for it
                    target = finite_array(f"{field}.waypoints[0]", cfg.waypoints[0], 3)
                elif cfg.target:
                    target = finite_array(f"{field}.target", cfg.target, 3)
                else:
                    target = probe.frame.CalcPoseInWorld(context) @ probe.point
                task = PositionTask(
                    axes=cfg.axes, point=cfg.point, target=target, **common, **moving
                )
                check_reach(plant, scenario, task, field)
                for k, point in enumerate(cfg.waypoints[1:], start=1):
                    check_reach(plant, scenario, task, f"{field}.waypoints[{k}]", point)
                tasks.append(task)
            else:
                probe = OrientationTask(target=np.eye(3), **common)
                if cfg.target:
                    rpy = finite_array(f"{field}.target", cfg.target, 3)
                    target = RollPitchYaw(rpy).ToRotationMatrix().matrix()
                else:
                    target = probe.frame.CalcPoseInWorld(context).rotation().matrix()
                tasks.append(OrientationTask(target=target, **common, **moving))
        levels.append(tasks)
    return levels


def model_and_tasks(
    s: Scenario, model_plant: MultibodyPlant | None = None
) -> tuple[MultibodyPlant, list[list]]:
    """The controller's model (`model_plant`, or `make_model_plant` of the scenario's robot and
    tool), with q_initial and q_desired checked against its joint limits, and the task objects
    of every level on it."""
    if model_plant is None:
        model_plant = make_model_plant(robot=s.robot, time_step=s.time_step, tool=s.tool)
    check_joint_limits(model_plant, s)
    return model_plant, make_tasks(model_plant, s)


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


def singular_start(s: Scenario, systems: dict) -> dict:
    """The supervisor's start: toward q_d in joint space when a task level is singular at
    q_initial (relative σ below `hierarchy.singular_start`), else nothing (see SafetySupervisor)."""
    sigma = min(systems["hierarchy"].reference_sigma)
    if s.hierarchy.singular_start <= 0.0 or sigma >= s.hierarchy.singular_start:
        return {}
    return {"start_toward": s.nullspace.q_desired, "start_sigma": sigma}


def null_space_limits(plant: MultibodyPlant, s: Scenario):
    """The joint-limit potential of the null space (layer 1 of systems/joint_limits.py) as the
    `joint_limits` argument of NullSpaceImpedance, or None when `limits` turn it off."""
    lim = s.limits
    if not (lim.enabled and lim.joint_margin > 0.0):
        return None
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    return (lower, upper, lim.joint_margin, lim.joint_stiffness, lim.joint_damping)


def has_force(tasks) -> bool:
    return any(t.uses_force for t in tasks)


def state_input(builder: DiagramBuilder, plant: MultibodyPlant) -> OutputPort:
    """The measured state [q; v], from the exported inputs `position_measured` and
    `velocity_estimated` ("state_estimated", a Selector: its output depends on its inputs
    alone, where a Multiplexer's depends on every source of its context and had the whole
    tick computed twice a step)."""
    nq, nv = plant.num_positions(), plant.num_velocities()
    params = SelectorParams()
    inputs = []
    for name, size in (("position_measured", nq), ("velocity_estimated", nv)):
        port = SelectorParams.InputPortParams()
        port.name, port.size = name, size
        inputs.append(port)
    output = SelectorParams.OutputPortParams()
    output.name = "state_estimated"
    selections = []
    for index, size in enumerate((nq, nv)):
        for offset in range(size):
            s = SelectorParams.OutputSelection()
            s.input_port_index, s.input_offset = index, offset
            selections.append(s)
    output.selections = selections
    params.inputs, params.outputs = inputs, [output]
    join = builder.AddNamedSystem("state_estimated", Selector(params))
    builder.ExportInput(join.GetInputPort("position_measured"), "position_measured")
    builder.ExportInput(join.GetInputPort("velocity_estimated"), "velocity_estimated")
    return join.get_output_port()
