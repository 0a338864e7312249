"""The safety layer (issue 7): torque limits that keep priority, the singularity handling, the
§5.4 supervisor, bounded task commands and clean failures."""

import json
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_prioctl.builder import build_scenario
from drake_prioctl.cli import main
from drake_prioctl.controller.hierarchy import prioritize
from drake_prioctl.controller.level_inertia import singular_weights
from drake_prioctl.controller.limiter import TorqueLimiter, limit_torque, within
from drake_prioctl.controller.safety import SafetySupervisor, supervise
from drake_prioctl.controller.singularity import SingularityMonitor, track_singular
from drake_prioctl.controller.task_level import saturated_command
from drake_prioctl.errors import ConfigError, SimulationDiverged
from drake_prioctl.overrides import apply_overrides, parse_assignment
from drake_prioctl.run import simulate
from drake_prioctl.scenarios import load_scenario

EFFORT = np.array([176.0, 176.0, 100.0, 100.0, 100.0, 38.0, 38.0])


def _ports(system) -> tuple[list[str], list[str]]:
    inputs = [system.get_input_port(i).get_name() for i in range(system.num_input_ports())]
    outputs = [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]
    return inputs, outputs


def _with(name: str, *assignments: str):
    return apply_overrides(load_scenario(name), [parse_assignment(a) for a in assignments])


# ----------------------------------------------------------------------------------------------
# Pure math
# ----------------------------------------------------------------------------------------------


def test_limit_torque_sheds_the_null_space_first_then_the_lowest_level():
    """Over the limit, the last term (the null space) is scaled down first; only when it is
    gone is the lowest level touched, and level 1 last; the result is within the box."""
    base = np.array([10.0, 0.0])
    level_1 = np.array([20.0, 0.0])
    level_2 = np.array([30.0, 0.0])
    null = np.array([40.0, 0.0])
    lo, hi = -np.array([100.0, 100.0]), np.array([100.0, 100.0])
    applied, scales, clipped = limit_torque(base, [level_1, level_2, null], lo, hi)
    np.testing.assert_allclose(scales, [1.0, 1.0, 1.0])  # 100 exactly fits
    assert not clipped and applied[0] == pytest.approx(100.0)
    applied, scales, clipped = limit_torque(base, [level_1, level_2, null], lo, hi / 2)
    np.testing.assert_allclose(scales, [1.0, 2.0 / 3.0, 0.0])  # null gone, level 2 scaled
    assert applied[0] == pytest.approx(50.0) and not clipped
    applied, scales, _ = limit_torque(base, [level_1, level_2, null], lo, np.array([45.0, 1.0]))
    np.testing.assert_allclose(scales, [1.0, 0.5, 0.0])
    assert applied[0] == pytest.approx(45.0)


def test_limit_torque_clips_per_joint_only_as_the_final_guard():
    """When the never-shed base alone exceeds the limits, every term is shed and each joint is
    clipped: the applied torque is within the limits and the clip is reported."""
    base = np.array([150.0, -5.0])
    applied, scales, clipped = limit_torque(
        base, [np.array([1.0, 1.0])], -EFFORT[:2] / 2, EFFORT[:2] / 2
    )
    assert clipped and np.all(scales == 0.0)
    np.testing.assert_allclose(applied, [88.0, -5.0])


def test_shedding_a_lower_term_leaves_a_higher_levels_acceleration_unchanged():
    """A scaled term keeps its direction: with J̄_1 M⁻¹ J̄_2ᵀ = 0 (eq 14), shedding level 2 does
    not change level 1's task acceleration J_1 M⁻¹ τ."""
    rng = np.random.default_rng(3)
    A = rng.standard_normal((7, 7))
    M = A @ A.T + 7 * np.eye(7)
    h = prioritize(M, [rng.standard_normal((3, 7)), rng.standard_normal((2, 7))])
    t1 = h.levels[0].Jbar.T @ rng.standard_normal(3)
    t2 = h.levels[1].Jbar.T @ (50 * rng.standard_normal(2))
    base = np.zeros(7)
    limit = np.abs(t1) + 0.3 * np.abs(t2)
    applied, scales, clipped = limit_torque(base, [t1, t2], -limit, limit)
    assert scales[0] == 1.0 and 0.0 < scales[1] < 1.0 and not clipped
    J1 = h.levels[0].Jbar
    np.testing.assert_allclose(J1 @ h.M_inv @ applied, J1 @ h.M_inv @ (t1 + t2), atol=1e-9)


