"""`simulate` and its `Result`: a scenario or a user's own Diagram, run and measured."""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from drake_prioctl.errors import ConfigError
from drake_prioctl.overrides import apply_overrides, for_robot, parse_assignment
from drake_prioctl.scenario_world import PushConfig
from drake_prioctl.scenarios import Scenario, load_scenario, resolved


@dataclasses.dataclass
class Result:
    """One run, as the assertions read it.

    `errors` maps each task's name to its error norm at every logged tick (orientation tasks:
    the angle [rad]), on the time base `t`; `peaks` and `peaks_during_pushes` are the largest
    of them (metrics.json's `peak_error`, `peak_error_during_pushes`). `tau_applied` is the
    torque the controller sends after its limiter (the log's `tau`, what metrics.json's limits
    measure), `tau_demand` the torque it asked for before it. `effort`, `rate` (0: none) and
    `velocity` are the limits `assert_within_limits` holds the run to. `metrics` and `log` are
    `drake_prioctl.run.simulate`'s, whole, for anything the fields do not lift out.
    """

    scenario: Scenario
    metrics: dict
    log: dict[str, np.ndarray]
    t: np.ndarray
    errors: dict[str, np.ndarray]
    units: dict[str, str]
    peaks: dict[str, float]
    peaks_during_pushes: dict[str, float]
    tau_applied: np.ndarray
    tau_demand: np.ndarray
    priority_audit: dict | None
    safety_events: list[dict]
    singularity_events: list[dict]
    effort: np.ndarray
    rate: np.ndarray
    velocity: np.ndarray
    out_dir: Path | None = None

    @property
    def pushes(self) -> list[PushConfig]:
        """The pushes of the run: the scenario's and those `simulate` added."""
        return list(self.scenario.pushes)

    def __repr__(self) -> str:  # a failing test prints its fixtures: the arrays are too long
        return (
            f"Result({self.scenario.name!r}, {float(self.t[-1]) if self.t.size else 0.0:g} s, "
            f"peaks={self.peaks}, out_dir={self.out_dir})"
        )

    def where(self) -> str:
        """A line naming the run's folder, or nothing when the run wrote none."""
        return f"\nrun folder: {self.out_dir}" if self.out_dir is not None else ""


def _assignments(overrides) -> list[tuple[str, object]]:
    """`overrides` as (path, value) pairs: "a.b=1" strings or pairs already."""
    out = []
    for item in overrides:
        if isinstance(item, str):
            out.append(parse_assignment(item))
        elif isinstance(item, tuple | list) and len(item) == 2 and isinstance(item[0], str):
            out.append((item[0], item[1]))
        else:
            raise ConfigError("overrides", item, '"path=value" strings or (path, value) pairs')
    return out


def make_scenario(
    scenario: str | Path | Scenario, overrides: Iterable = (), robot: str | None = None
) -> Scenario:
    """A scenario (a shipped name, a YAML path, or a Scenario, which is copied), mapped to
    `robot` by its robot_variants, with `overrides` applied ("a.b=1" or (path, value))."""
    if isinstance(scenario, Scenario):
        s = copy.deepcopy(scenario)
    elif isinstance(scenario, str | Path):
        s = load_scenario(str(scenario))
    else:
        raise ConfigError(
            "scenario",
            type(scenario).__name__,
            "a shipped scenario name, a YAML path or a Scenario",
        )
    s = for_robot(s, robot)
    return apply_overrides(s, _assignments(overrides))


def _push(item, k: int) -> PushConfig:
    if isinstance(item, PushConfig):
        return copy.deepcopy(item)
    if isinstance(item, dict):
        try:
            return PushConfig(**item)
        except TypeError as e:
            raise ConfigError(f"pushes[{k}]", item, f"PushConfig's fields ({e})") from e
    raise ConfigError(f"pushes[{k}]", item, "a PushConfig or a dict of its fields")


