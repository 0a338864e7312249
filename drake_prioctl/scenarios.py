"""Scenarios as data (YAML via pydrake's yaml_load_typed) and the builder that wires a diagram.

No ``from __future__ import annotations`` here: yaml_load_typed reads the field types unresolved.
"""

import copy
import dataclasses
import difflib
import math
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder

from drake_prioctl.errors import ConfigError, HierarchyError
from drake_prioctl.models import ROBOTS, get_robot
from drake_prioctl.overrides import apply_overrides, parse_value
from drake_prioctl.scene import (
    SENSOR_JOINT,
    TOOL_TIP_FRAME,
    BoxConfig,
    ToolConfig,
    add_scene,
)
from drake_prioctl.systems.controller import (
    ArmDynamicsSystem,
    GravityCoriolisCompensation,
    NullSpaceImpedance,
    TaskHierarchy,
    TaskLevelController,
)
from drake_prioctl.systems.observer import DISCRETISATIONS, MomentumObserver
from drake_prioctl.systems.pushes import Push, PushSource
from drake_prioctl.systems.sensor import ForceTorqueSensor
from drake_prioctl.tasks import ForceTask, OrientationTask, PositionTask

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
TASK_KINDS = ("position", "orientation", "force")


@dataclasses.dataclass
class TaskConfig:
    """One task of a level.

    Args:
        name: label in logs and metrics; defaults to "<kind>_<frame>".
        kind: "position" (eq 24) or "orientation" (eq 25).
        frame: frame name on the robot, e.g. "flange", "wrist", "lwr_5_link".
        point: point of the frame a position task drives [m].
        axes: world axes of a position task, an ordered subset of "xyz".
        target: position: x_d in world [m]; orientation: roll, pitch, yaw in world [rad].
            Empty: hold the value at the initial configuration.
        kp: stiffness [1/s^2], one value or one per axis; force: K_fp [m/s^2/N].
        kd: damping [1/s], one value or one per axis.
        ki: force only: K_fi [m/s^2/(N s)].
        integral_limit: force only: bound on |K_fi ∫f̃| [m/s^2] (anti-windup).
        contact_threshold: force only: |f_f| above which the tool is in contact [N].

    A force task (eq 23) presses the tool tip: frame "tool_tip", `target` = f_d, the force the
    tool exerts on the environment in world [N] (pressing down is f_z < 0); it needs `tool`.
    """

    name: str = ""
    kind: str = "position"
    frame: str = ""
    point: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    axes: str = "xyz"
    target: list[float] = dataclasses.field(default_factory=list)
    kp: list[float] = dataclasses.field(default_factory=lambda: [400.0])
    kd: list[float] = dataclasses.field(default_factory=lambda: [40.0])
    ki: list[float] = dataclasses.field(default_factory=lambda: [1.0])
    integral_limit: float = 2.0
    contact_threshold: float = 0.2


@dataclasses.dataclass
class SensorConfig:
    """The tool's force/torque sensor.

    Keep each force task's contact_threshold above the noise (about 4 noise_std): the force
    integral runs only in contact, and noise above the threshold would start it during the
    approach.

    Args:
        noise_std: force noise [N] (off by default).
        cutoff_hz: first-order low-pass cutoff [Hz]; 0 for no filter (default).
        seed: noise seed.
    """

    noise_std: float = 0.0
    cutoff_hz: float = 0.0
    seed: int = 0


@dataclasses.dataclass
class LevelConfig:
    """One priority level: its tasks are stacked into one J_i."""

    tasks: list[TaskConfig] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class NullSpaceConfig:
    """The compliant joint impedance of the last level (eq 26).

    Args:
        q_desired: q_d [rad]; empty: the initial configuration.
        stiffness: K_l,p [Nm/rad], one value or one per joint.
        damping: B_l = b I on the null-space velocity v [Nm s/rad].
    """

    q_desired: list[float] = dataclasses.field(default_factory=list)
    stiffness: list[float] = dataclasses.field(default_factory=lambda: [30.0])
    damping: float = 5.0


@dataclasses.dataclass
class ObserverConfig:
    """The momentum observer (eq 21).

    Args:
        gain: K_obs [1/s], the same on every joint.
        compensate: add the observer terms of eqs 23–25 to every task level.
        discretisation: "trapezoidal" (Appendix A) or "momentum_balance".
    """

    gain: float = 100.0
    compensate: bool = True
    discretisation: str = "trapezoidal"


@dataclasses.dataclass
class HierarchyConfig:
    """How eqs 6–15 are computed.

    Args:
        method: "ott" (analytic Z, continuous) or "svd".
        damping: damped-least-squares λ near singularities (Remark 4); 0 for exact.
    """

    method: str = "ott"
    damping: float = 0.0


