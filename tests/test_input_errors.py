"""Every class of malformed scenario is refused before simulating: exit 2, one line on stderr
naming the full field path and the value (and, for a file, the line)."""

import pytest

from drake_prioctl.cli import main
from drake_prioctl.scenarios import load_scenario

#: A minimal valid scenario (the README's); each case below changes one thing in it.
GOOD = """\
name: probe
robot: lwr4plus
duration: 0.05
levels:
  - tasks:
      - {name: flange_xyz, kind: position, frame: flange, axes: xyz, kp: [900.0], kd: [60.0]}
nullspace: {stiffness: [30.0], damping: 6.0}
observer: {gain: 150.0}
pushes:
  - {body: lwr_4_link, point: [0.0, 0.0, 0.1], force: [0.0, 15.0, 0.0], start: 0.5, end: 1.5}
"""
TASK = "{name: flange_xyz, kind: position, frame: flange, axes: xyz, kp: [900.0], kd: [60.0]}"


def _refused(tmp_path, capsys, text: str, *expected: str, extra=()) -> str:
    """Run `text` as a scenario file; assert exit 2, one stderr line holding `expected`, and
    that nothing was simulated (no metrics.json)."""
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    for piece in expected:
        assert piece in err, err
    assert "Traceback" not in err
    assert not (out / "metrics.json").exists()
    return err


def test_the_probe_itself_runs(tmp_path, capsys):
    """The unchanged probe scenario runs, so each refusal below is due to its one change."""
    path = tmp_path / "good.yaml"
    path.write_text(GOOD)
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 0


@pytest.mark.parametrize(
    ("old", "new", "field", "value"),
    [
        ("duration: 0.05", "duration: ten", "bad.yaml:3: duration", "'ten'"),
        ("kp: [900.0]", "kp: stiff", "levels[0].tasks[0].kp", "'stiff'"),
        ("kp: [900.0]", "kp: [900.0, fast]", "levels[0].tasks[0].kp[1]", "'fast'"),
        ("damping: 6.0", "damping: [6.0]", "nullspace.damping", "'a list'"),
        ("observer: {gain: 150.0}", "observer: yes", "observer", "'yes'"),
    ],
)
def test_type_errors_name_the_field(tmp_path, capsys, old, new, field, value):
    """A value of the wrong type names its full path, its line and the value as written."""
    _refused(tmp_path, capsys, GOOD.replace(old, new), field, value)


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("kp: [900.0]", "kp: 900.0", "levels[0].tasks[0].kp"),  # scalar for a list
        ("stiffness: [30.0]", "stiffness: {joint: 30.0}", "nullspace.stiffness"),  # mapping
        ("levels:\n  - tasks:", "levels:\n  - tasks: {a: 1}\n    x:", "levels[0].tasks"),
        ("stiffness: [30.0]", "stiffness: null", "nullspace.stiffness"),  # null
        ("kd: [60.0]", "kd: ", "levels[0].tasks[0].kd"),  # empty, i.e. null
    ],
)
def test_scalars_mappings_and_nulls_where_lists_belong(tmp_path, capsys, old, new, field):
    """A scalar, a mapping or a null where a list belongs is refused by its path."""
    err = _refused(tmp_path, capsys, GOOD.replace(old, new), field)
    assert "a list" in err


def test_unknown_key_has_path_line_and_suggestion(tmp_path, capsys):
    """An unknown key gives its full path, its line and the closest field."""
    text = GOOD.replace("kd: [60.0]}", "kd: [60.0], kdd: [1.0]}")
    _refused(tmp_path, capsys, text, "bad.yaml:6:", "levels[0].tasks[0].kdd", "did you mean 'kd'")
    text = GOOD.replace("observer: {gain: 150.0}", "observer:\n  gian: 150.0")
    _refused(tmp_path, capsys, text, "bad.yaml:9:", "observer.gian", "did you mean 'gain'")


def test_yaml_syntax_error_is_one_line_with_file_line_column(tmp_path, capsys):
    """A YAML syntax error is one line: file, line and column, the problem."""
    text = GOOD.replace("force: [0.0, 15.0, 0.0]", "force: [0.0, 15.0, 0.0")
    _refused(tmp_path, capsys, text, "bad.yaml:10:", "YAML syntax")


def test_duplicate_yaml_keys(tmp_path, capsys):
    """A key written twice is refused (the last would silently win), with both lines."""
    text = GOOD + "observer: {gain: 50.0}\n"
    _refused(tmp_path, capsys, text, "bad.yaml:11:", "observer", "line 8")
    text = GOOD.replace("kp: [900.0]", "kp: [900.0], kp: [100.0]")
    _refused(tmp_path, capsys, text, "levels[0].tasks[0].kp", "each key once")