def _seconds(seconds) -> float:
    try:
        value = float(seconds)
    except (TypeError, ValueError):
        value = float("nan")
    if not (np.isfinite(value) and value > 0.0) or isinstance(seconds, bool):
        raise ConfigError("seconds", seconds, "a positive, finite simulated duration [s]")
    return value


def _velocity_limits(s: Scenario) -> np.ndarray:
    """The joint velocity limits the run is held to: `limits.velocity`, or the model's."""
    from pydrake.multibody.plant import MultibodyPlant

    from drake_prioctl.controller.setup import velocity_limits
    from drake_prioctl.models import add_robot

    plant = MultibodyPlant(s.time_step)
    add_robot(plant, s.robot)
    plant.Finalize()
    return velocity_limits(plant, s)


def _task_errors(metrics: dict, log: dict) -> tuple[dict, dict]:
    """Each task's error norm per tick, sliced from its level's logged error as
    `analysis.metrics.compute_metrics` slices it, and its units."""
    errors, units, start = {}, {}, {}
    for task in metrics["tasks"]:
        level = task["level"]
        a = start.get(level, 0)
        start[level] = a + task["dim"]
        norm = np.linalg.norm(log[f"error_level_{level}"][:, a : a + task["dim"]], axis=1)
        if task["kind"] == "orientation":  # |ε| = sin(θ/2): the angle, as metrics.json has it
            norm = 2.0 * np.arcsin(np.clip(norm, 0.0, 1.0))
        errors[task["name"]] = norm
        units[task["name"]] = "rad" if task["kind"] == "orientation" else task["units"]
    return errors, units


def simulate(
    scenario_or_diagram,
    seconds: float,
    *,
    pushes: Sequence[PushConfig | dict] = (),
    q_initial: Sequence[float] | None = None,
    seed: int = 0,
    overrides: Iterable = (),
    robot: str | None = None,
    out_dir: str | Path | None = None,
    figures: bool = False,
    plant=None,
    controller=None,
) -> Result:
    """Run a scenario, or a Diagram of one's own, for `seconds` of simulated time and return
    its `Result`.

    A scenario is a shipped name, a YAML path or a Scenario. `pushes` are added to its own
    (drop those with the override "pushes=[]"); `q_initial` replaces the starting
    configuration; `seed` is added to the seeds of the F/T sensor's and the sensing chain's
    noise, so 0 keeps the scenario's own noise and the same call gives the same numbers.
    `overrides` and `robot` are applied first, as `--set` and `--robot` are. With `out_dir`,
    metrics.json, log.npz, scenario.yaml (and with `figures` the figures) are written there,
    and failed assertions name that folder.

    A Diagram built around `PrioritizedController` is run as it was built, from `q_initial`
    (the controller's scenario's by default) at rest: pass the `plant` and the `controller`
    inside it. What the controller exports (each level's task error, its torques, the
    hierarchy, the supervisor's state) is logged, so the assertions read it as they read a
    scenario's run. Its pushes are added while it is built, with `add_pushes`; the run finds
    them there. Overrides and seeds belong to the scenario path: the Diagram is the user's,
    and this does not rewire it.
    """
    from pydrake.systems.framework import Diagram

    duration = _seconds(seconds)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError("seed", seed, "a non-negative integer")
    if isinstance(scenario_or_diagram, Diagram):
        if list(pushes):
            raise ConfigError(
                "pushes",
                list(pushes),
                "none with a Diagram: add them while building it, with "
                "drake_prioctl.testing.add_pushes(builder, plant, pushes)",
            )
        if list(overrides):
            raise ConfigError(
                "overrides", list(overrides), "none with a Diagram (a scenario's run has them)"
            )
        for name, value in (("seed", seed), ("robot", robot)):
            if value:
                raise ConfigError(name, value, "none with a Diagram (a scenario's run has it)")
        return _simulate_diagram(
            scenario_or_diagram, duration, plant, controller, q_initial, out_dir
        )
    if plant is not None or controller is not None:
        raise ConfigError(
            "plant", type(plant).__name__, "plant= and controller= only with a Diagram"
        )
    if not isinstance(scenario_or_diagram, str | Path | Scenario):
        raise ConfigError(
            "scenario_or_diagram",
            type(scenario_or_diagram).__name__,
            "a shipped scenario name, a YAML path, a Scenario or a Diagram",
        )
    from drake_prioctl import run

    s = make_scenario(scenario_or_diagram, overrides, robot)
    s.pushes = list(s.pushes) + [_push(p, k) for k, p in enumerate(pushes)]
    if q_initial is not None:
        s.q_initial = _q_initial(q_initial, len(s.q_initial))
    s.sensor.seed += int(seed)
    s.sensing.seed += int(seed)
    s.duration = duration
    s = resolved(s)
    metrics, log = run.simulate(
        s, duration=duration, out_dir=out_dir, figures=figures, replay=False
    )
    return _result(s, metrics, log, out_dir)