def test_within_scales_the_whole_torque():
    """`within` scales a torque as a whole (direction kept) to fit every joint's limit."""
    tau = np.array([300.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    out = within(tau, EFFORT)
    assert np.max(np.abs(out) / EFFORT) == pytest.approx(1.0)
    np.testing.assert_allclose(out / np.linalg.norm(out), tau / np.linalg.norm(tau))
    np.testing.assert_allclose(within(0.5 * EFFORT, EFFORT), 0.5 * EFFORT)


def test_saturated_command_is_the_pd_law_inside_its_bounds_and_bounded_outside():
    """kd((kp/kd)e − ẋ) equals kp e − kd ẋ while the speed bound is not reached; a 1 m step
    commands at most the speed and acceleration bounds."""
    kp, kd = np.full(3, 900.0), np.full(3, 60.0)
    e, xd = np.array([1e-4, -2e-4, 5e-5]), np.array([0.01, 0.0, -0.02])
    np.testing.assert_allclose(saturated_command(kp, kd, e, xd, 0.5, 5.0), kp * e - kd * xd)
    step = saturated_command(kp, kd, np.array([1.0, 0.0, 0.0]), np.zeros(3), 0.5, 0.0)
    np.testing.assert_allclose(step, [60.0 * 0.5, 0.0, 0.0])  # kd · v_max
    assert np.linalg.norm(
        saturated_command(kp, kd, np.array([1.0, 0, 0]), np.zeros(3), 0.5, 5.0)
    ) == pytest.approx(5.0)


def test_singular_weights_are_a_smooth_ramp():
    """The share of task control is 1 above start, 0 below end, monotone and C¹ between."""
    s = np.linspace(0.0, 0.1, 1001)
    w = singular_weights(s, 0.05, 0.01)
    assert w[s >= 0.05].min() == 1.0 and w[s <= 0.01].max() == 0.0
    assert np.all(np.diff(w) >= 0.0)
    slope = np.diff(w) / np.diff(s)
    assert abs(slope[0]) < 1e-9 and abs(slope[-1]) < 1e-9 and np.max(np.abs(np.diff(slope))) < 5.0


def test_singular_level_is_handled_only_in_its_singular_direction():
    """A level with one (nearly) dependent row: no error, its relative σ is reported, Λ̄ is
    exact on the healthy directions and zero on the singular one, the damping acts only there,
    and eq 13 still holds between the levels."""
    rng = np.random.default_rng(5)
    A = rng.standard_normal((7, 7))
    M = A @ A.T + 7 * np.eye(7)
    J1 = rng.standard_normal((3, 7))
    J1[2] = J1[0] + 1e-9 * rng.standard_normal(7)  # rows 0 and 2 nearly equal
    J2 = rng.standard_normal((2, 7))
    h = prioritize(M, [J1, J2], sigma_start=0.05, sigma_end=0.01)
    level = h.levels[0]
    assert level.sigma < 0.01 and level.singular_damping is not None
    Linv = J1 @ np.linalg.inv(M) @ J1.T
    lam, U = np.linalg.eigh(Linv)
    healthy, singular = U[:, 1:], U[:, :1]
    np.testing.assert_allclose(
        healthy.T @ level.Lambda @ healthy, np.diag(1 / lam[1:]), rtol=1e-9, atol=1e-12
    )
    assert np.linalg.norm(level.Lambda @ singular) < 1e-9
    assert np.linalg.norm(level.singular_damping @ healthy) < 1e-9
    assert np.linalg.norm(level.singular_damping @ singular) > 0.0
    residual = np.linalg.norm(J1 @ h.levels[1].Jbar_pinv) / (
        np.linalg.norm(J1) * np.linalg.norm(h.levels[1].Jbar_pinv)
    )
    assert residual < 1e-3
    healthy_h = prioritize(M, [J1[:2], J2], sigma_start=0.05, sigma_end=0.01)
    assert healthy_h.levels[0].singular_damping is None and healthy_h.levels[0].sigma > 0.05


def test_supervise_engages_at_once_and_releases_after_the_dwell():
    """The fallback engages at the tick a joint passes the threshold, holding q; β ramps in
    over the blend; it is released only after the dwell below the release threshold."""
    n, h = 7, 1e-3
    m = np.zeros(7 + n)
    q = np.linspace(0.1, 0.7, n)
    quiet = np.full(n, 0.01)
    loud = quiet.copy()
    loud[3] = 0.3
    args = dict(h=h, engage=0.25, release=0.1, dwell=0.02, blend=0.005)
    m = supervise(m, q, quiet, quiet, 0.0, **args)
    assert m[0] == 0.0 and m[1] == 0.0
    m = supervise(m, q, loud, loud * 100, 0.001, **args)
    assert m[0] == 1.0 and m[4] == 3 and m[5] == pytest.approx(30.0) and m[3] == 0.001
    np.testing.assert_allclose(m[7:], q)
    assert m[1] == pytest.approx(0.2)  # 1 ms of a 5 ms blend
    t = 0.001
    for _ in range(19):
        t += h
        m = supervise(m, q + 1.0, quiet, quiet, t, **args)
    assert m[0] == 1.0 and m[1] == 1.0
    np.testing.assert_allclose(m[7:], q)  # the hold does not follow the arm
    m = supervise(m, q, quiet, quiet, t + h, **args)
    assert m[0] == 0.0 and m[1] == pytest.approx(0.8)


def test_track_singular_keeps_start_and_minimum_per_level():
    """An event starts when a level's σ drops below the threshold, keeps its start and the
    smallest σ, and ends when σ is back above; levels are independent."""
    m = np.zeros(6)
    m = track_singular(m, np.array([0.2, 0.04]), 1.0, 0.05)
    np.testing.assert_allclose(m, [0, 0, 0, 1, 1.0, 0.04])
    m = track_singular(m, np.array([0.2, 0.01]), 1.1, 0.05)
    np.testing.assert_allclose(m[3:], [1, 1.0, 0.01])
    m = track_singular(m, np.array([0.03, 0.03]), 1.2, 0.05)
    np.testing.assert_allclose(m, [1, 1.2, 0.03, 1, 1.0, 0.01])
    m = track_singular(m, np.array([0.2, 0.2]), 1.3, 0.05)
    assert m[0] == 0.0 and m[3] == 0.0


# ----------------------------------------------------------------------------------------------
# Systems alone
# ----------------------------------------------------------------------------------------------


def test_singularity_monitor_reports_a_singular_start():
    """In the built case3 diagram started at the stretched q = 0, the monitor's ports report
    level 1's σ ≈ 0 and, after two ticks, an open event of level 1 that started at t = 0 with
    its minimum σ."""
    s = _with("case3", "q_initial=[0,0,0,0,0,0,0]")
    built = build_scenario(s)
    monitor = built.systems["singularity"]
    assert isinstance(monitor, SingularityMonitor)
    assert _ports(monitor) == (
        ["hierarchy"],
        ["relative_sigma_estimated", "singularity_events_estimated"],
    )
    simulator = Simulator(built.diagram)
    ctx = simulator.get_mutable_context()
    built.plant.SetPositions(built.plant.GetMyMutableContextFromRoot(ctx), np.zeros(7))
    mctx = monitor.GetMyMutableContextFromRoot(ctx)
    sigma = monitor.GetOutputPort("relative_sigma_estimated").Eval(mctx)
    assert sigma.shape == (2,) and sigma[0] < 1e-6
    simulator.AdvanceTo(0.0015)
    events = monitor.GetOutputPort("singularity_events_estimated").Eval(mctx)
    first = [e for e in events if e["level"] == 1][0]
    assert first["start"] == 0.0 and first["min_sigma"] < 1e-6
    assert first["end"] == pytest.approx(0.0015)


def test_limiter_ports_and_first_tick_rate():
    """The limiter's ports; the rate limit starts from the first tick's command (gravity at
    t = 0 passes), then bounds the change to ρ h per tick."""
    dut = TorqueLimiter(num_velocities=7, num_terms=2, effort=EFFORT, rate=1e3, time_step=1e-3)
    assert _ports(dut) == (
        [
            "base_generalized_force_commanded",
            "term_1_generalized_force_commanded",
            "term_2_generalized_force_commanded",
            "task_weight_commanded",
            "torque_sent",
        ],
        [
            "generalized_force_commanded",
            "generalized_force_desired",
            "limiting_estimated",
            "command_limited_estimated",
        ],
    )
    ctx = dut.CreateDefaultContext()
    gravity = np.array([0.0, -60.0, 0.0, 20.0, 0.0, 1.0, 0.0])
    dut.GetInputPort("base_generalized_force_commanded").FixValue(ctx, gravity)
    dut.GetInputPort("term_1_generalized_force_commanded").FixValue(ctx, np.zeros(7))
    dut.GetInputPort("term_2_generalized_force_commanded").FixValue(ctx, np.zeros(7))
    dut.GetInputPort("torque_sent").FixValue(ctx, gravity)
    out = dut.GetOutputPort("generalized_force_commanded")
    np.testing.assert_allclose(out.Eval(ctx), gravity)
    ctx.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(ctx).value())
    step = np.full(7, 5.0)
    dut.GetInputPort("term_2_generalized_force_commanded").FixValue(ctx, step)
    np.testing.assert_allclose(out.Eval(ctx), gravity + 1.0)  # 1 Nm in one 1 ms tick
    # The rate limit sheds the last term (to 1/5), it does not clip.
    np.testing.assert_allclose(dut.GetOutputPort("limiting_estimated").Eval(ctx), [1.0, 0.2, 0.0])
    # Sent, that command lies on its box: the next update records it as limited.
    assert dut.GetOutputPort("command_limited_estimated").Eval(ctx)[0] == 0.0
    dut.GetInputPort("torque_sent").FixValue(ctx, gravity + 1.0)
    ctx.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(ctx).value())
    assert dut.GetOutputPort("command_limited_estimated").Eval(ctx)[0] == 1.0
    dut.GetInputPort("task_weight_commanded").FixValue(ctx, [0.0])
    np.testing.assert_allclose(dut.GetOutputPort("generalized_force_desired").Eval(ctx), gravity)


