"""`sweep` on Dask: a LocalCluster, an external scheduler and worker, resuming, failed points."""

import csv
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drake_prioctl.errors import ConfigError
from drake_prioctl.sweep import load_sweep, run_sweep

SCENARIO = """\
name: short_push
robot: lwr4plus
duration: 1.0
levels:
  - tasks:
      - {name: flange_xyz, kind: position, frame: flange, axes: xyz, kp: [900.0], kd: [60.0]}
nullspace: {stiffness: [30.0], damping: 6.0}
observer: {gain: 150.0}
pushes:
  - {body: lwr_4_link, point: [0.0, 0.0, 0.1], force: [0.0, 15.0, 0.0], start: 0.05, end: 0.3,
     ramp: 0.05}
"""


def _write(tmp_path: Path, grid: str, controllers: str = "[prioritized]") -> Path:
    (tmp_path / "short_push.yaml").write_text(SCENARIO)
    path = tmp_path / "sweep.yaml"
    path.write_text(
        f"scenario: short_push.yaml\nduration: 0.3\ncontrollers: {controllers}\ngrid:\n{grid}"
    )
    return path


def _rows(out: Path) -> list[dict]:
    with (out / "results.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def test_four_points_on_a_local_cluster_then_resume(tmp_path):
    """Four points on a 2-worker LocalCluster: four ok rows with the issue's columns, a larger
    push gives a larger error, the map is drawn, and a second run skips every point."""
    sweep = load_sweep(
        _write(
            tmp_path,
            "  pushes[0].force: [[0.0, 10.0, 0.0], [0.0, 30.0, 0.0]]\n"
            "  pushes[0].body: [lwr_4_link, lwr_6_link]\n",
        )
    )
    out = tmp_path / "out"
    summary = run_sweep(sweep, out, workers=2)
    assert (summary["run"], summary["errors"], summary["workers"]) == (4, 0, 2)
    assert summary["points_per_minute"] > 0
    rows = _rows(out)
    assert list(rows[0]) == [
        "pushes[0].force",
        "pushes[0].body",
        "controller",
        "status",
        "error",
        "flange_xyz.peak_error_during_pushes",
        "point_wall_s",
        "simulation_wall_s",
    ]
    assert [r["status"] for r in rows] == ["ok"] * 4
    peak = {(r["pushes[0].force"], r["pushes[0].body"]): float(r[list(r)[5]]) for r in rows}
    for body in ("lwr_4_link", "lwr_6_link"):
        assert 0 < peak[("[0.0, 10.0, 0.0]", body)] < peak[("[0.0, 30.0, 0.0]", body)]
    assert (out / "map_flange_xyz.png").stat().st_size > 1000
    before = (out / "results.csv").read_text()
    again = run_sweep(sweep, out, workers=2)
    assert (again["run"], again["skipped"]) == (0, 4)
    assert (out / "results.csv").read_text() == before


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def dask_processes():
    """A `dask scheduler` and one `dask worker` as separate processes on 127.0.0.1; stopped
    (and waited for) after the test. Yields the scheduler address."""
    dask = str(Path(sys.executable).with_name("dask"))
    address = f"tcp://127.0.0.1:{_free_port()}"
    port = address.rsplit(":", 1)[1]
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--host", "127.0.0.1", "--port", port, "--no-dashboard"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    worker = subprocess.Popen(
        [dask, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        from dask.distributed import Client

        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(address, timeout="2s") as client:
                    client.wait_for_workers(1, timeout=max(1.0, deadline - time.monotonic()))
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)
        yield address
    finally:
        for process in (worker, scheduler):
            process.terminate()
        for process in (worker, scheduler):
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def test_external_scheduler_and_an_invalid_point(tmp_path, dask_processes):
    """Against a scheduler and a worker the test started: the valid point is ok, and the point
    whose scenario is invalid (no such body) is an error row that names the field; the sweep
    still finishes."""
    sweep = load_sweep(_write(tmp_path, "  pushes[0].body: [lwr_4_link, lwr_9_link]\n"))
    out = tmp_path / "out"
    summary = run_sweep(sweep, out, scheduler=dask_processes)
    assert (summary["run"], summary["errors"], summary["workers"]) == (2, 1, 1)
    ok, bad = _rows(out)
    assert ok["status"] == "ok" and float(ok["flange_xyz.peak_error_during_pushes"]) > 0
    assert bad["pushes[0].body"] == "lwr_9_link" and bad["status"] == "error"
    assert "pushes[0].body" in bad["error"] and "lwr_9_link" in bad["error"]
    assert bad["flange_xyz.peak_error_during_pushes"] == ""


@pytest.mark.parametrize(
    "text, field",
    [
        ("scenario: case3\ngrid: {observer.gain: [50]}\nwhat: 1\n", "what"),
        ("scenario: case3\ngrid: {}\n", "grid"),
        ("scenario: case3\ngrid: {observer.gain: []}\n", "grid['observer.gain']"),
        ("scenario: case3\ngrid: {observer.gain: [50]}\ncontrollers: [ocs]\n", "controllers"),
        ("scenario: case3\ngrid: {observer.gain: [50]}\nduration: -1\n", "duration"),
        ("scenario: case9\ngrid: {observer.gain: [50]}\n", "scenario"),
        (
            "scenario: case3\ngrid: {'observer.gain, observer.compensate': [[50, true], [50]]}\n",
            "grid['observer.gain, observer.compensate']",
        ),
        ("scenario: case3\ngrid: {observer.gain: [50]}\nhold: {levle: 1}\n", "hold.levle"),
        ("scenario: case3\ngrid: {observer.gain: [50]}\nhold: {level: 3}\n", "hold.level"),
        ("scenario: case3\ngrid: {observer.gain: [50]}\nhold: {after: -1}\n", "hold.after"),
    ],
)
def test_bad_sweep_files(tmp_path, text, field):
    """A bad SWEEP.yaml is a ConfigError naming the key, before any worker starts."""
    path = tmp_path / "sweep.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    assert info.value.field == field


def test_hold_sweep_judges_each_point(tmp_path):
    """A sweep with `hold` and a joined gain key: each point's gains are set together, each
    row has its outcome, and the outcome map is drawn."""
    (tmp_path / "short_push.yaml").write_text(SCENARIO)
    path = tmp_path / "sweep.yaml"
    path.write_text(
        "scenario: short_push.yaml\nduration: 0.3\n"
        "hold: {level: 1, after: 0.1, tolerance: 0.001, catch_within: 0.1}\n"
        "grid:\n  levels[0].tasks[0].kp, levels[0].tasks[0].kd:\n"
        "    - [[900.0], [60.0]]\n    - [[1600.0], [80.0]]\n"
    )
    out = tmp_path / "out"
    summary = run_sweep(load_sweep(path), out, workers=2)
    assert summary["outcomes"] == {"holds": 2}
    rows = _rows(out)
    assert [r["levels[0].tasks[0].kp, levels[0].tasks[0].kd"] for r in rows] == [
        "[[900.0], [60.0]]",
        "[[1600.0], [80.0]]",
    ]
    assert all(r["outcome"] == "holds" and float(r["peak_error_after"]) < 1e-3 for r in rows)
    assert (out / "map_outcome.png").is_file()
