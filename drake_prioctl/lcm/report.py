"""The reports of the LCM runs, as `run` writes them (metrics.json, log.npz, scenario.yaml, the
figures): the station's from the ground truth, the drive's from what it saw, and the one-process
run's from both, joined status by status."""

import json
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed

from drake_prioctl.analysis.figures import FIGURES, _save
from drake_prioctl.analysis.metrics import compute_metrics
from drake_prioctl.builder import BuiltScenario
from drake_prioctl.controller.setup import make_tasks
from drake_prioctl.models import make_model_plant
from drake_prioctl.world.pushes import Push


class Schedule:
    """The scenario's pushes as a schedule only (no forces applied): where a drive, which feels
    pushes only through its observer, looks for them in its report."""

    def __init__(self, configs):
        self.pushes = [
            Push(p.body, tuple(p.point), tuple(p.force), p.start, p.end, p.ramp) for p in configs
        ]

    def active(self, t: float) -> list:
        return [p for p in self.pushes if p.scale(t) > 0.0]


class TasksOnly:
    """What the metrics read of a controller, for a report without one (the station's): the
    scenario's tasks on the nominal model; no observer, hierarchy or limiter."""

    observer = hierarchy = limiter = None

    def __init__(self, s):
        self.model_plant = make_model_plant(robot=s.robot, time_step=s.time_step, tool=s.tool)
        self.tasks = make_tasks(self.model_plant, s)


def true_task_errors(tasks_only: TasksOnly, log: dict) -> dict[str, np.ndarray]:
    """Each level's task error from the true state (and the sensor's force), as `run` logs the
    controller's: error_level_1, …"""
    plant = tasks_only.model_plant
    ctx = plant.CreateDefaultContext()
    out = {}
    for k, tasks in enumerate(tasks_only.tasks):
        rows = []
        for q, v, f in zip(log["q"], log["v"], log.get("force", log["q"]), strict=True):
            plant.SetPositionsAndVelocities(ctx, np.concatenate([q, v]))
            row = [
                t.force_error(f) if t.kind == "force" else t.error(t.kinematics(plant, ctx))
                for t in tasks
            ]
            rows.append(np.concatenate(row))
        out[f"error_level_{k + 1}"] = np.asarray(rows)
    return out


def station_metrics(loop, wall_s: float) -> tuple[dict, dict]:
    """(metrics, log) of a station run, from the ground truth: the task errors of the true
    motion; no observer estimate (the station has none)."""
    s = loop.scenario
    log = loop.log.result()
    n = log["q"].shape[1] if log["q"].ndim == 2 else 7
    tasks_only = TasksOnly(s)
    log.update(true_task_errors(tasks_only, log))
    empty = np.zeros((log["t"].size, 0))
    log.update(tau_demand=log["tau"], tau_applied=log["tau"], limiting=empty, sigma=empty)
    log.update(safety=empty, r=np.zeros((log["t"].size, n)))
    built = BuiltScenario(s, loop.station, loop.station.plant, loop.station.robot, tasks_only, {})
    metrics = compute_metrics(built, log, wall_s, [], (0.0, 0.0), None, loop.tool_contact())
    metrics["priority_audit"] = None
    metrics["source"] = "station: the ground truth of the simulated robot"
    metrics["station"] = station_figures(loop)
    return metrics, log


def station_figures(loop) -> dict:
    """The `station` section: what it sent and received, the driver's modes, and in real time
    how often a tick started late (more than a period) and what a tick cost."""
    out = {
        "statuses_sent": loop.statuses,
        "commands_received": loop.commands,
        "steps": loop.k,
        "driver_modes": loop.mode_changes,
        "late_ticks": loop.overruns,
    }
    tick_s = getattr(loop, "tick_s", None)
    if tick_s is not None and tick_s.size:
        out["tick_us_median"] = float(np.median(tick_s) * 1e6)
        out["tick_us_p99"] = float(np.percentile(tick_s, 99) * 1e6)
        out["tick_us_max"] = float(tick_s.max() * 1e6)
        out["gc_collections"] = list(loop.gc.count)
        out["gc_pause_us_max"] = loop.gc.pause_max * 1e6
    return out


def drive_metrics(drive, wall_s: float) -> tuple[dict, dict]:
    """(metrics, log) of a drive, from what it saw: the measured state, its own estimate and
    errors; the pushes' windows from the scenario (its `tau_true` is unknown, zero)."""
    s = drive.scenario
    log, realtime = drive.result()
    log = {k: v[1:] for k, v in log.items()}  # from the first status after the takeover
    log["tau_true"] = np.zeros_like(log["r"])
    built = BuiltScenario(
        s, drive.diagram, drive.controller.model_plant, _Pushes(s.pushes), drive.controller, {}
    )
    metrics = compute_metrics(
        built, log, wall_s, list(log["tick_s"]), drive.audit, drive.singularity_events(), None
    )
    # Without the truth, the estimate's error is only known against what the model explains.
    metrics["observer_estimate"].pop("peak_error", None)
    metrics["observer_estimate"].pop("rms_error", None)
    metrics["observer_estimate"].pop("peak_true", None)
    metrics["source"] = "drive: what the controller saw, no ground truth"
    metrics["realtime"] = realtime
    metrics["watchdog"] = drive.tripped
    return metrics, log


class _Pushes:
    """A stand-in for the station part of BuiltScenario: the pushes' schedule."""

    def __init__(self, configs):
        self.pushes = Schedule(configs)


def joined_metrics(loop, drive, wall_s: float) -> tuple[dict, dict]:
    """(metrics, log) of a one-process run: the station's truth and the drive's controller,
    row by row (drive tick j answers the station's status j − 1), as `run` reports."""
    truth = loop.log.result()
    seen, realtime = drive.result()
    rows = min(truth["t"].size, seen["t"].size - 1)
    log = {k: v[:rows] for k, v in truth.items() if k in ("t", "q", "v", "tau_true", "force")}
    if "contact" in truth:
        log["contact"] = truth["contact"][:rows]
    for key in ("r", "tau", "tau_demand", "limiting", "sigma", "safety", "tau_applied"):
        log[key] = seen[key][1 : rows + 1] if key in seen else np.zeros((rows, 0))
    for key in seen:
        if key.startswith("error_level_"):
            log[key] = seen[key][1 : rows + 1]
    log["tau_sent"] = seen["tau_sent"][1 : rows + 1]
    log["tau_motor"] = truth["tau"][:rows]
    built = BuiltScenario(
        drive.scenario, loop.station, loop.station.plant, loop.station.robot, drive.controller, {}
    )
    metrics = compute_metrics(
        built,
        log,
        wall_s,
        list(seen["tick_s"][1:]),
        drive.audit,
        drive.singularity_events(),
        loop.tool_contact(),
    )
    metrics["realtime"] = realtime
    metrics["watchdog"] = drive.tripped
    metrics["station"] = station_figures(loop)
    return metrics, log


def write_report(out: Path, metrics: dict, log: dict, scenario, figures=FIGURES) -> list[str]:
    """metrics.json, log.npz, scenario.yaml and the `figures` (names of FIGURES) into `out`;
    the names written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    metrics["scenario_file"] = "scenario.yaml"
    (out / "scenario.yaml").write_text(yaml_dump_typed(scenario))
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=_plain) + "\n")
    np.savez_compressed(out / "log.npz", **log)
    written = ["metrics.json", "scenario.yaml", "log.npz"]
    if log["t"].size >= 2:
        for name in figures:
            if name == "force.png" and "force" not in log:
                continue
            _save(FIGURES[name](metrics, log), out / name)
            written.append(name)
    return written


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value).__name__)
