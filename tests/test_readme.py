"""Every code block of the README runs as written (```text blocks are output samples)."""

import re
import shlex
import subprocess
from pathlib import Path

import numpy as np
import pytest

from drake_prioctl.cli import main

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def _blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README.read_text(), flags=re.S)


def test_every_code_block_is_covered():
    """The README's code blocks are sh, yaml, python or text (output), all handled here."""
    languages = re.findall(r"^```(\w*)$", README.read_text(), flags=re.M)
    openings = languages[::2]
    assert set(openings) <= {"sh", "yaml", "python", "text"}, openings


def test_the_two_setup_commands():
    """The first sh block is exactly `make demo` and `make test`, and both targets exist."""
    first = _blocks("sh")[0].split()
    assert first == ["make", "demo", "make", "test"]
    for target in ("demo", "test"):
        dry = subprocess.run(["make", "-n", target], cwd=ROOT, capture_output=True, text=True)
        assert dry.returncode == 0, dry.stderr
    assert (
        "compare case1"
        in subprocess.run(["make", "-n", "demo"], cwd=ROOT, capture_output=True, text=True).stdout
    )


def test_command_line_block_runs(tmp_path):
    """Each `drake-prioctl` line of the README runs (shortened with --duration, into tmp)."""
    lines = [line for line in _blocks("sh")[1].splitlines() if line.strip()]
    assert lines and all(line.startswith("drake-prioctl ") for line in lines)
    for i, line in enumerate(lines):
        argv = shlex.split(line)[1:]
        command = argv[0]
        if command in ("run", "compare"):
            if "--out" not in argv:
                argv += ["--out", str(tmp_path / f"run{i}")]
            else:
                argv[argv.index("--out") + 1] = str(tmp_path / f"run{i}")
            argv += ["--duration", "0.1"]
        elif command == "diagram":
            argv += ["--out", str(tmp_path / "diagrams")]
        elif command == "bench":
            argv += ["--duration", "0.1"]
        elif command == "sweep":
            argv = _short_sweep(argv, tmp_path / f"sweep{i}")
        assert main(argv) == 0, line


def _short_sweep(argv: list[str], out: Path) -> list[str]:
    """`sweep FILE --out DIR` cut to the first value of each grid axis, 0.1 s, one worker."""
    from pydrake.common.yaml import yaml_dump, yaml_load

    data = yaml_load(filename=str(ROOT / argv[1]))
    data["grid"] = {path: values[:1] for path, values in data["grid"].items()}
    data["duration"] = 0.1
    out.mkdir(parents=True)
    short = out / "sweep.yaml"
    short.write_text(yaml_dump(data))
    return ["sweep", str(short), "--out", str(out), "--workers", "1"]


def test_scenario_block_runs(tmp_path):
    """The README's scenario YAML loads, builds and runs."""
    from drake_prioctl.run import simulate
    from drake_prioctl.scenarios import load_scenario

    (yaml,) = _blocks("yaml")
    path = tmp_path / "my_push.yaml"
    path.write_text(yaml)
    metrics, _ = simulate(load_scenario(str(path)), duration=1.0)
    assert metrics["scenario"] == "my_push"
    assert metrics["tasks"][0]["peak_error_during_pushes"] < 1e-3


@pytest.mark.parametrize("index", range(len(_blocks("python"))))
def test_python_block_runs(index):
    """The 'build your own diagram' example builds and simulates, holding the tasks; the task
    of one's own reaches its joint angle while the wrist task holds; the
    'test your own set-up' example (a test file: tests/test_testing.py runs it with pytest)
    imports and defines its test."""
    namespace: dict = {}
    exec(compile(_blocks("python")[index], str(README), "exec"), namespace)
    if "plant" not in namespace:
        assert callable(namespace["test_tool_holds_while_the_forearm_is_pushed"])
        return
    if "JointTask" in namespace:  # a task of one's own: level 2 holds the wrist and joint 7
        errors = namespace["errors"]
        assert np.abs(errors[:2]).max() < 1e-6 and abs(errors[2]) < 1e-3, errors
        return
    plant = namespace["plant"]
    ctx = plant.GetMyContextFromRoot(namespace["simulator"].get_context())
    q = plant.GetPositions(ctx)
    assert np.all(np.isfinite(q))
    assert np.abs(q - namespace["scenario"].q_initial).max() < 1e-3
