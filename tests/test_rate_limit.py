"""The torque-rate limit with command delay, and the loop watchdog that catches a loop gone wrong.

The rate box is centred on the last command sent; a box centred on the torque the plant applied
k ticks later drove a limit cycle. The watchdog hands the tasks to the supervisor's latched joint
impedance when the loop fails without a push (sustained limiting, joint velocity, task error).
"""

import inspect
import textwrap

import numpy as np
import pytest

from drake_prioctl import run as run_module
from drake_prioctl.analysis.metrics import engagement_event
from drake_prioctl.controller import diagram as diagram_module
from drake_prioctl.controller.diagram import PrioritizedController
from drake_prioctl.controller.safety import LOOP_FAULT, TASKS, SafetySupervisor, supervise
from drake_prioctl.controller.watchdog import LoopWatchdog, initial_memory, quiet, watch
from drake_prioctl.errors import ConfigError
from drake_prioctl.overrides import apply_overrides
from drake_prioctl.run import simulate
from drake_prioctl.scenarios import load_scenario, resolved
from drake_prioctl.sweep import assignments_of, judge
from drake_prioctl.testing import make_scenario

H = 1e-3
V_MAX = np.full(7, 2.0)
WATCH = dict(t=0.0, h=H, limited_time=0.1, velocity_fraction=1.0, error_bound=0.02)


def _tick(memory, *, limited=False, v=None, error=0.0, tasks_run=True, t=0.0):
    v = np.zeros(7) if v is None else v
    return watch(
        memory,
        limited=limited,
        v=v,
        v_max=V_MAX,
        error=error,
        tasks_run=tasks_run,
        **{**WATCH, "t": t},
    )


def test_sustained_limiting_latches_after_limited_time():
    """All ticks limited: the fault comes after limited_time (100 ticks), not before; it stays."""
    m = initial_memory()
    for k in range(99):
        m = _tick(m, limited=True, t=k * H)
        assert m[1] == 0.0, k
    m = _tick(m, limited=True, t=0.099)
    assert m[1:6].tolist() == pytest.approx([1.0, 0.099, 1.0, -1.0, 0.1])
    assert np.array_equal(_tick(m, t=0.2), m)  # latched


def test_limiting_while_level_1_is_off_its_target_faults_sooner():
    """A third of limited_time is enough while a held level 1 is more than 1 mm off target."""
    m = _tick(initial_memory(), error=0.0)
    for k in range(40):
        m = _tick(m, limited=True, error=0.002, t=k * H)
    assert m[1:4].tolist() == pytest.approx([1.0, 0.033, 1.0])  # 34 ticks: 0.1 / 3 s
    m = _tick(initial_memory(), error=0.0)
    for k in range(40):  # the same limiting with level 1 on target: no fault yet
        m = _tick(m, limited=True, error=0.0005, t=k * H)
    assert m[1] == 0.0


def test_quiet_ticks_are_the_ones_watch_leaves_alone():
    """`quiet` is true only where `watch` returns the state unchanged (its fast path)."""
    rng = np.random.default_rng(0)
    held = _tick(initial_memory(), error=0.0)
    for _ in range(500):
        m = held.copy() if rng.random() < 0.7 else initial_memory()
        m[0] = 0.0 if rng.random() < 0.7 else 0.05
        limited, error = bool(rng.random() < 0.2), float(rng.choice([0.0, 5e-4, 2e-3, 0.05]))
        tasks_run = bool(rng.random() < 0.9)
        if quiet(m, limited, error, 1.0 if tasks_run else 0.5):
            after = _tick(m, limited=limited, error=error, tasks_run=tasks_run)
            np.testing.assert_array_equal(after, m)


def test_isolated_limited_ticks_never_fault():
    """Half the ticks limited (encoder noise clipped now and then) keep the counter near zero."""
    m = initial_memory()
    for k in range(5000):
        m = _tick(m, limited=k % 2 == 0, t=k * H)
    assert m[1] == 0.0 and m[0] <= H


def test_joint_velocity_and_task_error_bound():
    """A joint past its velocity limit latches a fault naming the joint (0-based) and its
    velocity. Level 1's error past the bound does from the first tick when the tasks start
    within it; from farther, only once the level has held within 1 mm for 0.1 s, so an approach
    that overshoots its target before it settles is no fault."""
    v = np.zeros(7)
    v[5] = -2.2
    m = _tick(initial_memory(), v=v, t=0.5)
    assert m[1:6].tolist() == pytest.approx([1.0, 0.5, 2.0, 5.0, -2.2])
    m = _tick(initial_memory(), error=0.0)
    m = _tick(m, error=0.021, t=0.002)  # started at its target: judged at once
    assert m[1:6].tolist() == pytest.approx([1.0, 0.002, 3.0, -1.0, 0.021])
    m = initial_memory()
    for k in range(50):  # an approach: far, then through the target, then past it
        m = _tick(m, error=0.08 - 0.002 * k if k < 40 else 0.025)
    for _ in range(99):
        m = _tick(m, error=0.0005)
    assert m[1] == 0.0
    m = _tick(m, error=0.03)  # not yet settled (99 ticks in the band): still no fault
    assert m[1] == 0.0 and m[8] == 0.0
    for _ in range(100):
        m = _tick(m, error=0.0005)
    m = _tick(m, error=0.015)
    assert m[1] == 0.0
    m = _tick(m, error=0.021, t=0.4)
    assert m[1:6].tolist() == pytest.approx([1.0, 0.4, 3.0, -1.0, 0.021])