def test_duplicate_task_names(tmp_path, capsys):
    """Two tasks of one name are refused, within a level and across levels."""
    wrist = "{name: flange_xyz, kind: position, frame: wrist, axes: xy}"
    within = GOOD.replace(TASK, "{name: flange_xyz, kind: position, frame: flange, axes: z}")
    within = within.replace("  - tasks:\n", f"  - tasks:\n      - {wrist}\n", 1)
    _refused(tmp_path, capsys, within, "levels[0].tasks[1].name", "'flange_xyz'", "levels[0]")
    across = GOOD.replace("nullspace:", f"  - tasks:\n      - {wrist}\nnullspace:")
    _refused(tmp_path, capsys, across, "levels[1].tasks[0].name", "levels[0].tasks[0].name")


@pytest.mark.parametrize(
    ("line", "field"),
    [
        ("q_initial: [0.0, 0.5, 0.0, -1.5, 0.0, 1.0, 3.5]\n", "q_initial[6]"),
        ("q_initial: [0.0, 2.5, 0.0, -1.5, 0.0, 1.0, 0.0]\n", "q_initial[1]"),
    ],
)
def test_start_beyond_joint_limits(tmp_path, capsys, line, field):
    """A q_initial joint beyond its limit names the joint, the value and the limits."""
    _refused(tmp_path, capsys, GOOD + line, field, "limits")


def test_target_configuration_beyond_joint_limits(tmp_path, capsys):
    """A nullspace.q_desired joint beyond its limit is refused by its index."""
    text = GOOD.replace("damping: 6.0}", "damping: 6.0, q_desired: [0, 0.5, 0, -1.5, 0, 3, 0]}")
    _refused(tmp_path, capsys, text, "nullspace.q_desired[5]", "limits")


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("kp: [900.0]", "kp: [1e300]", "levels[0].tasks[0].kp"),
        ("kd: [60.0]", "kd: [1e30]", "levels[0].tasks[0].kd"),
        ("stiffness: [30.0]", "stiffness: [1e300]", "nullspace.stiffness"),
        ("damping: 6.0", "damping: 1e300", "nullspace.damping"),
        ("force: [0.0, 15.0, 0.0]", "force: [0.0, 1e30, 0.0]", "pushes[0].force"),
    ],
)
def test_absurd_gains_and_forces(tmp_path, capsys, old, new, field):
    """Gains of 1e300 and a 1e30 N push are refused, the bound stated."""
    _refused(tmp_path, capsys, GOOD.replace(old, new), field, "at most")


@pytest.mark.parametrize(
    ("old", "new", "field", "bound"),
    [
        ("duration: 0.05", "duration: 1e9", "duration", "600"),
        ("duration: 0.05", "duration: 0.05\ntime_step: 1e-300", "time_step", "0.0001"),
        ("duration: 0.05", "duration: 0.05\ntime_step: 0.5", "time_step", "0.01"),
    ],
)
def test_duration_and_time_step_bounds(tmp_path, capsys, old, new, field, bound):
    """A run that would never finish is refused, with the sane range in the message."""
    _refused(tmp_path, capsys, GOOD.replace(old, new), field, bound)


def test_set_errors_name_the_field(tmp_path, capsys):
    """--set values of the wrong type name the field path too (no line: there is no file)."""
    path = tmp_path / "good.yaml"
    path.write_text(GOOD)
    for assignment, field in (
        ("duration=ten", "duration"),
        ("levels[0].tasks[0].kp=stiff", "levels[0].tasks[0].kp"),
        ("observer.gain=null", "observer.gain"),
    ):
        out = tmp_path / "o"
        assert main(["run", str(path), "--set", assignment, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"--set: {field}:" in err, err


def test_anchors_and_merge_keys_are_checked_too(tmp_path, capsys):
    """A YAML merge key (<<: *anchor) is read as the fields it merges: a valid one passes the
    check, a bad field inside the merged mapping is still refused by its path."""
    from drake_prioctl.scenarios import Scenario
    from drake_prioctl.schema_check import check_yaml

    good = "observer_defaults: &obs {gain: 150.0}\n" + GOOD.replace(
        "observer: {gain: 150.0}", "observer: {<<: *obs, compensate: true}"
    )
    # observer_defaults is not a Scenario field, so only the merge inside observer is valid:
    with pytest.raises(Exception, match="observer_defaults"):
        check_yaml(good, Scenario, source="x.yaml")
    merged = GOOD.replace(
        "observer: {gain: 150.0}",
        "observer: {<<: [{gain: 150.0}], compensate: true}",
    )
    check_yaml(merged, Scenario, source="x.yaml")
    path = tmp_path / "merged.yaml"
    path.write_text(merged)
    assert load_scenario(str(path)).observer.gain == 150.0  # Drake's reader merges it too
    bad = GOOD.replace("observer: {gain: 150.0}", "observer: {<<: {gian: 150.0}}")
    _refused(tmp_path, capsys, bad, "observer.gian", "did you mean 'gain'")
