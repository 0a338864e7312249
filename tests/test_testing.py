"""drake_prioctl.testing and its pytest plugin: the example of the README passes and a broken
variant fails naming its measured peak, runs repeat exactly, assertions fail with a table, and
bad arguments are refused in one line."""

import dataclasses
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drake_prioctl.errors import ConfigError
from drake_prioctl.scenario_world import PushConfig
from drake_prioctl.scenarios import resolved
from drake_prioctl.testing import (
    add_pushes,
    assert_null_space_yields,
    assert_priority,
    assert_tasks_hold,
    assert_within_limits,
    make_scenario,
    simulate,
)

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "test_my_setup.py"
FAR = PushConfig(
    body="lwr_3_link", point=[0, 0, 0.12], force=[0, 20, 0], start=0.2, end=0.6, ramp=0.1
)


def _pytest(path: Path, cwd: Path) -> subprocess.CompletedProcess:
    """pytest on `path` in a fresh interpreter with the plugin, as a user runs it."""
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "drake_prioctl.pytest_plugin"]
        + ["-p", "no:cacheprovider", str(path)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "CI": ""},
    )


@pytest.fixture(scope="module")
def far_push():
    """Case III with only a push on the upper arm, far from the tasks, and time to return."""
    return simulate("case3", 1.4, pushes=[FAR], overrides=["pushes=[]"])


def test_the_example_passes_and_a_broken_gain_fails_with_its_peak(tmp_path):
    """examples/test_my_setup.py passes; with the tool task's gains cut it fails, and the
    failure shows the task's measured peak against the 0.1 mm asked, and the run's folder."""
    good = _pytest(EXAMPLE, ROOT)
    assert good.returncode == 0, good.stdout[-3000:] + good.stderr[-2000:]
    assert "1 passed" in good.stdout
    text = EXAMPLE.read_text()
    assert "KP, KD = 900.0, 60.0" in text
    broken = tmp_path / "test_my_broken_setup.py"
    broken.write_text(text.replace("KP, KD = 900.0, 60.0", "KP, KD = 4.0, 4.0"))
    bad = _pytest(broken, tmp_path)
    assert bad.returncode == 1, bad.stdout[-3000:] + bad.stderr[-2000:]
    out = bad.stdout
    assert "task peak error during the pushes beyond tolerance" in out, out[-3000:]
    row = re.search(r"ee_xyz +(\S+) +<= (\S+) +m +FAIL", out)
    assert row and float(row.group(1)) > 1e-4 and row.group(2) == "0.0001", out[-3000:]
    assert "run folder:" in out and "drake_prioctl run folders" in out


def test_the_docs_show_the_example_file():
    """docs/testing.md shows examples/test_my_setup.py whole, as shipped."""
    page = (ROOT / "docs" / "testing.md").read_text()
    (block,) = re.findall(r"```python\n(.*?)```", page, flags=re.S)
    assert block == EXAMPLE.read_text()


def test_the_same_call_gives_the_same_numbers():
    """Twice the same run of the noisy twin (encoder and F/T noise) gives identical logs; the
    seed is what changes them."""
    kwargs = dict(pushes=[FAR], overrides=["pushes=[]"])
    a = simulate("case3_real", 0.4, **kwargs)
    b = simulate("case3_real", 0.4, **kwargs)
    for key in a.log:
        np.testing.assert_array_equal(a.log[key], b.log[key], err_msg=key)
    assert a.peaks == b.peaks and a.priority_audit == b.priority_audit
    c = simulate("case3_real", 0.4, seed=1, **kwargs)
    assert not np.array_equal(a.log["q"], c.log["q"])


def test_the_assertions_pass_on_a_run_that_holds(far_push):
    """Case III under a far push: the tasks hold within 0.1 mm, priority and the limits hold,
    and the null space gives way and comes back."""
    assert set(far_push.errors) == {"ee_xyz", "wrist_xy"}
    assert far_push.errors["ee_xyz"].shape == far_push.t.shape
    assert far_push.tau_applied.shape == far_push.tau_demand.shape == (far_push.t.size, 7)
    assert_tasks_hold(far_push, 1e-4, during="pushes")
    assert_tasks_hold(far_push, {"ee_xyz": 1e-4}, during="run")
    assert_priority(far_push, tolerance=1e-9)
    assert_within_limits(far_push)
    assert_null_space_yields(far_push, 0)
    assert_null_space_yields(far_push, far_push.pushes[0])


def test_failures_are_tables_of_measured_against_asked(far_push, tmp_path):
    """Each assertion, asked too much, fails with one row per quantity: the name, the measured
    value, what was asked and FAIL."""
    with pytest.raises(AssertionError, match=r"ee_xyz .* <= 1e-12 +m +FAIL"):
        assert_tasks_hold(far_push, 1e-12)
    with pytest.raises(AssertionError, match=r"eq 13 .* <= 1e-30 .*FAIL"):
        assert_priority(far_push, tolerance=1e-30)
    tight = dataclasses.replace(far_push, effort=far_push.effort / 1e3, out_dir=tmp_path)
    with pytest.raises(AssertionError, match=r"(?s)\|tau\| joint 1 .*FAIL.*run folder: "):
        assert_within_limits(tight)
    slow_joints = dataclasses.replace(far_push, velocity=np.full(7, 1e-6))
    with pytest.raises(AssertionError, match=r"\|qdot\| joint 1 .*rad/s +FAIL"):
        assert_within_limits(slow_joints)
    with pytest.raises(AssertionError, match=r"peak yield .* >= 10 +rad +FAIL"):
        assert_null_space_yields(far_push, 0, moves=10.0)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"seconds": -1.0}, "seconds"),
        ({"seconds": "long"}, "seconds"),
        ({"pushes": [3]}, r"pushes\[0\]"),
        ({"pushes": [{"bdy": "lwr_4_link"}]}, r"pushes\[0\]"),
        ({"q_initial": [0.0, 1.0]}, "q_initial"),
        ({"seed": -2}, "seed"),
        ({"overrides": [42]}, "overrides"),
        ({"scenario_or_diagram": object()}, "scenario_or_diagram"),
    ],
)
def test_bad_arguments_get_one_line(kwargs, field):
    """A bad argument is refused before any simulation, in one line naming it."""
    call = {"scenario_or_diagram": "case3", "seconds": 0.1, **kwargs}
    with pytest.raises(ConfigError, match=f"^{field}: got ") as info:
        simulate(call.pop("scenario_or_diagram"), call.pop("seconds"), **call)
    assert "\n" not in str(info.value)


