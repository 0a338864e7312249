"""The pre-flight check as a user meets it: every shipped scenario passes and prints its table;
a loop beyond its sampled boundary is refused by run and sweep before simulating, with one line
per failing field, its bound and a value that would pass."""

import time

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed

import drake_prioctl.builder as builder_module
from drake_prioctl.builder import build_scenario
from drake_prioctl.check import CheckFailed, check_scenario, format_report, refuse_unchecked
from drake_prioctl.check.assess import describe, sampling_of
from drake_prioctl.check.sampled import boundary, second_order_loop, spectrum
from drake_prioctl.cli import main
from drake_prioctl.errors import ConfigError
from drake_prioctl.overrides import apply_overrides
from drake_prioctl.scenarios import load_scenario, resolved, scenario_names
from drake_prioctl.sweep import run_point

KP = "levels[0].tasks[0].kp"


@pytest.mark.parametrize("name", scenario_names())
def test_every_shipped_scenario_passes_quickly(name):
    """Each shipped scenario passes the check, within 2 s, and its table names every task."""
    start = time.perf_counter()
    report = check_scenario(load_scenario(name))
    assert time.perf_counter() - start < 2.0
    assert report.passed, format_report(report)
    text = format_report(report)
    for level in load_scenario(name).levels:
        for task in level.tasks:
            assert task.name in text
    assert text.splitlines()[-1].startswith(f"{report.scenario}: passes")


def _position_boundary(scenario) -> float:
    """The predicted kp boundary of level 1's first task, recomputed from the check's model."""
    s = resolved(scenario)
    kd = s.levels[0].tasks[0].kd[0]
    samp = sampling_of(s)
    return boundary(lambda g: spectrum(second_order_loop(g, kd, samp)).radius, 900.0)