def _q_initial(q_initial, n: int) -> list[float]:
    q = np.asarray(q_initial, dtype=float).ravel()
    if q.size != n or not np.all(np.isfinite(q)):
        raise ConfigError("q_initial", list(q_initial), f"{n} finite angles")
    return [float(x) for x in q]


def _result(s: Scenario, metrics: dict, log: dict, out_dir) -> Result:
    errors, units = _task_errors(metrics, log)
    n = len(s.q_initial)
    rate = np.broadcast_to(np.asarray(s.limits.rate, dtype=float), (n,)).copy()
    return Result(
        scenario=s,
        metrics=metrics,
        log=log,
        t=log["t"],
        errors=errors,
        units=units,
        peaks={task["name"]: task["peak_error"] for task in metrics["tasks"]},
        peaks_during_pushes={
            task["name"]: task["peak_error_during_pushes"] for task in metrics["tasks"]
        },
        tau_applied=log["tau"],
        tau_demand=log["tau_demand"],
        priority_audit=metrics.get("priority_audit"),
        safety_events=list(metrics["safety"]["events"]),
        singularity_events=list(metrics["singularity"]["events"]),
        effort=np.asarray(metrics["limits"]["effort_Nm"], dtype=float),
        rate=rate if s.limits.enabled else np.zeros(n),
        velocity=_velocity_limits(s),
        out_dir=Path(out_dir) if out_dir is not None else None,
    )


def add_pushes(builder, plant, pushes: Sequence[PushConfig | dict]):
    """Pushes on the `plant` of one's own Diagram, while it is being built in `builder`: a
    PushSource named "pushes" drives the plant's applied spatial forces, and `simulate` of the
    built Diagram finds it and measures the run "during the pushes" as a scenario's. Returns
    the PushSource."""
    from drake_prioctl.world.station import add_push_source

    return add_push_source(builder, plant, [_push(p, k) for k, p in enumerate(pushes)])


def _diagram_pushes(diagram) -> list:
    """The Push schedules of the PushSources directly inside `diagram` (`add_pushes`)."""
    from drake_prioctl.world.pushes import PushSource

    return [
        p
        for system in diagram.GetSystems()
        if isinstance(system, PushSource)
        for p in system.pushes
    ]