def test_watchdog_is_idle_while_the_tasks_are_weighted_down():
    """In the fallback nothing counts: the counter stays empty and level 1 must settle again
    once the tasks are back."""
    m = _tick(initial_memory(), error=0.0)
    assert m[7] == 1.0  # held from the start
    for k in range(300):
        m = _tick(m, limited=True, error=0.001 * k, tasks_run=False)
    assert m[1] == 0.0 and m[0] == 0.0 and m[7] == 0.0
    assert _tick(m, error=0.05)[1] == 0.0  # the tasks come back far from the target


def test_supervisor_loop_fault_is_latched():
    """A loop fault switches to LOOP_FAULT holding q; neither a calm residual nor a large one
    leaves it, and β ramps to 1."""
    n = 7
    m = np.zeros(7 + n)
    q = np.linspace(0.1, 0.7, n)
    args = dict(engage=0.25, release=0.1, dwell=0.5, blend=0.05)
    fault = np.array([1.0, 0.3, 1.0, -1.0, 0.1])
    m = supervise(m, q, np.zeros(n), np.zeros(n), 0.301, H, **args, fault=fault)
    assert m[0] == LOOP_FAULT and m[3] == 0.3 and m[6] == 1.0
    np.testing.assert_array_equal(m[7:], q)
    for k in range(2000):
        ratio = np.full(n, 0.9 if k == 100 else 0.0)
        m = supervise(m, q + 0.1, ratio, ratio, 0.302 + k * H, H, **args, fault=fault)
    assert m[0] == LOOP_FAULT and m[1] == 1.0
    np.testing.assert_array_equal(m[7:], q)
    fresh = supervise(np.zeros(7 + n), q, np.zeros(n), np.zeros(n), 0.0, H, **args)
    assert fresh[0] == TASKS


def test_loop_fault_event():
    """metrics.json's event of a loop fault names its reason and, for a joint velocity, the
    joint (1-based)."""
    assert engagement_event(np.array([3.0, 1.0, 0.102, -1.0, 0.1, 1.0])) == {
        "t": 0.102,
        "kind": "loop_fault",
        "reason": "sustained_limiting",
        "value": 0.1,
    }
    event = engagement_event(np.array([3.0, 1.0, 0.5, 5.0, -2.2, 2.0]))
    assert event["reason"] == "joint_velocity" and event["joint"] == 6
    event = engagement_event(np.array([3.0, 1.0, 0.5, -1.0, 0.03, 3.0]))
    assert event == {"t": 0.5, "kind": "loop_fault", "reason": "task_error", "value": 0.03}
    assert engagement_event(np.array([1.0, 1.0, 1.0, 3.0, 40.0, 0.0]))["kind"] == "engage"


def test_watchdog_and_supervisor_ports():
    """Port names are API."""
    dut = LoopWatchdog(
        velocity_limits=V_MAX,
        tasks=[],
        limited_time=0.1,
        velocity_fraction=1.0,
        error_bound=0.02,
        time_step=H,
    )
    inputs = [dut.get_input_port(k).get_name() for k in range(dut.num_input_ports())]
    assert inputs == [
        "state_estimated",
        "arm_dynamics",
        "command_limited_estimated",
        "task_weight_commanded",
    ]
    assert [dut.get_output_port(0).get_name()] == ["loop_fault_estimated"]
    sup = SafetySupervisor(
        num_velocities=7,
        effort=np.full(7, 100.0),
        engage=0.25,
        release=0.1,
        dwell=0.5,
        blend=0.05,
        stiffness=np.full(7, 150.0),
        damping=15.0,
        time_step=H,
    )
    assert [sup.get_input_port(k).get_name() for k in range(sup.num_input_ports())] == [
        "state_estimated",
        "external_generalized_force_estimated",
        "loop_fault_estimated",
    ]


def test_watchdog_settings_are_checked():
    """Bad thresholds and velocity limits are refused in one line naming the field."""
    s = load_scenario("case3")
    for path, value in (
        ("safety.limited_time", 0.0),
        ("safety.velocity_fraction", -1.0),
        ("safety.error_bound", float("nan")),
        ("limits.velocity", [1.0, 2.0]),
    ):
        with pytest.raises(ConfigError, match=path.replace(".", r"\.")):
            resolved(apply_overrides(s, [(path, value)]))