def test_supervisor_ports_and_fallback_torque():
    """The supervisor's ports; engaged, its torque is β K (q_hold − q) − β B q̇ and the task
    weight 1 − β."""
    dut = SafetySupervisor(
        num_velocities=7,
        effort=EFFORT,
        engage=0.25,
        release=0.1,
        dwell=0.5,
        blend=0.002,
        stiffness=np.full(7, 100.0),
        damping=10.0,
        time_step=1e-3,
    )
    assert _ports(dut) == (
        ["state_estimated", "external_generalized_force_estimated", "loop_fault_estimated"],
        ["task_weight_commanded", "generalized_force_commanded", "safety_state_estimated"],
    )
    ctx = dut.CreateDefaultContext()
    q = np.full(7, 0.2)
    dut.GetInputPort("state_estimated").FixValue(ctx, np.r_[q, np.zeros(7)])
    r = np.zeros(7)
    r[1] = 0.3 * EFFORT[1]
    dut.GetInputPort("external_generalized_force_estimated").FixValue(ctx, r)
    for _ in range(2):
        ctx.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(ctx).value())
    assert dut.GetOutputPort("task_weight_commanded").Eval(ctx)[0] == 0.0
    dut.GetInputPort("state_estimated").FixValue(ctx, np.r_[q + 0.01, np.full(7, 0.1)])
    np.testing.assert_allclose(
        dut.GetOutputPort("generalized_force_commanded").Eval(ctx), np.full(7, -1.0 - 1.0)
    )
    state = dut.GetOutputPort("safety_state_estimated").Eval(ctx)
    assert state[0] == 1.0 and state[3] == 1 and state[4] == pytest.approx(r[1])


