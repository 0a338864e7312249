"""The drake-prioctl command line."""

import importlib.metadata
import importlib.util
import json
from pathlib import Path

import pytest

from drake_prioctl.cli import main
from drake_prioctl.robots.description import shipped_names
from drake_prioctl.scenarios import load_scenario, scenario_names


def _has_arms() -> bool:
    """example-robot-data and trimesh, the `[arms]` extra, are installed."""
    try:
        importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        return False
    return importlib.util.find_spec("trimesh") is not None


#: The scenarios on the third-party arms need the `[arms]` extra; the others never do.
SCENARIOS = [
    pytest.param(
        name,
        marks=pytest.mark.skipif(not _has_arms(), reason="needs pip install -e '.[arms]'"),
    )
    if load_scenario(name).robot in set(shipped_names()) - {"lwr4plus", "iiwa14"}
    else name
    for name in scenario_names()
]

REQUIRED = {
    "scenario",
    "observer",
    "duration_s",
    "wall_s",
    "real_time_factor",
    "controller_tick_us_median",
    "tasks",
    "observer_estimate",
    "nullspace",
    "priority_audit",
}


def test_run_writes_metrics_and_log(tmp_path, capsys):
    """`run case3` writes metrics.json with the documented keys, and log.npz."""
    out = tmp_path / "run"
    assert main(["run", "case3", "--duration", "0.2", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert REQUIRED <= set(metrics)
    assert metrics["observer"] is True and metrics["duration_s"] > 0.19
    for task in metrics["tasks"]:
        assert {
            "name",
            "level",
            "kind",
            "units",
            "peak_error",
            "peak_error_during_pushes",
            "rms_error",
        } <= set(task)
    assert {"peak_joint_deflection", "final_joint_error"} <= set(metrics["nullspace"])
    assert {"eq13_max_residual", "eq14_max_residual"} <= set(metrics["priority_audit"])
    assert (out / "log.npz").exists()
    assert "ee_xyz" in capsys.readouterr().out


def test_run_without_observer(tmp_path):
    """`--no-observer` switches the compensation off and says so in metrics.json."""
    out = tmp_path / "off"
    assert main(["run", "case3", "--no-observer", "--duration", "0.05", "--out", str(out)]) == 0
    assert json.loads((out / "metrics.json").read_text())["observer"] is False


def test_diagram_command(tmp_path):
    """`diagram case3` writes a graphviz file naming every controller system."""
    assert main(["diagram", "case3", "--out", str(tmp_path)]) == 0
    dot = (tmp_path / "case3.dot").read_text()
    for name in ("hierarchy", "level_1", "level_2", "nullspace", "observer", "torque_sum"):
        assert f"name={name}" in dot


@pytest.mark.parametrize("name", SCENARIOS)
def test_committed_diagram_matches_code(tmp_path, name):
    """diagrams/<case>.dot is what the code generates (regenerate with `make diagrams`)."""
    assert main(["diagram", name, "--out", str(tmp_path)]) == 0
    committed = Path(__file__).resolve().parent.parent / "diagrams" / f"{name}.dot"
    assert committed.read_text() == (tmp_path / f"{name}.dot").read_text()