@dataclasses.dataclass
class PushConfig:
    """A human push on the robot body (see systems.pushes.Push)."""

    body: str = ""
    point: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    force: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    start: float = 0.0
    end: float = 0.0
    ramp: float = 0.2


@dataclasses.dataclass
class Scenario:
    """A whole experiment: robot, tasks in priority order, null space, observer, pushes.

    Args:
        name: short name, e.g. "case3".
        description: one line for listings.
        robot: "lwr4plus" or "iiwa14".
        q_initial: initial configuration [rad]; empty: the paper's q_d.
        duration: simulated time [s].
        time_step: plant and controller period [s].
        levels: task levels, highest priority first; the null space is the last level.
        environment: boxes welded to the world (a table; a compliant panel for force control).
        tool: the tool with its force/torque sensor (needed by force tasks).
        sensor: noise and filtering of the sensor.
        robot_variants: how this scenario maps to other robots, by robot name: field paths
            (as for `--set`) with YAML values — frames, pushed bodies, targets, the panel. The
            scenario says it; nothing is guessed. See `for_robot`.
    """

    name: str = ""
    description: str = ""
    robot: str = "lwr4plus"
    q_initial: list[float] = dataclasses.field(default_factory=list)
    duration: float = 10.0
    time_step: float = 0.001
    levels: list[LevelConfig] = dataclasses.field(default_factory=list)
    nullspace: NullSpaceConfig = dataclasses.field(default_factory=NullSpaceConfig)
    observer: ObserverConfig = dataclasses.field(default_factory=ObserverConfig)
    hierarchy: HierarchyConfig = dataclasses.field(default_factory=HierarchyConfig)
    pushes: list[PushConfig] = dataclasses.field(default_factory=list)
    environment: list[BoxConfig] = dataclasses.field(default_factory=list)
    tool: ToolConfig = dataclasses.field(default_factory=ToolConfig)
    sensor: SensorConfig = dataclasses.field(default_factory=SensorConfig)
    robot_variants: dict[str, dict[str, str]] = dataclasses.field(default_factory=dict)


PAPER_Q = [0.0, math.pi / 6, 0.0, -math.pi / 2, 0.0, math.pi / 3, 0.0]