def test_safety_config_is_checked_before_simulating():
    """Bad limits, thresholds and supervisor settings are refused by field name."""
    for path, value, field in [
        ("limits.effort", "[1.0, 2.0]", "limits.effort"),
        ("limits.rate", "[-1.0]", "limits.rate"),
        ("limits.task_velocity", "-1.0", "limits.task_velocity"),
        ("hierarchy.singular_end", "0.5", "hierarchy.singular_end"),
        ("safety.release", "0.5", "safety.release"),
        ("safety.engage", "0.0", "safety.engage"),
    ]:
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
            build_scenario(_with("case3", f"{path}={value}"))


# ----------------------------------------------------------------------------------------------
# Simulations (short)
# ----------------------------------------------------------------------------------------------


def test_case3_shows_no_safety_event_and_no_limiting():
    """Case III with the safety layer on (the default): no fallback, no limiting, no singular
    level, and the task errors of the first push stay at today's level (≤ 0.02 mm)."""
    metrics, _ = simulate(load_scenario("case3"), duration=2.0, figures=False, replay=False)
    assert metrics["safety"]["events"] == [] and metrics["safety"]["fallback_s"] == 0.0
    assert metrics["limits"]["saturated_fraction"] == 0.0
    assert metrics["limits"]["peak_applied_ratio"] < 0.5
    assert metrics["singularity"]["events"] == []
    assert len(metrics["singularity"]["min_relative_sigma"]) == 2
    for task in metrics["tasks"]:
        assert task["peak_error_during_pushes"] < 2e-5
        assert task["final_error"] <= task["peak_error"]


