"""Scenarios as data (YAML via pydrake's yaml_load_typed), loaded and validated; no wiring.

The diagram is built from a scenario by `drake_prioctl.builder`.

No ``from __future__ import annotations`` here: yaml_load_typed reads the field types unresolved.
"""

import copy
import dataclasses
import difflib
import math
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from drake_prioctl.errors import ConfigError
from drake_prioctl.models import ROBOTS, TOOL_TIP_FRAME, ToolConfig, get_robot
from drake_prioctl.robots.description import beside
from drake_prioctl.scenario_checks import (
    check_axis_conflicts,
    check_contact_estimation,
    check_magnitudes,
    check_safety,
    check_sensing,
    check_task_names,
    check_waypoints,
    finite_array,
)
from drake_prioctl.scenario_world import (
    BoxConfig,
    JointFrictionConfig,
    LinkErrorConfig,
    PayloadConfig,
    PushConfig,
    RobotErrorsConfig,
    SensingConfig,
    SensorConfig,
    validate_robot_errors,
)
from drake_prioctl.schema_check import check_yaml

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
TASK_KINDS = ("position", "orientation", "force")
DISCRETISATIONS = ("trapezoidal", "momentum_balance")
#: What the `controller:` field accepts: the paper's controller and the baselines.
CONTROLLERS = ("prioritized", "osc", "osc_strict", "impedance", "joint_pd_id")
#: Sane bounds, stated in the errors that refuse a value beyond them.
MAX_DURATION = 600.0  # [s]
MIN_TIME_STEP = 1e-4  # [s]
MAX_TIME_STEP = 0.01  # [s]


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
        kd_contact: force only: K_fd in contact [1/s]; empty: kd (see ForceTask).
        integral_band: force only: the integral runs only while |f̃| ≤ this [N]; 0: always.
        waypoints: position only: a moving target, points of x_d in world [m] (each 3
            numbers) at `waypoint_times` [s], joined by a cubic spline with continuous
            acceleration that starts and ends at rest; before the first time x_d is the first
            point, after the last the last one. Empty: the fixed `target`.
        waypoint_times: increasing times of the waypoints [s], as many as `waypoints`.
        feedforward: use the reference's ẋ_d and ẍ_d (eq 24); false: regulate to x_d only.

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
    kd_contact: list[float] = dataclasses.field(default_factory=list)
    integral_band: float = 0.0
    waypoints: list[list[float]] = dataclasses.field(default_factory=list)
    waypoint_times: list[float] = dataclasses.field(default_factory=list)
    feedforward: bool = True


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
        contact_cutoff_hz: low-pass filter [Hz] on the measured J_fᵀ f_f the observer excludes,
            so F/T noise does not enter r unfiltered even when the force loop reads the sensor
            unfiltered; 0 for none.
        tare_duration: average r over the second half of the first tare_duration seconds (the
            robot at rest) and
            report r minus that offset as the contact estimate ("residual_tare"); the controller
            still compensates the raw r. 0: no tare.
    """

    gain: float = 100.0
    compensate: bool = True
    discretisation: str = "trapezoidal"
    contact_cutoff_hz: float = 0.0
    tare_duration: float = 0.0


@dataclasses.dataclass
class HierarchyConfig:
    """How eqs 6–15 are computed.

    Args:
        method: "ott" (analytic Z, continuous) or "svd".
        damping: damped-least-squares λ near singularities (Remark 4); 0 for exact.
        singular_start: relative σ of a level's direction below which it leaves the task
            smoothly (singularity handling, on by default; 0 turns it off).
        singular_end: relative σ below which the direction is wholly out of the task.
        singular_damping: b_s [1/s], the damping that takes over those directions.
    """

    method: str = "ott"
    damping: float = 0.0
    singular_start: float = 0.05
    singular_end: float = 0.01
    singular_damping: float = 20.0


@dataclasses.dataclass
class LimitsConfig:
    """The torque limiter between the controller and the robot (safety layer).

    When the demand exceeds a limit, the null-space term is shed first, then the lowest task
    level, and level 1 last; per-joint clipping is only the final guard.

    Args:
        enabled: limit the torque (on by default).
        effort: |τ| limit per joint [Nm], one value or one per joint; empty: the model's effort
            limits.
        rate: |dτ/dt| limit [Nm/ms], one value or one per joint; it starts from the first
            tick's command. 0: no rate limit.
        task_velocity: bound on the speed (kp/kd)·e that a position task commands
            [m/s, rad/s]: a far target is approached at this speed at most; 0: unbounded. Below
            a relative σ of 5 × hierarchy.singular_start this bound shrinks with the level's σ,
            to a fifth of it at most, so a singularity is approached slowly.
        task_acceleration: bound on |ẍ_c| of each position task [m/s²]; 0: unbounded.
        task_angular_velocity, task_angular_acceleration: the same two bounds for orientation
            tasks, on the rate of ε (≈ half the angle) [rad/s, rad/s²].
        term_bound: scale each task level's torque, and the null space's, as a whole to an
            equal share of what gravity and Coriolis leave of the effort limits, so that the
            demand stays within them (a scaled term stays in the range of J̄_iᵀ: priority kept).
        joint_margin: within this angle of a position limit [rad] a repulsive potential acts in
            the null space (systems/joint_limits.py, layer 1); 0 turns it off.
        joint_stiffness: its spring [Nm/rad]: the torque at the limit is joint_stiffness ·
            joint_margin.
        joint_damping: its damper at the limit [Nm s/rad].
        guard_margin: within this angle of a limit [rad] the joint-limit guard acts above every
            task (layer 2), so that a joint the tasks drive toward its limit stops before the
            plant's joint-limit constraint engages; 0 turns it off.
        guard_torque: the guard's torque at the limit, as a fraction of the joint's effort limit.
        velocity: the joint velocity limits [rad/s] the loop watchdog holds the arm to, one
            value or one per joint; empty: the model's (the SDF's <velocity>).
    """

    enabled: bool = True
    effort: list[float] = dataclasses.field(default_factory=list)
    rate: list[float] = dataclasses.field(default_factory=lambda: [1.0])
    task_velocity: float = 0.5
    task_acceleration: float = 5.0
    task_angular_velocity: float = 4.0
    task_angular_acceleration: float = 20.0
    term_bound: bool = True
    joint_margin: float = 0.35
    joint_stiffness: float = 100.0
    joint_damping: float = 10.0
    guard_margin: float = 0.25
    guard_torque: float = 1.0
    velocity: list[float] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class SafetyConfig:
    """The fallback of §5.4: compliant joint impedance when the observer sees a large torque.

    Args:
        enabled: supervise (on by default; needs `limits.enabled`).
        engage: switch to the fallback when any |r_j| passes this fraction of its torque limit.
        release: the tasks resume once every |r_j| has stayed below this fraction ...
        dwell: ... for this long [s].
        blend: duration of the smooth hand-over, both ways [s].
        stiffness: K of the fallback's joint impedance [Nm/rad], one value or one per joint.
        damping: B of the fallback [Nm s/rad].
        watch_loop: also hand over, for good, when the loop itself goes wrong without a large
            residual (systems/watchdog.py): on by default.
        limited_time: ... when the torque limiter has been active for this much more time than
            it has been idle [s] (sustained limiting),
        velocity_fraction: ... when a joint passes this fraction of its velocity limit
            (`limits.velocity`),
        error_bound: ... or when level 1's position and orientation error passes this bound
            while the level is held to its target: from the start when it starts within the
            bound, else once it has settled [m, and ε ≈ half the angle].
    """

    enabled: bool = True
    engage: float = 0.25
    release: float = 0.1
    dwell: float = 0.5
    blend: float = 0.05
    stiffness: list[float] = dataclasses.field(default_factory=lambda: [150.0])
    damping: float = 15.0
    watch_loop: bool = True
    limited_time: float = 0.3
    velocity_fraction: float = 1.0
    error_bound: float = 0.01


@dataclasses.dataclass
class ContactEstimationConfig:
    """Where the arm was pushed, from the observer's residual (controller/contact.py).

    Args:
        enabled: add the ContactEstimator (off by default: nothing else changes).
        period: its update period [s], a multiple of time_step.
        threshold: ‖r‖∞ that starts a contact [N m]; above the residual's noise.
        release: the contact ends below release × threshold (hysteresis), in (0, 1].
        isolation_threshold: |r_j| above which joint j counts for isolation [N m].
        spacing: candidate points about this far apart on the links' collision shapes [m].
        friction: μ of the friction cone the fitted force stays in (a hand on a link's cover).
        fit_tolerance: relative fit residual above which the links beyond are tried too.
        ambiguity_tolerance: candidates within this relative residual of the best fit are
            reported as fitting about as well.
        max_force: the largest force a fit may give [N] (a push by hand).
    """

    enabled: bool = False
    period: float = 0.01
    threshold: float = 1.0
    release: float = 0.5
    isolation_threshold: float = 0.005
    spacing: float = 0.01
    friction: float = 1.0
    fit_tolerance: float = 0.05
    ambiguity_tolerance: float = 0.02
    max_force: float = 200.0


@dataclasses.dataclass
class Scenario:
    """A whole experiment: robot, tasks in priority order, null space, observer, pushes.

    Args:
        name: short name, e.g. "case3".
        description: one line for listings.
        robot: a shipped robot ("lwr4plus", "panda", ...), a description .yaml or a .urdf/.sdf.
        q_initial: initial configuration [rad]; empty: the robot's home (LWR: the paper's q_d).
        duration: simulated time [s].
        time_step: plant and controller period [s].
        levels: task levels, highest priority first; the null space is the last level.
        environment: boxes welded to the world (a table; a compliant panel for force control).
        tool: the tool with its force/torque sensor (needed by force tasks).
        sensor: noise and filtering of the sensor.
        robot_variants: how this scenario maps to other robots, by robot name: field paths
            (as for `--set`) with YAML values — frames, pushed bodies, targets, the panel. The
            scenario says it; nothing is guessed. See `for_robot`.
        controller: "prioritized" (this package, the default) or a baseline run on the same
            scene and pushes: "osc", "osc_strict", "impedance", "joint_pd_id" (see
            `drake_prioctl.baselines`; none of them uses the observer).
        robot_errors: how the simulated robot differs from the controller's nominal model
            (masses, payload, friction, rotor inertia); none by default.
        sensing: encoders, velocity estimate and command delay; ideal by default.
        contact_estimation: the contact link, point and force from r; off by default.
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
    controller: str = "prioritized"
    limits: LimitsConfig = dataclasses.field(default_factory=LimitsConfig)
    safety: SafetyConfig = dataclasses.field(default_factory=SafetyConfig)
    robot_errors: RobotErrorsConfig = dataclasses.field(default_factory=RobotErrorsConfig)
    sensing: SensingConfig = dataclasses.field(default_factory=SensingConfig)
    contact_estimation: ContactEstimationConfig = dataclasses.field(
        default_factory=ContactEstimationConfig
    )