def test_joined_grid_keys_and_judge():
    """A joined sweep key sets its paths together; `judge` tells holds, caught, caught late and
    fails apart."""
    paths = ["levels[0].tasks[0].kp, levels[0].tasks[0].kd", "sensing.command_delay_ticks"]
    assert assignments_of(paths, ([[1800.0], [84.85]], 1)) == [
        ["levels[0].tasks[0].kp", [1800.0]],
        ["levels[0].tasks[0].kd", [84.85]],
        ["sensing.command_delay_ticks", 1],
    ]
    t = np.arange(0, 3.0, H)
    calm = np.full(t.size, 1e-5)
    bad = np.where(t > 1.5, 0.05, 1e-5)
    hold = dict(level=1, after=1.0, tolerance=1e-3, catch_within=0.1)
    assert judge(t, calm, [], **hold)["outcome"] == "holds"
    assert judge(t, bad, [], **hold)["outcome"] == "fails"
    caught = [{"t": 1.55, "kind": "loop_fault"}]
    assert judge(t, bad, caught, **hold)["outcome"] == "caught"
    late = [{"t": 1.8, "kind": "engage"}]
    assert judge(t, bad, late, **hold)["outcome"] == "caught_late"


def _peak_after(log, level, after):
    late = log["t"] > after
    return float(np.linalg.norm(log[f"error_level_{level}"][late], axis=1).max())


def test_iiwa_holds_with_one_tick_of_delay():
    """The headline of the defect: Case III on the iiwa 14 at the shipped gains with one tick of
    command delay holds its flange within 1 mm from 1 s on (it swung by 134 mm), the limiter
    rarely acts, and no safety event is needed."""
    s = make_scenario("case3", ["sensing.command_delay_ticks=1"], "iiwa14")
    metrics, log = simulate(s, duration=3.0, figures=False, replay=False)
    assert _peak_after(log, 1, 1.0) < 1e-3
    assert metrics["limits"]["saturated_fraction"] < 0.01
    assert metrics["safety"]["events"] == []


def test_watchdog_catches_the_stale_rate_box(monkeypatch):
    """With the rate box centred on the plant's delayed actuation and the delay line starting
    at zero torque (the defect as it was, rebuilt here), the loop swings from the start; the
    watchdog latches a sustained-limiting fault and the joint impedance holds the flange within
    3 cm, where it swung by 13 cm."""
    source = textwrap.dedent(inspect.getsource(PrioritizedController._add_limiter))
    stale = source.replace("if s.sensing.command_delay_ticks > 0:", "if False:")
    assert stale != source
    namespace = dict(vars(diagram_module))
    exec(stale, namespace)
    monkeypatch.setattr(PrioritizedController, "_add_limiter", namespace["_add_limiter"])
    monkeypatch.setattr(run_module, "start_command_lines", lambda built, context: None)
    s = make_scenario("case3", ["sensing.command_delay_ticks=1"], "iiwa14")
    metrics, log = simulate(s, duration=2.0, figures=False, replay=False)
    events = metrics["safety"]["events"]
    assert [e["kind"] for e in events] == ["loop_fault"]
    assert events[0]["reason"] == "sustained_limiting" and events[0]["t"] < 0.35
    assert _peak_after(log, 1, 0.0) < 0.03


def test_a_loop_that_needs_more_torque_rate_than_the_limit_is_caught():
    """At 16x Case III's stiffness with two ticks of delay, the twin's loop asks for more than
    1 N·m/ms on a large share of its ticks (stable without the rate limit; with it, quiet for a
    while, then swinging): the watchdog hands it to the joint impedance within 0.1 s of level 1
    leaving its 1 mm band."""
    s = make_scenario(
        "case3_real",
        [
            "levels[0].tasks[0].kp=[14400.0]",
            "levels[0].tasks[0].kd=[240.0]",
            "sensing.command_delay_ticks=2",
        ],
    )
    # The pre-flight check refuses this loop: on the nominal model it is unstable (kp < 9.7e3
    # at kd = 240 with two ticks); the twin's joint friction, which the check does not count,
    # is what holds it without the rate limit. What is tested here is the watchdog.
    metrics, log = simulate(s, duration=2.0, figures=False, replay=False, unchecked=True)
    events = metrics["safety"]["events"]
    assert [e["kind"] for e in events] == ["loop_fault"]
    error = np.linalg.norm(log["error_level_1"], axis=1)
    onset = log["t"][np.flatnonzero(error > 1e-3)[0]]
    assert events[0]["t"] <= onset + 0.1


def test_the_delay_line_starts_with_the_first_command():
    """With a command delay the plant holds the first command from the first step: no fall
    under gravity for k ticks (which the rate limit would then clip)."""
    s = make_scenario("case3", ["sensing.command_delay_ticks=3"], "iiwa14")
    _, log = simulate(s, duration=0.01, figures=False, replay=False)
    np.testing.assert_allclose(log["tau_applied"][1], log["tau"][0], atol=1e-9)