def test_safety_stop_engages_within_a_tick_and_resumes():
    """safety_stop: the fallback engages within 5 ms of the estimate crossing its threshold,
    the torques stay within the limits, it is released, and the tasks end within 1 mm."""
    scenario = load_scenario("safety_stop")
    metrics, log = simulate(scenario, duration=3.5, figures=False, replay=False)
    effort = np.asarray(metrics["limits"]["effort_Nm"])
    crossing = np.flatnonzero((np.abs(log["r"]) / effort > scenario.safety.engage).any(axis=1))[0]
    events = metrics["safety"]["events"]
    assert [e["kind"] for e in events] == ["engage", "release"]
    assert events[0]["t"] - log["t"][crossing] <= 5e-3
    assert metrics["limits"]["peak_applied_ratio"] <= 1.0 + 1e-9
    assert 0.3 < metrics["safety"]["fallback_s"] < 2.0
    for task in metrics["tasks"]:
        assert task["final_error"] <= 1e-3


def test_singular_reach_stays_within_the_limits_and_reports_the_singularity():
    """singular_reach (short): no NaN, every applied torque within the limits, the rate within
    1 Nm/ms, and the singular lower level is reported, with its minimum σ."""
    metrics, log = simulate(
        load_scenario("singular_reach"), duration=1.5, figures=False, replay=False
    )
    assert np.all(np.isfinite(log["tau"]))
    assert metrics["limits"]["peak_applied_ratio"] <= 1.0 + 1e-9
    assert metrics["limits"]["peak_rate_Nm_per_ms"] <= 1.0 + 1e-9
    events = metrics["singularity"]["events"]
    assert events and {e["level"] for e in events} >= {2}
    assert all(e["min_sigma"] < metrics["singularity"]["threshold"] for e in events)