def test_ten_percent_past_the_boundary_is_refused_before_simulating(tmp_path, capsys):
    """Case III's twin with level 1's kp 10 % past its predicted boundary: `run` exits 2 with
    one line naming the field, the bound and a value that passes, and writes nothing; 10 %
    inside, the check passes (the slow validation test runs it)."""
    base = load_scenario("case3_real")
    b = _position_boundary(base)
    assert b == pytest.approx(2.04e4, rel=0.01)
    out = tmp_path / "out"
    code = main(["run", "case3_real", "--set", f"{KP}=[{1.1 * b}]", "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"drake-prioctl: error: {KP}: got")
    assert "at most 2.04e+04" in err and "1 tick of command delay" in err and "e.g." in err
    assert not out.exists() or not any(out.iterdir())
    assert check_scenario(apply_overrides(base, [(KP, [0.9 * b])])).passed


def test_the_passing_value_passes():
    """Every failing line's "e.g." value passes the check when written into the scenario."""
    for name, path, value in (
        ("case3", KP, [5e6]),
        ("case1", KP, [0.2]),
        ("case3", "nullspace.stiffness", [1e7]),
        ("case3_real", "levels[0].tasks[0].kd", [900.0]),
    ):
        s = apply_overrides(load_scenario(name), [(path, value)])
        with pytest.raises(CheckFailed) as info:
            refuse_unchecked(s)
        (item,) = info.value.report.failures
        assert item.field == path and len(info.value.lines) == 1
        assert check_scenario(apply_overrides(s, [(path, item.passing)])).passed


def test_both_gains_when_neither_alone_helps():
    """With four ticks of delay at 16x Case III's stiffness no kp alone and no kd alone is
    stable: both are named, each with a value, and together they pass."""
    s = apply_overrides(
        load_scenario("case3_real"),
        [(KP, [14400.0]), ("levels[0].tasks[0].kd", [240.0]), ("sensing.command_delay_ticks", 4)],
    )
    with pytest.raises(CheckFailed) as info:
        refuse_unchecked(s)
    kp_item, kd_item = info.value.report.failures
    assert (kp_item.field, kd_item.field) == (KP, "levels[0].tasks[0].kd")
    fixed = [(KP, kp_item.passing), ("levels[0].tasks[0].kd", kd_item.passing)]
    assert check_scenario(apply_overrides(s, fixed)).passed


def test_case_one_force_loop():
    """Case I's force loop as the issue derives it: in contact K_fd K_fp = 4.0 > K_fi = 2.0; the
    approach's K_fd = 15 would give 1.5 < 2.0 (why kd_contact); without kd_contact the check
    refuses the scenario on Routh–Hurwitz, naming kd; held, K_fp is bounded near 2/Λ_zz."""
    report = check_scenario(load_scenario("case1"))
    force = [i for i in report.items if i.name == "tip_force_z"]
    assert "K_fd K_fp = 4 > K_fi = 2" in force[0].continuous
    assert "1.5 < K_fi = 2" in force[1].continuous and force[1].status == "note"
    held = force[2]
    assert held.bound == "K_fp < 0.125" and held.limit == pytest.approx(0.1255, rel=1e-3)
    s = apply_overrides(load_scenario("case1"), [("levels[0].tasks[0].kd_contact", [])])
    with pytest.raises(CheckFailed) as info:
        refuse_unchecked(s)
    assert info.value.report.failures[0].field == "levels[0].tasks[0].kd"
    assert "K_fd above 20" in str(info.value)


def test_check_command(capsys):
    """`check` prints the table and the verdict (exit 0), or the failing lines too (exit 2)."""
    assert main(["check", "case1"]) == 0
    out = capsys.readouterr().out
    assert "tip_force_z" in out and "case1: passes the pre-flight check" in out
    assert main(["check", "case3", "--set", f"{KP}=[5e6]"]) == 2
    captured = capsys.readouterr()
    assert "FAILS" in captured.out and captured.err.count("\n") == 1
    assert main(["check", "case1", "--robot", "iiwa14"]) == 0


def test_unchecked_runs_with_a_warning(tmp_path, capsys):
    """`run --unchecked` simulates a refused scenario, with a warning saying what fails."""
    out = tmp_path / "out"
    args = ["run", "case3", "--set", f"{KP}=[5e6]", "--duration", "0.01", "--out", str(out)]
    assert main([*args, "--unchecked", "--no-wait"]) == 0
    err = capsys.readouterr().err
    assert "--unchecked" in err and f"would refuse {KP}" in err
    assert (out / "metrics.json").is_file()


def test_a_sweep_reports_an_unstable_point_as_refused():
    """A sweep point beyond the boundary has the outcome "refused" (not simulated)."""
    scenario_yaml = yaml_dump_typed(load_scenario("case3"))
    hold = {"level": 1, "after": 0.1, "tolerance": 1e-3, "catch_within": 0.1}
    result = run_point(scenario_yaml, [[KP, [5e6]]], "prioritized", 0.05, hold)
    assert result["outcome"] == "refused" and KP in result["error"]
    assert result["simulation_wall_s"] == 0.0


def test_sampling_follows_the_scenario():
    """The loop is sampled as the scenario runs: its delay (jitter at its worst), whether it
    reads a sampled measurement, its velocity filter and the observer's discretisation."""
    s = resolved(load_scenario("case3_real"))
    samp = sampling_of(s)
    assert (samp.delay, samp.measured, samp.trapezoidal) == (1, True, True)
    assert samp.velocity_pole == pytest.approx(np.exp(-2 * np.pi * 50 * 1e-3))
    s.sensing.command_jitter_ticks = 2
    assert sampling_of(s).delay == 3 and "2 of jitter" in describe(s)
    ideal = sampling_of(resolved(load_scenario("case3")))
    assert (ideal.delay, ideal.measured, ideal.velocity_pole) == (0, False, 0.0)


def test_binary_garbage_is_one_line(tmp_path, capsys):
    """A file of binary garbage is one error line with exit 2, not a UnicodeDecodeError."""
    path = tmp_path / "garbage.yaml"
    path.write_bytes(bytes(range(256)) * 8)
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "not UTF-8" in err


def test_numbers_print_plain(tmp_path, capsys):
    """Values print as plain numbers, never np.float64(...)."""
    path = tmp_path / "short.yaml"
    path.write_text(
        "levels:\n  - tasks:\n      - {kind: position, frame: flange, target: [0.0, 0.0]}\n"
    )
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "[0.0, 0.0]" in err and "np.float64" not in err
    assert "np.float64" not in str(ConfigError("x", [np.float64(1.5)], "y"))


def test_scene_errors_come_before_the_controller_is_built(monkeypatch):
    """A panel through the arm is refused before the controller (and its kernels' compile):
    on a cold cache no compile notice precedes the error line."""

    def no_controller(*args, **kwargs):
        raise AssertionError("the controller was built before the scene was checked")

    monkeypatch.setattr(builder_module, "make_controller", no_controller)
    s = load_scenario("case3")
    s.environment[0].position = [-0.5, 0.0, 0.4]
    s.environment[0].size = [0.3, 0.3, 0.3]
    with pytest.raises(ConfigError, match=r"environment\[0\]"):
        build_scenario(s)


def test_dependent_tasks_are_refused():
    """Two copies of one task in a level have no rank anywhere: the check names the level
    (a singular start alone, leave_singular's, passes)."""
    s = load_scenario("case3")
    s.levels[0].tasks[0].axes = "xy"
    twin = s.levels[0].tasks[0].__class__(**{**vars(s.levels[0].tasks[0]), "name": "again"})
    s.levels[0].tasks.append(twin)
    with pytest.raises(CheckFailed) as info:
        refuse_unchecked(s)
    assert info.value.report.failures[0].field == "levels[0]"
    assert check_scenario(load_scenario("leave_singular")).passed
