"""`compare SCENARIO --controllers a,b,...`: the table, the figure and compare.json."""

import json

import pytest

from drake_prioctl.cli import main, parse_controllers
from drake_prioctl.errors import ConfigError

EARLY_PUSH = [
    "--set",
    "pushes[1].start=0.05",
    "--set",
    "pushes[1].end=0.3",
    "--set",
    "pushes[1].ramp=0.05",
    "--duration",
    "0.3",
]


def test_compare_controllers_writes_table_figure_and_json(tmp_path, capsys):
    """Two controllers on Case III with its flange push moved early: compare.json holds both
    peaks per task and the baseline's ratio to ours (> 5 on level 1), the figure and each run's
    folder exist, and the printed table names both."""
    out = tmp_path / "cmp"
    argv = ["compare", "case3", "--controllers", "prioritized,osc", "--out", str(out)]
    assert main(argv + EARLY_PUSH) == 0
    data = json.loads((out / "compare.json").read_text())
    assert data["reference"] == "prioritized"
    assert [row["task"] for row in data["tasks"]] == ["ee_xyz", "wrist_xy"]
    level1 = data["tasks"][0]
    assert set(level1["peak_error_during_pushes"]) == {"prioritized", "osc"}
    assert level1["ratio_to_reference"]["prioritized"] == 1.0
    assert level1["ratio_to_reference"]["osc"] > 5.0
    assert (out / "compare_controllers.png").stat().st_size > 1000
    for name in ("prioritized", "osc"):
        assert json.loads((out / name / "metrics.json").read_text())["controller"] == name
    printed = capsys.readouterr().out
    assert "ratio = controller / prioritized" in printed and "ee_xyz" in printed


def test_controller_lists_and_flags_are_checked(capsys):
    """Unknown or repeated names in --controllers, and a baseline given to the with/without
    observer comparison, are errors naming the flag (exit 2, nothing simulated)."""
    assert parse_controllers("prioritized, osc") == ["prioritized", "osc"]
    for bad in ("prioritized,oscc", "osc,osc", ""):
        with pytest.raises(ConfigError, match="--controllers"):
            parse_controllers(bad)
    assert main(["compare", "case3", "--controller", "osc", "--duration", "0.1"]) == 2
    assert "--controller: got 'osc'" in capsys.readouterr().err
