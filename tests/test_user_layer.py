"""The user layer: figures, compare, the replay in a browser, overrides, robots, listing."""

import io
import json
import os
import shutil
import signal
import subprocess

import matplotlib.image as mpimg
import pytest

from drake_prioctl.cli import Progress, main
from drake_prioctl.errors import ConfigError
from drake_prioctl.overrides import apply_overrides, for_robot, parse_assignment
from drake_prioctl.scenarios import load_scenario, scenario_names


@pytest.fixture(scope="module")
def case1_short(tmp_path_factory):
    """A 1.6 s Case I run (approach, contact) written to a folder, as `run` does."""
    out = tmp_path_factory.mktemp("case1")
    assert main(["run", "case1", "--duration", "1.6", "--out", str(out)]) == 0
    return out


def test_run_writes_figures_and_replay(case1_short):
    """Every run leaves the paper-style figures and replay.html beside metrics.json."""
    for name in ("tasks.png", "torques.png", "joints.png", "force.png"):
        image = mpimg.imread(case1_short / name)
        assert image.shape[0] > 300 and image.shape[1] > 800, name
        assert image[..., :3].std() > 0.05, f"{name} looks empty"
    html = (case1_short / "replay.html").read_text()
    assert len(html) > 100_000 and "<html" in html.lower()
    metrics = json.loads((case1_short / "metrics.json").read_text())
    assert metrics["intervals"][0]["label"] == "I"  # the approach of Fig 5


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def _screenshot(page, shot, tmp_path, attempts: int = 2) -> subprocess.CompletedProcess:
    """Headless Chromium's screenshot of `page`. The flags keep it off the closed network
    (background networking, QUIC, component updates, sync, first-run), off D-Bus and off a
    small /dev/shm, each of which can stall a fresh machine's Chromium;
    --enable-unsafe-swiftshader is software WebGL, whose silent fallback Chromium deprecates.
    A browser that hangs (seen once in CI, 120 s, with none of these flags) is killed and
    started once more, with a new profile; the failure then shows the end of its log."""
    env = dict(os.environ, DBUS_SESSION_BUS_ADDRESS="disabled:")
    hung = []
    for attempt in range(attempts):
        command = [
            _chromium(),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-quic",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--disable-dev-shm-usage",
            "--enable-unsafe-swiftshader",
            f"--user-data-dir={tmp_path / f'profile{attempt}'}",
            "--window-size=1000,700",
            "--virtual-time-budget=8000",
            "--enable-logging=stderr",
            "--v=0",
            f"--screenshot={shot}",
            page.as_uri(),
        ]
        # A session of its own, so that a hung browser is killed with its renderer and GPU
        # processes, which would otherwise hold the pipes open.
        browser = subprocess.Popen(
            command,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            start_new_session=True,
        )
        try:
            out, err = browser.communicate(timeout=90)
            return subprocess.CompletedProcess(command, browser.returncode, out, err)
        except subprocess.TimeoutExpired:
            os.killpg(browser.pid, signal.SIGKILL)
            _, err = browser.communicate()
            hung.append(err[-1500:])
    pytest.fail(f"Chromium hung {attempts} times (90 s each); the end of its last log:\n{hung[-1]}")


