"""The checks of a scenario's fields that `scenarios.resolved` runs: names, magnitudes, the
safety layer, the sensing chain, waypoints and axis conflicts (one ConfigError each)."""

import numpy as np

from drake_prioctl.errors import ConfigError
from drake_prioctl.scenario_world import VELOCITY_SOURCES

MAX_PUSH_FORCE = 1000.0  # [N]


def finite_array(field: str, value, k: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if (k is not None and arr.shape != (k,)) or not np.all(np.isfinite(arr)):
        expected = f"{k} finite numbers" if k is not None else "finite numbers"
        raise ConfigError(field, list(value), expected)
    return arr


def check_task_names(s) -> None:
    """Task names label the logs and metrics: each must be unique across all levels."""
    first: dict[str, str] = {}
    for i, level in enumerate(s.levels):
        for j, task in enumerate(level.tasks):
            field = f"levels[{i}].tasks[{j}].name"
            if task.name in first:
                used = first[task.name]
                raise ConfigError(field, task.name, f"a name no other task has (already {used})")
            first[task.name] = field


def check_magnitudes(s) -> None:
    """Refuse pushes beyond what a person produces.

    Gains have no fixed bound here: what the sampled loop can take depends on its period,
    delay, velocity estimate and observer, and the pre-flight check (`drake_prioctl.check`)
    computes it for each loop before a run.
    """
    for k, push in enumerate(s.pushes):
        force = np.asarray(push.force, dtype=float)
        if force.shape == (3,) and not np.linalg.norm(force) <= MAX_PUSH_FORCE:
            raise ConfigError(
                f"pushes[{k}].force",
                list(push.force),
                f"a force of at most {MAX_PUSH_FORCE:g} N in magnitude (a person's push)",
            )


def check_safety(s, n: int) -> None:
    """The singularity thresholds, the limits and the supervisor's thresholds."""
    h = s.hierarchy
    if h.singular_start != 0.0 and not 0.0 < h.singular_end < h.singular_start <= 1.0:
        raise ConfigError(
            "hierarchy.singular_end",
            [h.singular_start, h.singular_end],
            "0 < singular_end < singular_start <= 1 (or singular_start: 0 to turn it off)",
        )
    if not (np.isfinite(h.singular_damping) and h.singular_damping >= 0):
        raise ConfigError("hierarchy.singular_damping", h.singular_damping, "a number >= 0 [1/s]")
    lim = s.limits
    for name in ("effort", "rate"):
        value = getattr(lim, name)
        arr = np.asarray(value, dtype=float)
        ok = arr.size in ((0, 1, n) if name == "effort" else (1, n))
        if (
            not ok
            or not np.all(np.isfinite(arr))
            or np.any(arr < 0)
            or (name == "effort" and np.any(arr == 0))
        ):
            what = "positive" if name == "effort" else "non-negative"
            raise ConfigError(f"limits.{name}", value, f"one or {n} {what} numbers")
    for name in (
        "task_velocity",
        "task_acceleration",
        "task_angular_velocity",
        "task_angular_acceleration",
        "joint_margin",
        "joint_stiffness",
        "joint_damping",
        "guard_margin",
        "guard_torque",
    ):
        value = getattr(lim, name)
        if not (np.isfinite(value) and value >= 0):
            raise ConfigError(f"limits.{name}", value, "a number >= 0")
    sup = s.safety
    if not (np.isfinite(sup.engage) and 0 < sup.engage):
        raise ConfigError("safety.engage", sup.engage, "a positive fraction of the torque limits")
    if not (np.isfinite(sup.release) and 0 < sup.release < sup.engage):
        raise ConfigError("safety.release", sup.release, f"in (0, safety.engage = {sup.engage})")
    for name in ("dwell", "blend", "damping"):
        value = getattr(sup, name)
        if not (np.isfinite(value) and value >= 0):
            raise ConfigError(f"safety.{name}", value, "a number >= 0")
    K = np.asarray(sup.stiffness, dtype=float)
    if K.size not in (1, n) or not np.all(np.isfinite(K)) or np.any(K < 0):
        raise ConfigError("safety.stiffness", sup.stiffness, f"one or {n} numbers >= 0 [Nm/rad]")
    for name, unit in (("limited_time", "[s]"), ("velocity_fraction", ""), ("error_bound", "")):
        value = getattr(sup, name)
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"safety.{name}", value, f"a positive number {unit}".rstrip())
    v = np.asarray(lim.velocity, dtype=float)
    if v.size not in (0, 1, n) or not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ConfigError("limits.velocity", lim.velocity, f"one or {n} positive numbers [rad/s]")


