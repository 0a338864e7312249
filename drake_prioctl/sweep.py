"""Robustness sweeps on Dask: every combination of a grid of `--set` values, for each controller.

A SWEEP.yaml names a scenario (shipped name or file), a `grid` mapping `--set` paths to lists of
values, and optionally `controllers`, `duration` and `hold`. A grid key may join several paths
with commas, whose values are then lists of one value per path, set together (a gain and its
critical damping). Each combination and controller is one
point, simulated on a Dask worker (`run_point`); the results go to DIR/results.csv, one row
per point as it completes, and DIR/map_<task>.png draws the peak task error over the first two
grid axes with more than one value, one panel per controller.

`hold` ({level, after, tolerance, catch_within}) judges each point's outcome: "holds" when the
level's error norm stays within `tolerance` from `after` seconds on; "caught" when it does not
but the supervisor engaged (the §5.4 fallback or a loop fault) no later than `catch_within`
seconds after the error first passed `tolerance`; "caught_late" when it engaged later; "fails"
when it never did — the outcome a safe controller never has; "refused" when the scenario was
refused before simulating.

Resuming: rows of results.csv with status "ok" are skipped; rows with status "error" are run
again (a lost worker looks like an error), and the file is rewritten with one row per point.
"""

import csv
import itertools
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load, yaml_load_typed

from drake_prioctl.analysis.sweep_maps import (
    outcome_counts,
    value_text,
    write_maps,
    write_outcome_map,
)
from drake_prioctl.errors import ConfigError
from drake_prioctl.overrides import apply_overrides, parse_path
from drake_prioctl.scenarios import CONTROLLERS, Scenario, load_scenario, resolved

SWEEP_KEYS = ("scenario", "grid", "controllers", "duration", "hold")
FIXED_COLUMNS = ("controller", "status", "error")
#: Columns after the task peaks when the sweep has `hold`.
HOLD_COLUMNS = ("outcome", "peak_error_after", "onset_s", "engaged_s")
HOLD_KEYS = {"level": 1, "after": 1.0, "tolerance": 1e-3, "catch_within": 0.1}
#: Columns after the task peaks: the worker's time for the point and its simulation's.
TIME_COLUMNS = ("point_wall_s", "simulation_wall_s")
#: A contact campaign's columns: its first push as the ContactEstimator found it.
CONTACT_COLUMNS = (
    "contact.link",
    "contact.true_link",
    "contact.point_error_m",
    "contact.force_error_rel",
    "contact.fit_residual",
    "contact.ambiguous",
    "contact.truth_in_candidates",
)


class Sweep:
    """A validated SWEEP.yaml: the base scenario, the grid, the controllers and the duration.

    Args:
        scenario: the base scenario (loaded).
        grid: `--set` path → values, in the file's order.
        controllers: the controllers of every point.
        duration: simulated time of each point [s]; None keeps the scenario's.
    """

    def __init__(
        self, *, scenario: Scenario, grid: dict, controllers: list[str], duration, hold=None
    ):
        self.scenario = scenario
        self.grid = grid
        self.controllers = controllers
        self.duration = duration
        self.hold = hold
        self.paths = list(grid)
        #: Each task's kind, by name, in level order.
        self.kinds = {t.name: t.kind for level in resolved(scenario).levels for t in level.tasks}
        self.tasks = list(self.kinds)
        #: With the contact estimator on, each point's first push as found (CONTACT_COLUMNS).
        self.contact = scenario.contact_estimation.enabled

    def columns(self) -> list[str]:
        peaks = [f"{name}.peak_error_during_pushes" for name in self.tasks]
        judged = HOLD_COLUMNS if self.hold else ()
        contact = CONTACT_COLUMNS if self.contact else ()
        return [*self.paths, *FIXED_COLUMNS, *peaks, *judged, *contact, *TIME_COLUMNS]

    def points(self) -> list[tuple[tuple, str]]:
        """Every (combination of grid values, controller)."""
        combos = itertools.product(*(self.grid[p] for p in self.paths))
        return [(combo, c) for combo in combos for c in self.controllers]

    def key(self, combo, controller: str) -> tuple[str, ...]:
        return (*(value_text(v) for v in combo), controller)


def grid_paths(key: str) -> list[str]:
    """The `--set` paths of a grid key: one, or several joined by commas."""
    return [p.strip() for p in key.split(",")]


def assignments_of(paths: list[str], combo) -> list[list]:
    """The `--set` assignments of one combination: a joined key sets each of its paths."""
    out = []
    for key, value in zip(paths, combo, strict=True):
        parts = grid_paths(key)
        out += (
            [[key, value]] if len(parts) == 1 else [list(a) for a in zip(parts, value, strict=True)]
        )
    return out