def _simulate_diagram(diagram, duration: float, plant, controller, q_initial, out_dir) -> Result:
    """Run a user's Diagram, logging the controller's exported ports every step as
    `run.simulate` logs a scenario's, and measure it with the same functions."""
    import json
    import types

    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import EventStatus

    from drake_prioctl import run
    from drake_prioctl.analysis import metrics as measure
    from drake_prioctl.controller.diagram import PrioritizedController

    if not isinstance(plant, MultibodyPlant):
        raise ConfigError("plant", type(plant).__name__, "the MultibodyPlant inside the Diagram")
    if not isinstance(controller, PrioritizedController):
        raise ConfigError(
            "controller", type(controller).__name__, "the PrioritizedController inside the Diagram"
        )
    s = controller.scenario
    n = plant.num_velocities()
    if n != len(s.q_initial):
        raise ConfigError("plant", f"{n} velocities", f"the controller's {len(s.q_initial)} joints")
    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    try:
        plant_ctx = plant.GetMyMutableContextFromRoot(root)
        ctrl_ctx = controller.GetMyContextFromRoot(root)
    except RuntimeError as e:
        raise ConfigError("plant, controller", diagram.get_name(), "systems of this Diagram") from e
    q0 = s.q_initial if q_initial is None else _q_initial(q_initial, len(s.q_initial))
    plant.SetPositions(plant_ctx, q0)
    plant.SetVelocities(plant_ctx, np.zeros(n))

    def port(name):
        return controller.GetOutputPort(name) if controller.HasOutputPort(name) else None

    levels = [port(f"level_{k + 1}_task_error") for k in range(len(controller.tasks))]
    named = {
        "tau": port("torque_commanded"),
        "tau_demand": port("torque_desired") or port("torque_commanded"),
        "r": port("external_torque_estimated"),
        "limiting": port("limiting_estimated"),
        "sigma": port("relative_sigma_estimated"),
        "safety": port("safety_state_estimated"),
    }
    rows = {key: [] for key in ("t", "q", "v", *named)}
    errors = [[] for _ in levels]
    snapshot, audit, ticks = port("hierarchy"), [0.0, 0.0], [0]

    def monitor(context):
        rows["t"].append(context.get_time())
        rows["q"].append(plant.GetPositions(plant_ctx))
        rows["v"].append(plant.GetVelocities(plant_ctx))
        for key, p in named.items():
            if p is not None:
                rows[key].append(np.copy(p.Eval(ctrl_ctx)))
        for k, p in enumerate(levels):
            errors[k].append(np.copy(p.Eval(ctrl_ctx)))
        if snapshot is not None and ticks[0] % 10 == 0:  # as often as run.simulate audits
            e13, e14 = measure.priority_residuals(snapshot.Eval(ctrl_ctx).hierarchy)
            audit[:] = max(audit[0], e13), max(audit[1], e14)
        ticks[0] += 1
        if not np.all(np.isfinite(rows["tau"][-1])):
            return EventStatus.Failed(diagram, "non-finite torque")
        return EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    log = {key: np.asarray(value) for key, value in rows.items()}
    log["tau_applied"] = log["tau"]
    log.update({f"error_level_{k + 1}": np.asarray(e) for k, e in enumerate(errors)})
    t = log["t"]
    pushes = _diagram_pushes(diagram)
    during = np.zeros(t.size, dtype=bool)
    for p in pushes:
        during |= (t >= p.start) & (t <= p.end)
    tasks = []
    for k, level in enumerate(controller.tasks):
        start = 0
        for task in level:
            e = log[f"error_level_{k + 1}"][:, start : start + task.dim]
            start += task.dim
            tasks.append(measure.task_metrics(task, k + 1, e, t, during, duration))
    events = port("singularity_events_estimated")
    built = types.SimpleNamespace(scenario=s, controller=controller, plant=plant)
    metrics = {"scenario": s.name, "robot": s.robot, "duration_s": float(t[-1]), "tasks": tasks}
    metrics["priority_audit"] = (
        {"eq13_max_residual": audit[0], "eq14_max_residual": audit[1]} if snapshot else None
    )
    metrics["nullspace"] = measure.nullspace_metrics(s, pushes, log)
    metrics.update(
        measure.safety_metrics(built, log, list(events.Eval(ctrl_ctx)) if events else None)
    )
    if out_dir is not None:
        out = run.prepare_output(out_dir)
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        np.savez_compressed(out / "log.npz", **log)
    s = copy.deepcopy(s)
    s.pushes = [
        PushConfig(
            body=p.body,
            point=list(p.point),
            force=list(p.force),
            start=p.start,
            end=p.end,
            ramp=p.ramp,
        )
        for p in pushes
    ]
    s.q_initial = list(q0)
    return _result(s, metrics, log, out_dir)