PAPER_Q = [0.0, math.pi / 6, 0.0, -math.pi / 2, 0.0, math.pi / 3, 0.0]


def scenario_names() -> list[str]:
    """The scenarios shipped with the package."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A shipped scenario by name ("case3") or a scenario YAML file by path.

    Malformed YAML, duplicate keys, unknown keys, nulls and wrong types raise a ConfigError
    naming the file, the line and the field's full path (see `schema_check`).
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
        text = path.read_text()
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"scenario file {path}",
            f"bytes that are not UTF-8 text (at byte {e.start})",
            "a YAML text file",
        ) from e
    check_yaml(text, Scenario, source=str(path))
    try:
        scenario = yaml_load_typed(schema=Scenario, filename=str(path))
    except Exception as e:  # what check_yaml does not catch: yaml_load_typed's own message
        raise ConfigError(f"scenario file {path}", "its content", f"a valid Scenario: {e}") from e
    if not scenario.name:
        scenario.name = path.stem
    scenario.robot = beside(scenario.robot, path.parent)
    return scenario


def resolved(scenario: Scenario) -> Scenario:
    """A validated copy of `scenario` with q_initial and q_desired filled in.

    Everything that can be checked without a plant is checked here; frames, bodies and ranks are
    checked by `build_scenario` before any simulation.
    """
    s = copy.deepcopy(scenario)
    robot = get_robot(s.robot)
    n = len(robot.joints)
    s.q_initial = list(finite_array("q_initial", s.q_initial or robot.home, n))
    s.nullspace.q_desired = list(
        finite_array("nullspace.q_desired", s.nullspace.q_desired or s.q_initial, n)
    )
    if not (np.isfinite(s.duration) and 0 < s.duration <= MAX_DURATION):
        raise ConfigError(
            "duration",
            s.duration,
            f"a time in (0, {MAX_DURATION:g}] s (the controller runs near real time, so a longer "
            "run would not finish in a working session)",
        )
    if not (np.isfinite(s.time_step) and MIN_TIME_STEP <= s.time_step <= MAX_TIME_STEP):
        raise ConfigError(
            "time_step",
            s.time_step,
            f"a period in [{MIN_TIME_STEP:g}, {MAX_TIME_STEP:g}] s (each step costs a controller "
            "tick of about 0.4 ms; the paper's controller runs at 1 ms)",
        )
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
            check_waypoints(task, field)
        check_axis_conflicts(level, f"levels[{i}]")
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
    if s.controller not in CONTROLLERS:
        close = difflib.get_close_matches(str(s.controller), CONTROLLERS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError("controller", s.controller, f"one of {list(CONTROLLERS)}{hint}")
    if s.hierarchy.method not in ("ott", "svd"):
        raise ConfigError("hierarchy.method", s.hierarchy.method, '"ott" or "svd"')
    if not (np.isfinite(s.hierarchy.damping) and s.hierarchy.damping >= 0):
        raise ConfigError("hierarchy.damping", s.hierarchy.damping, "a number >= 0")
    check_task_names(s)
    check_magnitudes(s)
    check_safety(s, n)
    validate_robot_errors(s.robot_errors, robot.links, n)
    check_sensing(s)
    check_contact_estimation(s)
    return s


__all__ = [
    "PAPER_Q",
    "ROBOTS",
    "BoxConfig",
    "HierarchyConfig",
    "JointFrictionConfig",
    "LevelConfig",
    "LimitsConfig",
    "LinkErrorConfig",
    "NullSpaceConfig",
    "ObserverConfig",
    "PayloadConfig",
    "PushConfig",
    "SafetyConfig",
    "RobotErrorsConfig",
    "Scenario",
    "SensingConfig",
    "SensorConfig",
    "TaskConfig",
    "ToolConfig",
    "load_scenario",
    "resolved",
    "scenario_names",
]