def judge(
    t, error, events: list[dict], *, level: int, after: float, tolerance: float, catch_within
) -> dict:
    """A point's outcome under `hold` (module docstring) from the time `t` (k,), the level's
    error norm `error` (k,) and the run's safety events."""
    late = t >= after
    peak = float(error[late].max()) if late.any() else 0.0
    over = np.flatnonzero(error > tolerance)
    onset = float(t[over[0]]) if over.size else None
    engaged = [e["t"] for e in events if e["kind"] in ("engage", "loop_fault")]
    first = min(engaged) if engaged else None
    if peak <= tolerance:
        outcome = "holds"
    elif first is None:
        outcome = "fails"
    else:
        outcome = "caught" if first <= (onset or 0.0) + catch_within + 1e-9 else "caught_late"
    return {"outcome": outcome, "peak_error_after": peak, "onset_s": onset, "engaged_s": first}


def load_sweep(path: str | Path) -> Sweep:
    """Read and check SWEEP.yaml: every error is a ConfigError before anything runs."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError("sweep", str(path), "an existing SWEEP.yaml file")
    try:
        data = yaml_load(filename=str(path))
    except Exception as e:
        raise ConfigError(f"sweep file {path}", "its content", f"valid YAML: {e}") from e
    if not isinstance(data, dict):
        raise ConfigError(f"sweep file {path}", data, f"a mapping with keys {list(SWEEP_KEYS)}")
    unknown = sorted(set(data) - set(SWEEP_KEYS))
    if unknown:
        raise ConfigError(unknown[0], data[unknown[0]], f"one of the keys {list(SWEEP_KEYS)}")
    name = data.get("scenario")
    if not isinstance(name, str) or not name:
        raise ConfigError("scenario", name, "a shipped scenario name or a scenario .yaml file")
    if name.endswith(".yaml") and not Path(name).is_absolute():
        name = str(path.parent / name) if (path.parent / name).is_file() else name
    scenario = load_scenario(name)
    grid = data.get("grid")
    if not isinstance(grid, dict) or not grid:
        raise ConfigError("grid", grid, "a mapping from --set paths to lists of values")
    for p, values in grid.items():
        parts = grid_paths(str(p))
        for part in parts:
            parse_path(part)
        if not isinstance(values, list) or not values:
            raise ConfigError(f"grid[{p!r}]", values, "a non-empty list of values")
        if len(parts) > 1 and any(not isinstance(v, list) or len(v) != len(parts) for v in values):
            bad = next(v for v in values if not isinstance(v, list) or len(v) != len(parts))
            raise ConfigError(f"grid[{p!r}]", bad, f"a list of {len(parts)} values, one per path")
    controllers = data.get("controllers", ["prioritized"])
    if (
        not isinstance(controllers, list)
        or not controllers
        or any(c not in CONTROLLERS for c in controllers)
        or len(set(controllers)) != len(controllers)
    ):
        raise ConfigError("controllers", controllers, f"distinct names from {list(CONTROLLERS)}")
    duration = data.get("duration")
    if duration is not None and not (
        isinstance(duration, int | float) and math.isfinite(duration) and duration > 0
    ):
        raise ConfigError("duration", duration, "a positive time [s]")
    hold = data.get("hold")
    if hold is not None:
        hold = _check_hold(hold, len(scenario.levels))
    return Sweep(
        scenario=scenario,
        grid={str(p): v for p, v in grid.items()},
        controllers=list(controllers),
        duration=None if duration is None else float(duration),
        hold=hold,
    )


def _check_hold(hold, num_levels: int) -> dict:
    """`hold` with its defaults filled in, or a ConfigError naming the bad key."""
    if not isinstance(hold, dict):
        raise ConfigError("hold", hold, f"a mapping with keys {list(HOLD_KEYS)}")
    unknown = sorted(set(hold) - set(HOLD_KEYS))
    if unknown:
        raise ConfigError(f"hold.{unknown[0]}", hold[unknown[0]], f"one of {list(HOLD_KEYS)}")
    out = {**HOLD_KEYS, **hold}
    if not isinstance(out["level"], int) or not 1 <= out["level"] <= num_levels:
        raise ConfigError("hold.level", out["level"], f"a task level from 1 to {num_levels}")
    for key in ("after", "tolerance", "catch_within"):
        value = out[key]
        if not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
            raise ConfigError(f"hold.{key}", value, "a number >= 0")
        out[key] = float(value)
    return out


def run_point(scenario_yaml: str, assignments: list, controller: str, duration, hold=None) -> dict:
    """One point on a worker: the scenario with the grid values set, simulated without output.

    Returns {"status", "error", "tasks": {name: peak during pushes}, timings}, and with `hold`
    its judged outcome (`judge`); an exception of any kind (an invalid value, a diverged run)
    is returned as status "error" with its message, so the sweep goes on — a scenario refused
    before simulating has the outcome "refused".
    """
    from drake_prioctl.run import simulate

    t0 = time.perf_counter()
    try:
        scenario = yaml_load_typed(schema=Scenario, data=scenario_yaml)
        scenario = apply_overrides(scenario, [tuple(a) for a in assignments])
        metrics, log = simulate(
            scenario, duration=duration, controller=controller, figures=False, replay=False
        )
    except Exception as e:  # recorded in results.csv; the sweep goes on
        result = _error_result(e, time.perf_counter() - t0)
        if hold and isinstance(e, ConfigError):
            result["outcome"] = "refused"
        return result
    result = {
        "status": "ok",
        "error": "",
        "tasks": {t["name"]: t["peak_error_during_pushes"] for t in metrics["tasks"]},
        "point_wall_s": time.perf_counter() - t0,
        "simulation_wall_s": metrics["wall_s"],
    }
    if metrics.get("contact_estimation") and scenario.pushes:
        from drake_prioctl.analysis.contact_metrics import per_push

        found = per_push(metrics["contact_estimation"]["events"], scenario.pushes[:1])[0]
        result["contact"] = {c: found.get(c.split(".", 1)[1]) for c in CONTACT_COLUMNS}
    if hold:
        error = np.linalg.norm(log[f"error_level_{hold['level']}"], axis=1)
        result.update(judge(log["t"], error, metrics["safety"]["events"], **hold))
    return result


def _error_result(error: Exception, wall: float) -> dict:
    """A point that failed, as run_point reports it."""
    return {
        "status": "error",
        "error": f"{type(error).__name__}: {error}".replace("\n", " "),
        "tasks": {},
        "point_wall_s": wall,
        "simulation_wall_s": 0.0,
    }


def _contact_cell(value) -> str:
    """A contact value as a CSV cell: empty for none, True/False, a name or a number."""
    if value is None:
        return ""
    return f"{value:.6g}" if isinstance(value, float) else str(value)


def _cell(value) -> str:
    """A judged value as a CSV cell: empty for none."""
    return "" if value is None else (value if isinstance(value, str) else f"{value:.6g}")


def _warm_up() -> None:
    """Import the simulation stack (Drake, slow to import) on a worker, before the clock starts."""
    import drake_prioctl.run  # noqa: F401


def read_results(path: Path, columns: list[str], n_keys: int) -> dict[tuple, dict]:
    """The rows of an earlier results.csv by point key (the last row of a key wins)."""
    if not path.is_file():
        return {}
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames != columns:
            raise ConfigError(
                str(path), reader.fieldnames, f"the columns of this sweep ({columns}), or no file"
            )
        return {tuple(row[c] for c in columns[:n_keys]): row for row in reader}


class ProgressBar:
    """`done/total points, errors, points per minute, ETA` on one line (a line per 10% when the
    stream is not a terminal)."""

    def __init__(self, total: int, stream=None):
        self.total = total
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.t0 = time.perf_counter()
        self.done = 0
        self.errors = 0
        self._reported = -1

    def rate(self) -> float:
        """Points per minute so far."""
        wall = time.perf_counter() - self.t0
        return 60.0 * self.done / wall if wall > 0 else 0.0

    def update(self, status: str) -> None:
        self.done += 1
        self.errors += status != "ok"
        tenth = (10 * self.done) // max(self.total, 1)
        if not self.tty and tenth == self._reported:
            return
        self._reported = tenth
        rate = self.rate()
        eta = (self.total - self.done) / rate * 60.0 if rate > 0 else float("inf")
        width = 30
        filled = int(width * self.done / max(self.total, 1))
        line = (
            f"[{'#' * filled}{'-' * (width - filled)}] {self.done}/{self.total} points, "
            f"{self.errors} errors, {rate:.1f} points/min, ETA {eta:.0f} s"
        )
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def make_client(scheduler: str | None, workers: int | None):
    """A Dask client: to `scheduler` if given, else a LocalCluster of `workers` single-threaded
    worker processes (default: one per core). Returns (client, cluster or None)."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except OSError as e:
            raise ConfigError("--scheduler", scheduler, f"a reachable Dask scheduler ({e})") from e
    n = workers or os.cpu_count() or 1
    if n < 1:
        raise ConfigError("--workers", workers, "at least 1")
    cluster = LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0"
    )
    return Client(cluster), cluster