def scenario_names() -> list[str]:
    """The scenarios shipped with the package."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A shipped scenario by name ("case3") or a scenario YAML file by path.

    Unknown keys, wrong types and malformed YAML raise ConfigError naming the file.
    """
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_DIR / f"{name_or_path}.yaml"
        if not path.exists():
            close = difflib.get_close_matches(str(name_or_path), scenario_names(), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(
                "scenario", name_or_path, f"one of {scenario_names()} or a .yaml file{hint}"
            )
    if not path.is_file():
        raise ConfigError("scenario", str(name_or_path), "an existing .yaml file")
    try:
        scenario = yaml_load_typed(schema=Scenario, filename=str(path))
    except Exception as e:  # yaml_load_typed raises RuntimeError / YAML parser errors
        raise ConfigError(f"scenario file {path}", "its content", f"a valid Scenario: {e}") from e
    if not scenario.name:
        scenario.name = path.stem
    return scenario


def for_robot(scenario: Scenario, robot: str | None) -> Scenario:
    """The scenario mapped to `robot` by its `robot_variants` (a copy; None: unchanged)."""
    if robot is None or robot == scenario.robot:
        return scenario
    get_robot(robot)
    if robot not in scenario.robot_variants:
        mapped = [scenario.robot, *sorted(scenario.robot_variants)]
        raise ConfigError(
            "--robot", robot, f"a robot this scenario maps: one of {mapped} (robot_variants)"
        )
    assignments = [("robot", robot)] + [
        (path, parse_value(text, path)) for path, text in scenario.robot_variants[robot].items()
    ]
    return apply_overrides(scenario, assignments)


def _finite(field: str, value, k: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if (k is not None and arr.shape != (k,)) or not np.all(np.isfinite(arr)):
        expected = f"{k} finite numbers" if k is not None else "finite numbers"
        raise ConfigError(field, list(value), expected)
    return arr


def resolved(scenario: Scenario) -> Scenario:
    """A validated copy of `scenario` with q_initial and q_desired filled in.

    Everything that can be checked without a plant is checked here; frames, bodies and ranks are
    checked by `build_scenario` before any simulation.
    """
    s = copy.deepcopy(scenario)
    n = len(get_robot(s.robot).joints)
    s.q_initial = list(_finite("q_initial", s.q_initial or PAPER_Q, n))
    s.nullspace.q_desired = list(
        _finite("nullspace.q_desired", s.nullspace.q_desired or s.q_initial, n)
    )
    if not (np.isfinite(s.duration) and s.duration > 0):
        raise ConfigError("duration", s.duration, "a positive time [s]")
    if not (np.isfinite(s.time_step) and 0 < s.time_step <= 0.01):
        raise ConfigError("time_step", s.time_step, "a period in (0, 0.01] s")
    if not s.levels:
        raise ConfigError("levels", s.levels, "at least one task level")
    dims = []
    for i, level in enumerate(s.levels):
        if not level.tasks:
            raise ConfigError(f"levels[{i}].tasks", level.tasks, "at least one task")
        dim = 0
        for j, task in enumerate(level.tasks):
            field = f"levels[{i}].tasks[{j}]"
            if task.kind not in TASK_KINDS:
                raise ConfigError(f"{field}.kind", task.kind, f"one of {TASK_KINDS}")
            if not task.frame:
                raise ConfigError(f"{field}.frame", task.frame, "a frame name")
            if not task.name:
                task.name = f"{task.kind}_{task.frame}"
            dim += 3 if task.kind == "orientation" else len(task.axes)
            if task.kind == "force":
                if not s.tool.enabled:
                    raise ConfigError(
                        f"{field}.kind",
                        "force",
                        "a force/torque sensor: set tool.enabled: true (the tool carries it)",
                    )
                if task.frame != TOOL_TIP_FRAME:
                    raise ConfigError(
                        f"{field}.frame", task.frame, f'"{TOOL_TIP_FRAME}", where f_f is measured'
                    )
                if len(task.target) != 3:
                    raise ConfigError(f"{field}.target", task.target, "f_d: 3 numbers [N]")
        _check_axis_conflicts(level, f"levels[{i}]")
        dims.append(dim)
    if sum(dims) >= n:
        raise ConfigError(
            "levels",
            f"task dimensions {dims} (total {sum(dims)})",
            f"at most {n - 1} in total on a {n}-joint robot, so that a null space is left",
        )
    if s.observer.discretisation not in DISCRETISATIONS:
        raise ConfigError(
            "observer.discretisation", s.observer.discretisation, f"one of {DISCRETISATIONS}"
        )
    if s.hierarchy.method not in ("ott", "svd"):
        raise ConfigError("hierarchy.method", s.hierarchy.method, '"ott" or "svd"')
    if not (np.isfinite(s.hierarchy.damping) and s.hierarchy.damping >= 0):
        raise ConfigError("hierarchy.damping", s.hierarchy.damping, "a number >= 0")
    return s


def _check_axis_conflicts(level: LevelConfig, field: str) -> None:
    """A world axis of one point may be under force or position control in a level, not both."""
    seen: dict[tuple, tuple[str, int]] = {}
    for j, task in enumerate(level.tasks):
        if task.kind == "orientation":
            continue
        for axis in task.axes:
            key = (task.frame, tuple(np.round(task.point, 9)), axis)
            if key in seen and seen[key][0] != task.kind:
                other_kind, other = seen[key]
                raise ConfigError(
                    f"{field}.tasks[{j}].axes",
                    task.axes,
                    f"axes not already under {other_kind} control of the same point in "
                    f"{field}.tasks[{other}] (axis {axis!r})",
                )
            seen.setdefault(key, (task.kind, j))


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
                        target=_finite(f"{field}.target", cfg.target, 3),
                        ki=cfg.ki,
                        integral_limit=cfg.integral_limit,
                        contact_threshold=cfg.contact_threshold,
                        **common,
                    )
                )
            elif cfg.kind == "position":
                probe = PositionTask(axes=cfg.axes, point=cfg.point, **common)
                if cfg.target:
                    target = _finite(f"{field}.target", cfg.target, 3)
                else:
                    target = probe.frame.CalcPoseInWorld(context) @ probe.point
                task = PositionTask(axes=cfg.axes, point=cfg.point, target=target, **common)
                check_reach(plant, scenario, task, field)
                tasks.append(task)
            else:
                probe = OrientationTask(target=np.eye(3), **common)
                if cfg.target:
                    rpy = _finite(f"{field}.target", cfg.target, 3)
                    target = RollPitchYaw(rpy).ToRotationMatrix().matrix()
                else:
                    target = probe.frame.CalcPoseInWorld(context).rotation().matrix()
                tasks.append(OrientationTask(target=target, **common))
        levels.append(tasks)
    return levels