def test_a_huge_push_is_refused_before_simulating(capsys):
    """A 1e30 N push never reaches Drake: the CLI refuses it in one line, exit 2."""
    argv = ["run", "case3", "--duration", "0.1", "--set", "pushes[0].force=[0,1e30,0]"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pushes[0].force" in err[0] and "Traceback" not in err[0]


def test_a_drake_solver_failure_is_a_clean_failure_with_partial_outputs(
    tmp_path, capsys, monkeypatch
):
    """With the static push bound lifted, a 1e30 N push makes Drake's contact solver fail at
    runtime: SimulationDiverged with the time and one line, the log, metrics and figures up to
    it written; the CLI prints one line and exits 1."""
    import drake_prioctl.scenario_checks

    monkeypatch.setattr(drake_prioctl.scenario_checks, "MAX_PUSH_FORCE", math.inf)
    sets = [
        "pushes[0].force=[0,1e30,0]",
        "pushes[0].start=0.05",
        "pushes[0].end=0.2",
        "pushes[0].ramp=0.01",
    ]
    with pytest.raises(SimulationDiverged) as info:
        simulate(_with("case3", *sets), duration=0.3, out_dir=tmp_path / "api", replay=False)
    assert 0.05 <= info.value.t <= 0.3 and "\n" not in info.value.reason
    metrics = json.loads((tmp_path / "api" / "metrics.json").read_text())
    assert metrics["diverged"]["t"] == pytest.approx(info.value.t)
    assert (tmp_path / "api" / "log.npz").exists() and (tmp_path / "api" / "tasks.png").exists()
    argv = ["run", "case3", "--duration", "0.3", "--out", str(tmp_path / "cli")]
    argv += [x for s in sets for x in ("--set", s)]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "diverged at t =" in err[0] and "Traceback" not in err[0]
    assert (tmp_path / "cli" / "metrics.json").exists()


def test_a_joint_at_1e6_rad_is_a_clean_failure():
    """q_initial with a joint at 1e6 rad ends in a project error with a one-line message (a
    SimulationDiverged at runtime, or a ConfigError where the static bounds refuse it first),
    never a Drake traceback."""
    with pytest.raises((SimulationDiverged, ConfigError)) as info:
        simulate(
            _with("case3", "q_initial=[1e6,0.5,0,-1.5,0,1,0]"),
            duration=0.2,
            figures=False,
            replay=False,
        )
    assert (
        "\n" not in str(info.value) and "q_initial" in str(info.value) or "t =" in str(info.value)
    )


def test_supervise_approach_mode_hands_over_near_q_d_or_falls_back_on_a_push():
    """Mode APPROACH (a singular start) keeps the joint impedance toward q_d while the arm is
    far from it, hands back to the tasks once every joint is within the tolerance and the
    estimate is calm, and becomes the ordinary fallback (holding where the arm is) on a push."""
    from drake_prioctl.controller.safety import _HOLD, _MODE, APPROACH, FALLBACK, TASKS, supervise

    n = 7
    q_d = np.linspace(0.1, 0.7, n)
    memory = np.zeros(_HOLD + n)
    memory[_MODE], memory[_HOLD:] = APPROACH, q_d
    args = dict(h=1e-3, engage=0.25, release=0.1, dwell=0.0, blend=0.05)
    calm = np.zeros(n)
    far = supervise(memory, q_d - 0.5, calm, calm, 0.0, **args)
    assert far[_MODE] == APPROACH
    near = supervise(memory, q_d - 0.05, calm, calm, 0.0, **args)
    assert near[_MODE] == TASKS
    ratio = calm.copy()
    ratio[3] = 0.3
    pushed = supervise(memory, q_d - 0.5, ratio, ratio, 0.2, **args)
    assert pushed[_MODE] == FALLBACK
    np.testing.assert_array_equal(pushed[_HOLD:], q_d - 0.5)