def run_sweep(
    sweep: Sweep,
    out_dir: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    stream=None,
) -> dict:
    """Run every point of `sweep` not already done in out_dir/results.csv; write the maps.

    Returns a summary: points run now, skipped, errors, wall time and points per minute.
    """
    from dask.distributed import as_completed

    from drake_prioctl.run import prepare_output

    out = prepare_output(out_dir)
    path = out / "results.csv"
    columns = sweep.columns()
    n_keys = len(sweep.paths) + 1
    done = read_results(path, columns, n_keys)
    points = sweep.points()
    todo = [
        (combo, c) for combo, c in points if done.get(sweep.key(combo, c), {}).get("status") != "ok"
    ]
    rows = dict(done)
    summary = {
        "points": len(points),
        "run": len(todo),
        "skipped": len(points) - len(todo),
        "errors": 0,
    }
    stream = stream or sys.stderr
    wall = 0.0
    if todo:
        client, cluster = make_client(scheduler, workers)
        try:
            summary["workers"] = len(client.scheduler_info()["workers"])
            client.run(_warm_up)  # imports Drake on every worker before the clock starts
            scenario_yaml = yaml_dump_typed(sweep.scenario)
            bar = ProgressBar(len(todo), stream)
            futures = {}
            for combo, controller in todo:
                future = client.submit(
                    run_point,
                    scenario_yaml,
                    assignments_of(sweep.paths, combo),
                    controller,
                    sweep.duration,
                    sweep.hold,
                    pure=False,
                )
                futures[future] = (combo, controller)
            new_file = not path.is_file()
            with path.open("a", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=columns)
                if new_file:
                    writer.writeheader()
                for future in as_completed(futures):
                    combo, controller = futures[future]
                    try:
                        result = future.result()
                    except Exception as e:  # the worker died or the task was lost
                        result = _error_result(e, 0.0)
                    row = dict(zip(sweep.paths, (value_text(v) for v in combo), strict=True))
                    row.update(
                        controller=controller, status=result["status"], error=result["error"]
                    )
                    for name in sweep.tasks:
                        peak = result["tasks"].get(name)
                        row[f"{name}.peak_error_during_pushes"] = "" if peak is None else peak
                    if sweep.hold:
                        row.update({c: _cell(result.get(c)) for c in HOLD_COLUMNS})
                    if sweep.contact:
                        found = result.get("contact", {})
                        row.update({c: _contact_cell(found.get(c)) for c in CONTACT_COLUMNS})
                    row.update({c: f"{result[c]:.3f}" for c in TIME_COLUMNS})
                    writer.writerow(row)
                    f.flush()
                    rows[sweep.key(combo, controller)] = {k: str(v) for k, v in row.items()}
                    summary["errors"] += result["status"] != "ok"
                    bar.update(result["status"])
            bar.close()
            wall = time.perf_counter() - bar.t0
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    # One row per point, in grid order: earlier error rows replaced by their reruns.
    order = {sweep.key(combo, c): i for i, (combo, c) in enumerate(points)}
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for key in sorted(rows, key=lambda k: order.get(k, len(order))):
            writer.writerow(rows[key])
    summary["wall_s"] = wall
    summary["points_per_minute"] = 60.0 * len(todo) / wall if wall > 0 else 0.0
    summary["maps"] = [str(p) for p in write_maps(sweep, list(rows.values()), out)]
    if sweep.contact:
        summary["contact_by_link"] = contact_summary(list(rows.values()), out)
    if sweep.hold:
        summary["outcomes"] = outcome_counts(list(rows.values()))
        summary["maps"].append(str(write_outcome_map(sweep, list(rows.values()), out)))
    return summary


def contact_summary(rows: list[dict], out: Path) -> dict:
    """The summary by link of a contact campaign's ok rows, also written to
    out/contact_by_link.json."""
    from drake_prioctl.analysis.contact_metrics import summary_by_link

    found = []
    for row in rows:
        if row.get("status") != "ok" or not row.get("contact.true_link"):
            continue
        value = {c.split(".", 1)[1]: row.get(c, "") for c in CONTACT_COLUMNS}
        for key in ("point_error_m", "force_error_rel", "fit_residual"):
            value[key] = float(value[key]) if value[key] not in ("", "None") else None
        for key in ("ambiguous", "truth_in_candidates"):
            value[key] = value[key] == "True"
        value["missed"] = value["point_error_m"] is None  # no contact found during the push
        found.append(value)
    summary = summary_by_link(found)
    (out / "contact_by_link.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


__all__ = ["Sweep", "load_sweep", "make_client", "read_results", "run_point", "run_sweep"]