def add_controller(
    builder: DiagramBuilder, plant: MultibodyPlant, scenario: Scenario
) -> dict[str, object]:
    """Wire the whole controller–observer of `scenario` to `plant` (finalized, in `builder`).

    Systems are added by name: "dynamics", "hierarchy", "level_1" … "level_{l-1}", "nullspace",
    "gravity_coriolis", "observer", "torque_sum"; the sum drives the plant's actuation input and
    the observer reads the plant's net actuation. Returns the systems by name.
    """
    s = resolved(scenario)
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
        )
    except HierarchyError as e:
        q = [round(float(x), 4) for x in s.q_initial]
        raise HierarchyError(f"at q_initial = {q}: {e} (scenario field hierarchy.damping)") from e
    n = plant.num_velocities()
    systems: dict[str, object] = {}
    needs_M_dot = s.observer.discretisation == "trapezoidal" or len(levels) >= 2
    dynamics = builder.AddNamedSystem(
        "dynamics", ArmDynamicsSystem(plant=plant, with_M_dot=needs_M_dot)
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
    builder.Connect(plant.get_state_output_port(), dynamics.GetInputPort("state_estimated"))
    force_levels = [systems[f"level_{i + 1}"] for i, t in enumerate(levels) if _has_force(t)]
    if plant.HasJointNamed(SENSOR_JOINT):
        sensor = builder.AddNamedSystem(
            "ft_sensor",
            ForceTorqueSensor(
                plant=plant,
                joint=SENSOR_JOINT,
                tip_frame=TOOL_TIP_FRAME,
                time_step=s.time_step,
                noise_std=s.sensor.noise_std,
                cutoff_hz=s.sensor.cutoff_hz,
                seed=s.sensor.seed,
            ),
        )
        systems["ft_sensor"] = sensor
        builder.Connect(plant.get_state_output_port(), sensor.GetInputPort("state"))
        builder.Connect(
            plant.get_reaction_forces_output_port(), sensor.GetInputPort("reaction_forces")
        )
        # The intentional contact is measured and excluded from the residual (eq 21).
        builder.Connect(
            sensor.GetOutputPort("contact_generalized_force_measured"),
            observer.GetInputPort("contact_generalized_force_measured"),
        )
        for level in force_levels:
            builder.Connect(
                sensor.GetOutputPort("force_measured"), level.GetInputPort("force_measured")
            )
    elif force_levels:
        raise ConfigError("tool.enabled", False, "a tool with its sensor for the force tasks")
    builder.Connect(
        plant.get_net_actuation_output_port(), observer.GetInputPort("actuation_measured")
    )
    builder.Connect(total.get_output_port(), plant.get_actuation_input_port())
    return systems


def _has_force(tasks) -> bool:
    return any(t.kind == "force" for t in tasks)


@dataclasses.dataclass
class BuiltScenario:
    """A built diagram and handles to its parts."""

    scenario: Scenario  # the resolved copy
    diagram: Diagram
    plant: MultibodyPlant
    systems: dict[str, object]


def build_scenario(scenario: Scenario, *, meshcat=None) -> BuiltScenario:
    """Scene, pushes and controller of `scenario` in one diagram; every error before simulating.

    With `meshcat`, the diagram also draws the robot, the contact forces and the pushes there.
    """
    s = resolved(scenario)
    builder = DiagramBuilder()
    plant, scene_graph, _ = add_scene(
        builder, robot=s.robot, time_step=s.time_step, environment=s.environment, tool=s.tool
    )
    systems = add_controller(builder, plant, s)
    pushes = builder.AddNamedSystem(
        "pushes",
        PushSource(
            plant=plant,
            pushes=[
                Push(p.body, tuple(p.point), tuple(p.force), p.start, p.end, p.ramp)
                for p in s.pushes
            ],
        ),
    )
    builder.Connect(
        pushes.GetOutputPort("spatial_forces"), plant.get_applied_spatial_force_input_port()
    )
    builder.Connect(plant.get_state_output_port(), pushes.GetInputPort("state"))
    systems["pushes"] = pushes
    systems["scene_graph"] = scene_graph
    if meshcat is not None:
        from drake_prioctl.visualization import add_visualization

        systems.update(add_visualization(builder, {**systems, "plant": plant}, meshcat))
    diagram = builder.Build()
    diagram.set_name(s.name or "scenario")
    built = BuiltScenario(s, diagram, plant, systems)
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
    plant = built.plant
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
    "ROBOTS",
    "BoxConfig",
    "BuiltScenario",
    "HierarchyConfig",
    "LevelConfig",
    "NullSpaceConfig",
    "ObserverConfig",
    "PushConfig",
    "Scenario",
    "TaskConfig",
    "add_controller",
    "build_scenario",
    "for_robot",
    "load_scenario",
    "resolved",
    "scenario_names",
]