def check_sensing(s) -> None:
    """The sensing section, the sensor bias and the observer's contact filter."""
    c = s.sensing
    if c.velocity not in VELOCITY_SOURCES:
        raise ConfigError("sensing.velocity", c.velocity, f"one of {VELOCITY_SOURCES}")
    for key in ("encoder_resolution", "encoder_noise_std", "velocity_cutoff_hz"):
        value = getattr(c, key)
        if not (np.isfinite(value) and value >= 0):
            raise ConfigError(f"sensing.{key}", value, "a number >= 0")
    for key in ("command_delay_ticks", "command_jitter_ticks"):
        if getattr(c, key) < 0:
            raise ConfigError(f"sensing.{key}", getattr(c, key), "a whole number of ticks >= 0")
    if c.command_jitter_ticks > 0 and c.command_delay_ticks < 1:
        raise ConfigError(
            "sensing.command_delay_ticks", c.command_delay_ticks, "at least 1 when jitter is set"
        )
    finite_array("sensor.bias", s.sensor.bias, 3)
    if not (np.isfinite(s.observer.tare_duration) and 0 <= s.observer.tare_duration < s.duration):
        raise ConfigError(
            "observer.tare_duration", s.observer.tare_duration, f"a time in [0, {s.duration}) s"
        )
    if not (np.isfinite(s.observer.contact_cutoff_hz) and s.observer.contact_cutoff_hz >= 0):
        raise ConfigError("observer.contact_cutoff_hz", s.observer.contact_cutoff_hz, ">= 0 [Hz]")


def check_waypoints(task, field: str) -> None:
    """A moving target: a position task's points, 3 numbers each, at increasing times."""
    if not task.waypoints and not task.waypoint_times:
        return
    if task.kind != "position":
        raise ConfigError(f"{field}.waypoints", task.kind, "a position task (waypoints move x_d)")
    times = np.asarray(task.waypoint_times, dtype=float)
    if len(task.waypoints) < 2 or times.shape != (len(task.waypoints),):
        raise ConfigError(
            f"{field}.waypoint_times",
            [float(x) for x in task.waypoint_times],
            f"one time per waypoint, at least 2 (there are {len(task.waypoints)} waypoints)",
        )
    if not (np.all(np.isfinite(times)) and times[0] >= 0 and np.all(np.diff(times) > 0)):
        raise ConfigError(
            f"{field}.waypoint_times", [float(x) for x in times], "increasing times >= 0 [s]"
        )
    for k, point in enumerate(task.waypoints):
        finite_array(f"{field}.waypoints[{k}]", point, 3)


def check_axis_conflicts(level, field: str) -> None:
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


def check_contact_estimation(s) -> None:
    """The contact estimator's settings: its period a multiple of the tick, sizes positive."""
    c = s.contact_estimation
    steps = c.period / s.time_step
    if not (np.isfinite(c.period) and c.period > 0 and abs(steps - round(steps)) < 1e-6):
        raise ConfigError(
            "contact_estimation.period",
            c.period,
            f"a positive multiple of time_step = {s.time_step}",
        )
    for key in ("threshold", "isolation_threshold", "spacing", "max_force"):
        value = getattr(c, key)
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"contact_estimation.{key}", value, "a positive number")
    for key in ("friction", "fit_tolerance", "ambiguity_tolerance"):
        value = getattr(c, key)
        if not (np.isfinite(value) and value >= 0):
            raise ConfigError(f"contact_estimation.{key}", value, "a number >= 0")
    if not (np.isfinite(c.release) and 0 < c.release <= 1):
        raise ConfigError("contact_estimation.release", c.release, "a number in (0, 1]")
    if not c.spacing <= 0.1:
        raise ConfigError("contact_estimation.spacing", c.spacing, "at most 0.1 m")