@pytest.mark.skipif(
    _chromium() is None,
    reason="Chromium is not installed (apt-get install chromium chromium-driver); CI installs it",
)
def test_replay_opens_in_headless_chromium(case1_short, tmp_path):
    """replay.html loads in headless Chromium without JavaScript errors and shows the robot."""
    shot = tmp_path / "replay.png"
    result = _screenshot(case1_short / "replay.html", shot, tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    console = [line for line in result.stderr.splitlines() if "CONSOLE" in line]
    errors = [line for line in console if "Uncaught" in line]  # JavaScript exceptions
    assert not errors, errors
    image = mpimg.imread(shot)[..., :3]
    # The robot is orange: strongly red, little blue — the background is grey.
    robot = (image[..., 0] > 0.75) & (image[..., 2] < 0.35) & (image[..., 1] < 0.7)
    assert robot.sum() > 500, f"robot pixels: {robot.sum()}"


def test_compare_writes_one_figure_and_a_table(tmp_path, capsys):
    """`compare` runs with and without the observer and draws both on the same axes."""
    out = tmp_path / "cmp"
    assert (
        main(
            [
                "compare",
                "case3",
                "--duration",
                "1.2",
                "--out",
                str(out),
                "--set",
                "pushes[0].start=0.3",
                "--set",
                "pushes[0].end=1.1",
            ]
        )
        == 0
    )
    table = json.loads((out / "compare.json").read_text())
    assert [row["task"] for row in table] == ["ee_xyz", "wrist_xy"]
    for row in table:
        assert row["ratio"] >= 3.0
    assert mpimg.imread(out / "compare_tasks.png").shape[0] > 300
    assert (out / "observer" / "metrics.json").exists()
    assert (out / "no_observer" / "metrics.json").exists()
    assert "ratio" in capsys.readouterr().out


def test_set_overrides_any_field():
    """--set reaches any field, the caller's scenario unchanged."""
    s = load_scenario("case3")
    t = apply_overrides(
        s,
        [
            parse_assignment("observer.gain=50"),
            parse_assignment("pushes[0].force=[0, 30, 0]"),
            parse_assignment("levels[1].tasks[0].kp=[400]"),
        ],
    )
    assert t.observer.gain == 50.0 and t.pushes[0].force == [0.0, 30.0, 0.0]
    assert t.levels[1].tasks[0].kp == [400.0]
    assert s.observer.gain == 150.0


@pytest.mark.parametrize(
    ("assignment", "expected"),
    [
        (
            "observer.gian=50",
            "one of ['compensate', 'contact_cutoff_hz', 'discretisation', 'gain', 'tare_duration']",
        ),
        ("pushes[7].force=[0,1,0]", "index below 4"),
        ("observer.gain=fast", "observer.gain: got 'fast', expected a number"),
        ("observer.gain", "PATH=VALUE"),
        ("nosuch=1", "levels"),
    ],
)
def test_set_errors_name_the_fields(assignment, expected):
    """A bad --set names the field and lists the fields that exist."""
    with pytest.raises(ConfigError) as info:
        apply_overrides(load_scenario("case3"), [parse_assignment(assignment)])
    assert expected in str(info.value)


def test_robot_variant_maps_the_scenario(tmp_path):
    """--robot iiwa14 applies the scenario's own mapping; an unmapped robot is refused."""
    s = for_robot(load_scenario("case1"), "iiwa14")
    assert s.robot == "iiwa14" and s.pushes[0].body == "iiwa_link_3"
    assert s.levels[0].tasks[1].target == [0.5564, 0.0, 0.0]
    assert (
        main(
            [
                "run",
                "case3",
                "--robot",
                "iiwa14",
                "--duration",
                "0.05",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    with pytest.raises(ConfigError, match="robot: got 'ur10'"):
        for_robot(load_scenario("case1"), "ur10")
    unmapped = load_scenario("case1")
    unmapped.robot_variants = {}
    with pytest.raises(ConfigError, match="--robot"):
        for_robot(unmapped, "iiwa14")


def test_list_shows_every_case(capsys):
    """`list` gives one line per shipped scenario."""
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[0] for line in lines] == scenario_names()
    starts = {len(line) - len(line[len(line.split()[0]) :].lstrip()) for line in lines}
    assert len(starts) == 1, "the descriptions start in one column"
    assert {
        "case1",
        "case2",
        "case3",
        "safety_stop",
        "singular_reach",
        "case1_real",
        "case2_real",
        "case3_real",
    } <= set(scenario_names())


def test_progress_is_quiet_off_a_terminal():
    """The progress bar writes nothing when the output is not a terminal."""
    stream = io.StringIO()
    bar = Progress(stream)
    bar(5.0, 10.0, 3.0)
    bar.close()
    assert stream.getvalue() == ""


def test_unknown_scenario_suggests_the_closest(capsys):
    """A misspelt scenario name suggests the closest match."""
    assert main(["run", "cse1", "--duration", "0.1"]) == 2
    assert "did you mean 'case1'" in capsys.readouterr().err


def test_unwritable_output_reported_before_running(tmp_path, capsys):
    """An output folder that cannot be written is reported before any simulation."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["run", "case1", "--out", str(blocker / "x")]) == 2
    assert "--out" in capsys.readouterr().err


def test_progress_draws_on_a_terminal():
    """On a terminal the bar shows simulated time, real-time factor and ETA."""

    class Tty(io.StringIO):
        def isatty(self):
            return True

    stream = Tty()
    Progress(stream)(5.0, 10.0, 2.5)
    text = stream.getvalue()
    assert "5.00/10.00 s" in text and "real-time factor 2.00" in text and "ETA" in text
