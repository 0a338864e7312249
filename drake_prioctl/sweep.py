"""Robustness sweeps on Dask: every combination of a grid of `--set` values, for each controller.

A SWEEP.yaml names a scenario (shipped name or file), a `grid` mapping `--set` paths to lists of
values, and optionally `controllers` and `duration`. Each combination and controller is one
point, simulated on a Dask worker (`run_point`); the results go to DIR/results.csv, one row
per point as it completes, and DIR/map_<task>.png draws the peak task error over the first two
grid axes with more than one value, one panel per controller.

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

from pydrake.common.yaml import yaml_dump_typed, yaml_load, yaml_load_typed

from drake_prioctl.baselines import CONTROLLERS
from drake_prioctl.errors import ConfigError
from drake_prioctl.overrides import apply_overrides, parse_path
from drake_prioctl.scenarios import Scenario, load_scenario, resolved

SWEEP_KEYS = ("scenario", "grid", "controllers", "duration")
FIXED_COLUMNS = ("controller", "status", "error")
#: Columns after the task peaks: the worker's time for the point and its simulation's.
TIME_COLUMNS = ("point_wall_s", "simulation_wall_s")
_KIND_UNITS = {"position": "m", "orientation": "rad", "force": "N"}


def value_text(value) -> str:
    """A grid value as one CSV cell: `[0, 10, 0]`, `lwr_4_link`, `20.0`."""
    return value if isinstance(value, str) else json.dumps(value)


class Sweep:
    """A validated SWEEP.yaml: the base scenario, the grid, the controllers and the duration.

    Args:
        scenario: the base scenario (loaded).
        grid: `--set` path → values, in the file's order.
        controllers: the controllers of every point.
        duration: simulated time of each point [s]; None keeps the scenario's.
    """

    def __init__(self, *, scenario: Scenario, grid: dict, controllers: list[str], duration):
        self.scenario = scenario
        self.grid = grid
        self.controllers = controllers
        self.duration = duration
        self.paths = list(grid)
        #: Each task's kind, by name, in level order.
        self.kinds = {t.name: t.kind for level in resolved(scenario).levels for t in level.tasks}
        self.tasks = list(self.kinds)

    def columns(self) -> list[str]:
        peaks = [f"{name}.peak_error_during_pushes" for name in self.tasks]
        return [*self.paths, *FIXED_COLUMNS, *peaks, *TIME_COLUMNS]

    def points(self) -> list[tuple[tuple, str]]:
        """Every (combination of grid values, controller)."""
        combos = itertools.product(*(self.grid[p] for p in self.paths))
        return [(combo, c) for combo in combos for c in self.controllers]

    def key(self, combo, controller: str) -> tuple[str, ...]:
        return (*(value_text(v) for v in combo), controller)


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
        parse_path(str(p))
        if not isinstance(values, list) or not values:
            raise ConfigError(f"grid[{p!r}]", values, "a non-empty list of values")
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
    return Sweep(
        scenario=scenario,
        grid={str(p): v for p, v in grid.items()},
        controllers=list(controllers),
        duration=None if duration is None else float(duration),
    )


def run_point(scenario_yaml: str, assignments: list, controller: str, duration) -> dict:
    """One point on a worker: the scenario with the grid values set, simulated without output.

    Returns {"status", "error", "tasks": {name: peak during pushes}, timings}; an exception of
    any kind (an invalid value, a diverged run) is returned as status "error" with its message,
    so the sweep goes on.
    """
    from drake_prioctl.run import simulate

    t0 = time.perf_counter()
    try:
        scenario = yaml_load_typed(schema=Scenario, data=scenario_yaml)
        scenario = apply_overrides(scenario, [tuple(a) for a in assignments])
        metrics, _ = simulate(
            scenario, duration=duration, controller=controller, figures=False, replay=False
        )
    except Exception as e:  # recorded in results.csv; the sweep goes on
        return _error_result(e, time.perf_counter() - t0)
    return {
        "status": "ok",
        "error": "",
        "tasks": {t["name"]: t["peak_error_during_pushes"] for t in metrics["tasks"]},
        "point_wall_s": time.perf_counter() - t0,
        "simulation_wall_s": metrics["wall_s"],
    }


def _error_result(error: Exception, wall: float) -> dict:
    """A point that failed, as run_point reports it."""
    return {
        "status": "error",
        "error": f"{type(error).__name__}: {error}".replace("\n", " "),
        "tasks": {},
        "point_wall_s": wall,
        "simulation_wall_s": 0.0,
    }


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
                assignments = [[p, v] for p, v in zip(sweep.paths, combo, strict=True)]
                future = client.submit(
                    run_point, scenario_yaml, assignments, controller, sweep.duration, pure=False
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
    return summary


def map_axes(sweep: Sweep) -> list[str]:
    """The grid paths a map is drawn over: the first two with more than one value."""
    return [p for p in sweep.paths if len(sweep.grid[p]) > 1][:2]


def write_maps(sweep: Sweep, rows: list[dict], out: Path) -> list[Path]:
    """map_<task>.png: log10 of the peak error over two grid axes (the worst over any other
    axis), one panel per controller; failed points are left blank."""
    import numpy as np

    from drake_prioctl.comparison import DISPLAY_UNITS
    from drake_prioctl.figures import plt

    axes = map_axes(sweep)
    if not axes:
        return []
    if len(axes) == 1:
        axes = [axes[0], None]
    labels = [[value_text(v) for v in sweep.grid[a]] if a else [""] for a in axes]
    written = []
    for name in sweep.tasks:
        scale, unit = DISPLAY_UNITS[_KIND_UNITS[sweep.kinds[name]]]
        grids = {}
        for c in sweep.controllers:
            grid = np.full((len(labels[0]), len(labels[1])), np.nan)
            for row in rows:
                value = row.get(f"{name}.peak_error_during_pushes", "")
                if row["controller"] != c or row["status"] != "ok" or value == "":
                    continue
                i = labels[0].index(row[axes[0]])
                j = labels[1].index(row[axes[1]]) if axes[1] else 0
                grid[i, j] = np.fmax(grid[i, j], float(value) * scale)
            grids[c] = grid
        finite = np.concatenate([g[np.isfinite(g) & (g > 0)] for g in grids.values()])
        lo, hi = (np.log10(finite.min()), np.log10(finite.max())) if finite.size else (-3.0, 0.0)
        fig, panels = plt.subplots(
            1,
            len(grids),
            figsize=(
                1.0 + 0.55 * len(labels[1]) * len(grids) + 1.5 * len(grids),
                1.2 + 0.45 * len(labels[0]),
            ),
            squeeze=False,
            layout="constrained",
        )
        for ax, (c, grid) in zip(panels[0], grids.items(), strict=True):
            image = ax.imshow(
                np.log10(np.where(grid > 0, grid, np.nan)),
                vmin=lo,
                vmax=hi,
                cmap="viridis",
                aspect="auto",
            )
            for (i, j), value in np.ndenumerate(grid):
                if np.isfinite(value):
                    bright = hi > lo and (np.log10(value) - lo) / (hi - lo) > 0.6
                    colour = "k" if bright else "w"
                    ax.text(
                        j, i, f"{value:.2g}", ha="center", va="center", fontsize=6, color=colour
                    )
            ax.set_title(c, fontsize=9)
            ax.set_yticks(range(len(labels[0])), labels[0], fontsize=7)
            ax.set_xticks(range(len(labels[1])), labels[1], fontsize=6, rotation=60)
            ax.set_ylabel(axes[0], fontsize=8)
            ax.set_xlabel(axes[1] or "", fontsize=8)
        fig.colorbar(image, ax=panels[0].tolist(), label=f"log10 peak error [{unit}]")
        path = out / f"map_{name}.png"
        fig.suptitle(f"{sweep.scenario.name}: {name}, peak error during the pushes")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


__all__ = ["Sweep", "load_sweep", "make_client", "read_results", "run_point", "run_sweep"]
