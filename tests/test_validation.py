"""Bad input: a clear error naming the field, the value and what was expected, before simulating."""

import copy

import pytest

from drake_prioctl.builder import build_scenario
from drake_prioctl.cli import main
from drake_prioctl.errors import ConfigError, HierarchyError
from drake_prioctl.run import simulate
from drake_prioctl.scenario_world import PushConfig
from drake_prioctl.scenarios import LevelConfig, TaskConfig, load_scenario


@pytest.fixture
def case3():
    return load_scenario("case3")


def _expect(scenario, field: str, value_text: str | None = None, error=ConfigError):
    with pytest.raises(error) as info:
        build_scenario(scenario)
    message = str(info.value)
    assert field in message, message
    if value_text is not None:
        assert value_text in message, message
    return message


def test_unknown_robot(case3):
    """An unknown robot names the field and the robots that exist."""
    case3.robot = "ur10"
    message = _expect(case3, "robot", "'ur10'")
    assert "lwr4plus" in message and "iiwa14" in message


def test_unknown_frame(case3):
    """An unknown task frame names the task's place and lists frames."""
    case3.levels[1].tasks[0].frame = "lwr_5_lnk"
    message = _expect(case3, "levels[1].tasks[0].frame", "lwr_5_lnk")
    assert "lwr_5_link" in message


def test_unknown_push_body(case3):
    """An unknown pushed body names the push."""
    case3.pushes[2].body = "elbow"
    _expect(case3, "pushes[2].body", "elbow")


def test_wrong_vector_lengths(case3):
    """Vectors of the wrong length name the field and the expected length."""
    bad = copy.deepcopy(case3)
    bad.q_initial = [0.0, 0.5]
    _expect(bad, "q_initial", "7 finite numbers")
    bad = copy.deepcopy(case3)
    bad.pushes[0].force = [1.0, 2.0]
    _expect(bad, "pushes[0].force")
    bad = copy.deepcopy(case3)
    bad.levels[0].tasks[0].kp = [100.0, 200.0]
    _expect(bad, "levels[0].tasks[0].kp")
    bad = copy.deepcopy(case3)
    bad.nullspace.stiffness = [1.0, 2.0, 3.0]
    _expect(bad, "nullspace.stiffness")


def test_no_null_space_left(case3):
    """Task dimensions that use every joint are refused: a null space must remain."""
    case3.levels.append(
        LevelConfig(tasks=[TaskConfig(kind="orientation", frame="flange", name="ee_rot")])
    )
    message = _expect(case3, "levels", "total 8")
    assert "null space" in message


def test_rank_deficient_level(case3):
    """Two copies of one task in a level make it rank-deficient: a HierarchyError names it."""
    case3.levels[0].tasks[0].axes = "xy"
    case3.levels[0].tasks.append(copy.deepcopy(case3.levels[0].tasks[0]))
    case3.levels[0].tasks[-1].name = "ee_xy_again"  # task names must differ
    with pytest.raises(HierarchyError) as info:
        build_scenario(case3)
    assert "level" in str(info.value)


@pytest.mark.parametrize(
    ("path", "value", "field"),
    [
        ("levels.0.tasks.0.kp", [0.0], "levels[0].tasks[0].kp"),
        ("levels.1.tasks.0.kd", [-1.0], "levels[1].tasks[0].kd"),
        ("observer.gain", -5.0, "observer.gain"),
        ("observer.gain", 2000.0, "observer.gain"),
        ("nullspace.damping", 0.0, "nullspace.damping"),
        ("nullspace.stiffness", [-3.0], "nullspace.stiffness"),
        ("duration", 0.0, "duration"),
        ("time_step", 0.5, "time_step"),
        ("observer.discretisation", "euler", "observer.discretisation"),
        ("hierarchy.method", "qr", "hierarchy.method"),
    ],
)
def test_non_positive_or_unknown_settings(case3, path, value, field):
    """Non-positive gains and unknown options are refused by name."""
    target = case3
    keys = path.split(".")
    for key in keys[:-1]:
        target = target[int(key)] if key.isdigit() else getattr(target, key)
    setattr(target, keys[-1], value)
    _expect(case3, field)


def test_push_timing(case3):
    """A push that ends before it starts, or ramps longer than it lasts, is refused."""
    case3.pushes = [PushConfig(body="lwr_3_link", force=[0, 10, 0], start=2.0, end=1.0)]
    _expect(case3, "pushes[0].end")
    case3.pushes = [PushConfig(body="lwr_3_link", force=[0, 10, 0], start=1.0, end=1.2, ramp=0.2)]
    _expect(case3, "pushes[0].ramp")


def test_non_finite_values(case3):
    """NaN never reaches a torque: non-finite inputs are refused by name."""
    case3.q_initial = [float("nan")] * 7
    _expect(case3, "q_initial")


def test_malformed_yaml(tmp_path):
    """Malformed YAML and unknown keys name the file and the problem."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: [lwr4plus\nlevels: {")
    with pytest.raises(ConfigError) as info:
        load_scenario(str(bad))
    assert "bad.yaml" in str(info.value)
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("robot: lwr4plus\nobserver:\n  gian: 100\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(str(unknown))
    assert "gian" in str(info.value)


def test_unknown_scenario_name_suggests():
    """An unknown scenario name lists the shipped ones and suggests the closest."""
    with pytest.raises(ConfigError) as info:
        load_scenario("case33")
    assert "case3" in str(info.value)


def test_errors_before_simulation(case3, tmp_path):
    """simulate() raises on bad input before writing anything."""
    case3.pushes[0].body = "nowhere"
    with pytest.raises(ConfigError):
        simulate(case3, out_dir=tmp_path / "out")
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_cli_reports_errors_cleanly(capsys, tmp_path):
    """The command line prints one error line and exits 2, no traceback."""
    assert main(["run", "case9", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "scenario" in err and "Traceback" not in err
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert main(["run", "case3", "--out", str(blocked / "sub"), "--duration", "0.01"]) == 2
    assert "--out" in capsys.readouterr().err


def test_unreachable_target(case3):
    """A position target beyond the arm's reach is refused, with the distances."""
    case3.levels[0].tasks[0].target = [-0.2, 0.0, 1.6]
    message = _expect(case3, "levels[0].tasks[0].target", "within reach")
    assert "m from the shoulder" in message


def test_singular_start_names_the_damping_field(case3):
    """Without the singularity handling, a singular start names the level and the fields that
    allow it; with the handling (the default) the same start builds."""
    case3.q_initial = [0.0] * 7
    build_scenario(case3)
    case3.hierarchy.singular_start = 0.0
    message = _expect(case3, "level 1", error=HierarchyError)
    assert "hierarchy.damping" in message and "np.float64" not in message
    assert "hierarchy.singular_start" in message
