"""How the command behaves as a program: pipes, Ctrl-C, Meshcat, output folders, --version."""

import json
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from drake_prioctl import __version__
from drake_prioctl.cli import main, scenario_folder
from drake_prioctl.scenarios import load_scenario

EXE = str(Path(sys.executable).with_name("drake-prioctl"))


def _start(args: list[str], cwd: Path) -> subprocess.Popen:
    """The command in a child whose SIGINT is the default (a shell's background jobs inherit
    it ignored), reading no stdin."""
    return subprocess.Popen(
        [EXE, *args],
        cwd=cwd,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _wait_for_line(proc: subprocess.Popen, start: str, timeout: float = 120.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith(start):
            return line
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError(f"no line starting {start!r}; stderr: {proc.stderr.read()[-2000:]}")


def test_list_into_a_closed_pipe_exits_quietly(tmp_path):
    """`drake-prioctl list | head -1`: a reader that has gone gives exit 0 and no traceback."""
    proc = subprocess.Popen(
        [EXE, "list"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    proc.stdout.close()  # before the child writes anything: every write meets a closed pipe
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert b"Traceback" not in err and b"BrokenPipe" not in err, err


def test_ctrl_c_exits_130_and_keeps_the_partial_run(tmp_path):
    """Ctrl-C during a run exits 130 with one line on stderr, no traceback, and leaves the
    outputs of the part simulated (metrics.json says interrupted)."""
    out = tmp_path / "run"
    proc = _start(["run", "case3", "--meshcat", "--no-wait", "--out", str(out)], tmp_path)
    _wait_for_line(proc, "Meshcat: ")  # printed once built, just before simulating (real time)
    time.sleep(1.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] is True
    assert 0.0 < metrics["duration_s"] < 10.0
    assert (out / "log.npz").is_file() and (out / "tasks.png").is_file()


def test_ctrl_c_ends_the_run_after_the_step_and_restores_the_handler(tmp_path):
    """In-process: SIGINT during simulate() ends the run after the step under way (no
    KeyboardInterrupt inside Drake or a compiled kernel), writes the outputs, raises
    KeyboardInterrupt, and leaves Python's own SIGINT handler in place again."""
    import os

    from drake_prioctl.run import simulate

    sent = []

    def progress(t, duration, wall):
        if not sent:
            sent.append(t)
            os.kill(os.getpid(), signal.SIGINT)

    # Python's own handler, whatever this process inherited: a shell that starts a job in the
    # background without job control hands it SIGINT ignored, and the run then ignores Ctrl-C.
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        before = signal.getsignal(signal.SIGINT)
        with pytest.raises(KeyboardInterrupt):
            simulate(load_scenario("case3"), out_dir=tmp_path, duration=2.0, progress=progress)
        assert signal.getsignal(signal.SIGINT) is before
    finally:
        signal.signal(signal.SIGINT, inherited)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["interrupted"] is True
    assert metrics["duration_s"] < 0.05  # ended within a step of the signal, not at 2 s


def test_an_interrupt_wrapped_by_a_compiled_kernel_is_recognised():
    """numba re-raises a KeyboardInterrupt from inside a kernel as a SystemError caused by it."""
    from drake_prioctl.errors import caused_by_interrupt

    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as inner:
            raise SystemError("returned a result with an exception set") from inner
    except SystemError as e:
        assert caused_by_interrupt(e)
    assert not caused_by_interrupt(SystemError("unrelated"))


def test_meshcat_serves_until_ctrl_c(tmp_path):
    """With --meshcat the page still answers after the run ends, until Ctrl-C (exit 0)."""
    proc = _start(["run", "case3", "--duration", "0.1", "--meshcat", "--out", "o"], tmp_path)
    line = _wait_for_line(proc, "Meshcat still serving at ")
    url = line.split(" at ")[1].split(";")[0]
    time.sleep(0.5)
    assert proc.poll() is None, "exited while it should serve"
    with urllib.request.urlopen(url, timeout=30) as page:
        assert page.status == 200
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "Traceback" not in err


def test_meshcat_only_when_asked_and_after_validation(tmp_path):
    """Without --meshcat no Meshcat message is printed; a refused scenario starts none."""
    ok = subprocess.run(
        [EXE, "run", "case3", "--duration", "0.05", "--out", "o"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert ok.returncode == 0, ok.stderr
    assert "Meshcat" not in ok.stdout + ok.stderr
    assert (tmp_path / "o" / "replay.html").is_file()  # the replay is still recorded
    bad = subprocess.run(
        [EXE, "run", "case3", "--meshcat", "--set", "duration=-1"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2
    assert "Meshcat" not in bad.stdout + bad.stderr
    assert bad.stderr.count("\n") == 1 and "duration" in bad.stderr, bad.stderr


def test_version(capsys):
    """--version prints the package version."""
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"drake-prioctl {__version__}"


def test_diagram_positional_has_help(capsys):
    """`diagram -h` explains its positional argument."""
    with pytest.raises(SystemExit):
        main(["diagram", "-h"])
    help_text = capsys.readouterr().out
    assert "scenario    a shipped scenario" in " ".join(help_text.split("\n"))


def test_one_folder_scheme():
    """run and compare share out/<scenario>[_<robot>][_set-<hash>]/; --set and --robot change
    the folder, the same overrides give the same folder."""
    assert scenario_folder("case1", None, []) == Path("out/case1")
    assert scenario_folder("case1", "iiwa14", []) == Path("out/case1_iiwa14")
    a = scenario_folder("case1", None, ["observer.gain=50"])
    assert a == scenario_folder("case1", None, ["observer.gain=50"])
    assert a != scenario_folder("case1", None, ["observer.gain=60"])
    assert a.name.startswith("case1_set-")


def test_run_records_overrides_and_the_resolved_scenario(tmp_path, monkeypatch):
    """A default-folder run with --set writes out/<scenario>_set-<hash>/observer/, and records
    the assignments in metrics.json and the resolved scenario in scenario.yaml."""
    monkeypatch.chdir(tmp_path)
    sets = ["--set", "observer.gain=50", "--set", "nullspace.damping=7"]
    assert main(["run", "case3", "--duration", "0.05", *sets]) == 0
    folder = scenario_folder("case3", None, ["observer.gain=50", "nullspace.damping=7"])
    out = tmp_path / folder / "observer"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["overrides"] == ["observer.gain=50", "nullspace.damping=7"]
    assert metrics["scenario_file"] == "scenario.yaml"
    again = load_scenario(str(out / "scenario.yaml"))
    assert again.observer.gain == 50 and again.nullspace.damping == 7
    assert len(again.q_initial) == 7 and len(again.nullspace.q_desired) == 7  # resolved
    assert again.duration == pytest.approx(0.05)
    shutil.rmtree(tmp_path / "out")