def test_bad_assertion_arguments(far_push):
    with pytest.raises(ConfigError, match="^during: got 'always'"):
        assert_tasks_hold(far_push, 1e-4, during="always")
    with pytest.raises(ConfigError, match="^tasks: got 'tip'"):
        assert_tasks_hold(far_push, 1e-4, tasks=["tip"])
    with pytest.raises(ConfigError, match="^push: got 5"):
        assert_null_space_yields(far_push, 5)


def test_make_scenario_applies_overrides_and_robot():
    s = make_scenario("case3", ["observer.gain=80", ("nullspace.damping", 4.0)], robot="iiwa14")
    assert (s.observer.gain, s.nullspace.damping, s.robot) == (80.0, 4.0, "iiwa14")
    assert make_scenario(s).observer.gain == 80.0  # a Scenario is copied


def test_plugin_is_harmless_where_unused():
    """Loaded beside the project's own pyproject (which registers `slow` too), the plugin adds
    its marker and option without an error or a warning."""
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "drake_prioctl.pytest_plugin", "-W", "error"]
        + ["-p", "no:cacheprovider", "--markers"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert "@pytest.mark.slow" in run.stdout


def _plain_iiwa_diagram(pushes=()):
    """Case III's controller alone on a bare iiwa plant, as tests/test_controller_diagram.py
    builds it: the user's own Diagram, with `pushes` added while it is built."""
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Demultiplexer

    from drake_prioctl.controller.diagram import PrioritizedController
    from drake_prioctl.models import add_robot

    s = resolved(make_scenario("case3", robot="iiwa14"))
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(s.time_step))
    add_robot(plant, "iiwa14")
    plant.Finalize()
    controller = builder.AddSystem(PrioritizedController(scenario=s))
    split = builder.AddSystem(Demultiplexer([plant.num_positions(), plant.num_velocities()]))
    builder.Connect(plant.get_state_output_port(), split.get_input_port())
    builder.Connect(split.get_output_port(0), controller.GetInputPort("position_measured"))
    builder.Connect(split.get_output_port(1), controller.GetInputPort("velocity_estimated"))
    for name in ("torque_applied", "torque_measured"):
        if controller.HasInputPort(name):
            builder.Connect(plant.get_net_actuation_output_port(), controller.GetInputPort(name))
    builder.Connect(controller.GetOutputPort("torque_commanded"), plant.get_actuation_input_port())
    if pushes:
        add_pushes(builder, plant, pushes)
    return builder.Build(), plant, controller


def test_a_users_own_diagram(tmp_path):
    """A Diagram built around PrioritizedController runs as built; its exported ports are
    logged and the same assertions read them; what it cannot take is refused in one line."""
    diagram, plant, controller = _plain_iiwa_diagram()
    result = simulate(diagram, 0.3, plant=plant, controller=controller, out_dir=tmp_path)
    assert set(result.errors) == {"ee_xyz", "wrist_xy"} and result.t[-1] == pytest.approx(0.3)
    assert_tasks_hold(result, 1e-6, during="run")
    assert_priority(result)
    assert_within_limits(result)
    assert (tmp_path / "metrics.json").exists() and (tmp_path / "log.npz").exists()
    with pytest.raises(AssertionError, match=f"(?s)FAIL.*run folder: {tmp_path}"):
        assert_tasks_hold(result, 1e-30, during="run")
    with pytest.raises(ConfigError, match="^pushes: got "):
        simulate(diagram, 0.1, plant=plant, controller=controller, pushes=[FAR])
    with pytest.raises(ConfigError, match="^controller: got 'NoneType'"):
        simulate(diagram, 0.1, plant=plant)
    with pytest.raises(ConfigError, match="^plant: got "):
        simulate("case3", 0.1, plant=plant)


def test_pushes_on_a_users_own_diagram():
    """Pushes added while building one's own Diagram (`add_pushes`) are found by `simulate`: the
    run is measured during them, and the null space's yield to a far push is measured."""
    push = PushConfig(
        body="iiwa_link_3", point=[0, 0, 0.12], force=[0, 20, 0], start=0.1, end=0.6, ramp=0.1
    )
    diagram, plant, controller = _plain_iiwa_diagram(pushes=[push])
    result = simulate(diagram, 1.0, plant=plant, controller=controller)
    assert result.pushes == [push]
    assert_tasks_hold(result, 1e-4, during="pushes")
    assert result.peaks_during_pushes["ee_xyz"] > 0.0
    assert result.metrics["nullspace"]["per_push"][0]["peak_yield_rad"] > 0.01
