"""A built wheel carries the models and scenarios, and runs outside the checkout."""

import json
import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The project's wheel, built as `pip wheel .` does (setuptools' warnings captured)."""
    out = tmp_path_factory.mktemp("wheel")
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-v", "-w", str(out), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, build.stderr[-3000:]
    # setuptools' warnings (SetuptoolsDeprecationWarning, BuildBackendWarning, ...), not pip's
    # own "WARNING:" lines about its index configuration.
    warnings = [
        line
        for line in (build.stdout + build.stderr).splitlines()
        if "Warning" in line and not line.lstrip().startswith("WARNING:")
    ]
    assert not warnings, warnings
    (path,) = out.glob("drake_prioctl-*.whl")
    return path


def test_wheel_holds_the_models_and_scenarios(wheel):
    """The wheel has both robot models with their package.xml, every shipped scenario and
    every shipped robot description."""
    names = set(zipfile.ZipFile(wheel).namelist())
    for model in sorted((ROOT / "models").iterdir()):
        assert f"drake_prioctl/robot_models/{model.name}" in names
    for scenario in sorted((ROOT / "drake_prioctl" / "scenarios").glob("*.yaml")):
        assert f"drake_prioctl/scenarios/{scenario.name}" in names
    for robot in sorted((ROOT / "drake_prioctl" / "robots").glob("*.yaml")):
        assert f"drake_prioctl/robots/{robot.name}" in names


def _venv(path: Path, *, system_deps: bool) -> Path:
    """A fresh venv; with `system_deps`, this interpreter's packages are visible behind it."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(path)], check=True)
    python = path / "bin" / "python"
    if system_deps:
        site = subprocess.run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        Path(site, "outer_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return python


def _install_and_run(wheel: Path, tmp_path: Path, *, deps: bool) -> None:
    python = _venv(tmp_path / "venv", system_deps=not deps)
    install = subprocess.run(
        # --ignore-installed: an editable install of the project that the venv sees behind it is
        # the same version, which pip would otherwise take as satisfying the wheel.
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet"]
        + ([] if deps else ["--no-deps", "--ignore-installed"])
        + [str(wheel)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert install.returncode == 0, install.stderr[-3000:]
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "DRAKE_PRIOCTL_JIT")}
    # The installed copy compiles its own kernels (numba's cache is per source path): keep them
    # in the test's folder, not in the user's cache.
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-cache")
    run = subprocess.run(
        [str(tmp_path / "venv" / "bin" / "drake-prioctl"), "run", "case3", "--duration", "0.5"],
        cwd=work,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert "compiling the controller kernels" in run.stderr  # the installed kernels, compiled
    (metrics_path,) = work.glob("out/**/metrics.json")
    metrics = json.loads(metrics_path.read_text())
    assert metrics["duration_s"] > 0.49
    where = subprocess.run(
        [str(python), "-c", "import drake_prioctl.models as m; print(m.__file__, m.models_dir())"],
        cwd=work,
        capture_output=True,
        text=True,
        check=True,
        env=env,
    ).stdout
    assert str(ROOT) not in where, where  # the installed copy, not the checkout


def test_wheel_runs_outside_the_checkout(wheel, tmp_path):
    """The wheel, installed alone into a fresh venv that sees this one's dependencies, runs
    `drake-prioctl run case3 --duration 0.5` in a folder outside the checkout."""
    _install_and_run(wheel, tmp_path, deps=False)


@pytest.mark.slow
def test_wheel_installs_with_its_dependencies(wheel, tmp_path):
    """The wheel and its dependencies install into a fresh venv (from pip's cache when warm),
    and `drake-prioctl run case3 --duration 0.5` runs outside the checkout."""
    subprocess.run([sys.executable, "-m", "venv", str(tmp_path / "venv")], check=True)
    _install_and_run(wheel, tmp_path, deps=True)


def test_wheel_holds_the_pytest_plugin(wheel):
    """The wheel carries the testing module and the plugin, and registers the plugin as a
    pytest11 entry point, so pytest loads it wherever the wheel is installed."""
    archive = zipfile.ZipFile(wheel)
    names = set(archive.namelist())
    assert {
        "drake_prioctl/testing/__init__.py",
        "drake_prioctl/testing/simulation.py",
        "drake_prioctl/testing/assertions.py",
        "drake_prioctl/pytest_plugin.py",
    } <= names
    (entry_points,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    text = archive.read(entry_points).decode()
    assert "[pytest11]" in text and "drake_prioctl.pytest_plugin" in text


@pytest.mark.slow
def test_the_fixtures_work_from_the_installed_wheel(wheel, tmp_path):
    """A test file outside the checkout, run by pytest in a fresh venv holding the wheel, gets
    the fixtures from the installed plugin (no -p, no PYTHONPATH) and passes."""
    python = _venv(tmp_path / "venv", system_deps=True)
    install = subprocess.run(
        # --ignore-installed: the editable install this venv sees behind it is the same version,
        # which pip would otherwise take as already satisfying the wheel (and install nothing).
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps"]
        + ["--ignore-installed", str(wheel)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert install.returncode == 0, install.stderr[-3000:]
    work = tmp_path / "my_project"
    work.mkdir()
    example = (ROOT / "examples" / "test_my_setup.py").read_text()
    checkout = repr(str(ROOT))
    (work / "test_mine.py").write_text(
        example
        + f"""

def test_the_plugin_is_the_installed_one(prioctl_scenario):
    import drake_prioctl.pytest_plugin as plugin

    assert not plugin.__file__.startswith({checkout}), plugin.__file__
    assert prioctl_scenario("case3", "observer.gain=80").observer.gain == 80.0
"""
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "DRAKE_PRIOCTL_JIT")}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-cache")
    # Loaded by its entry point alone, and with `-p drake_prioctl.pytest_plugin` beside it (as
    # tests/test_testing.py runs the example): the entry point's name is the module's, so the
    # plugin is registered once.
    for extra in ([], ["-p", "drake_prioctl.pytest_plugin"]):
        run = subprocess.run(
            [str(python), "-m", "pytest", "-q", "-p", "no:cacheprovider", *extra, "test_mine.py"],
            cwd=work,
            capture_output=True,
            text=True,
            timeout=900,
            env=env,
        )
        assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
        assert "2 passed" in run.stdout, run.stdout[-3000:]
