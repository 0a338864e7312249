"""Force control on the soft panel (Case I), orientation (Case II), the F/T sensor."""

import copy

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from drake_prioctl.builder import build_scenario
from drake_prioctl.controller.tasks import quaternion_error
from drake_prioctl.errors import ConfigError
from drake_prioctl.models import PAPER_Q, SENSOR_JOINT, TOOL_TIP_FRAME, ToolConfig
from drake_prioctl.run import simulate
from drake_prioctl.scenarios import load_scenario
from drake_prioctl.world.ft_sensor import ForceTorqueSensor
from drake_prioctl.world.scene import add_scene


def _task(metrics, name):
    return next(t for t in metrics["tasks"] if t["name"] == name)


def _sensor_reading_under(F_W: np.ndarray, tau_W: np.ndarray):
    """The sensor's wrench with the arm held still (gravity and the load compensated) while an
    external wrench (tau_W, F_W) acts on the tool at its tip."""
    builder = DiagramBuilder()
    plant, _, _ = add_scene(builder, robot="lwr4plus", tool=ToolConfig(enabled=True))
    ctx0 = plant.CreateDefaultContext()
    plant.SetPositions(ctx0, PAPER_Q)
    tip = plant.GetFrameByName(TOOL_TIP_FRAME)
    from pydrake.multibody.tree import JacobianWrtVariable

    J = plant.CalcJacobianSpatialVelocity(
        ctx0, JacobianWrtVariable.kV, tip, np.zeros(3), plant.world_frame(), plant.world_frame()
    )
    hold = -plant.CalcGravityGeneralizedForces(ctx0) - J.T @ np.r_[tau_W, F_W]
    torque = builder.AddSystem(ConstantVectorSource(hold))
    builder.Connect(torque.get_output_port(), plant.get_actuation_input_port())
    push = ExternallyAppliedSpatialForce()
    push.body_index = plant.GetBodyByName("tool").index()
    push.p_BoBq_B = np.array([0.0, 0.0, 0.10])
    push.F_Bq_W = SpatialForce(tau=tau_W, f=F_W)
    from pydrake.common.value import AbstractValue

    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make([push])))
    builder.Connect(source.get_output_port(), plant.get_applied_spatial_force_input_port())
    sensor = builder.AddSystem(
        ForceTorqueSensor(plant=plant, joint=SENSOR_JOINT, tip_frame=TOOL_TIP_FRAME, time_step=1e-3)
    )
    builder.Connect(plant.get_state_output_port(), sensor.GetInputPort("state"))
    builder.Connect(plant.get_reaction_forces_output_port(), sensor.GetInputPort("reaction_forces"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    plant.SetPositions(plant.GetMyMutableContextFromRoot(sim.get_mutable_context()), PAPER_Q)
    sim.AdvanceTo(0.003)
    ctx = sensor.GetMyContextFromRoot(sim.get_context())
    return sensor.GetOutputPort("wrench_measured").Eval(ctx)


def test_sensor_reads_the_wrench_on_the_environment():
    """With the arm still, the sensor reads f_f = −(wrench applied to the tip), weight removed,
    in world, in every component — the lateral ones included (the reaction is in the tool frame).
    """
    zero = _sensor_reading_under(np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(zero, 0.0, atol=1e-6)
    F = np.array([3.0, -2.0, 4.0])
    tau = np.array([0.1, 0.2, -0.3])
    reading = _sensor_reading_under(F, tau)
    np.testing.assert_allclose(reading[3:], -F, atol=1e-4)
    np.testing.assert_allclose(reading[:3], -tau, atol=1e-4)


def test_sensor_port_names():
    """The sensor's ports are API."""
    builder = DiagramBuilder()
    plant, _, _ = add_scene(builder, robot="lwr4plus", tool=ToolConfig(enabled=True))
    sensor = ForceTorqueSensor(
        plant=plant, joint=SENSOR_JOINT, tip_frame=TOOL_TIP_FRAME, time_step=1e-3
    )
    assert [sensor.get_input_port(i).get_name() for i in range(2)] == ["state", "reaction_forces"]
    assert [sensor.get_output_port(i).get_name() for i in range(3)] == [
        "wrench_measured",
        "force_measured",
        "contact_generalized_force_measured",
    ]
    with pytest.raises(ConfigError, match="sensor.cutoff_hz"):
        ForceTorqueSensor(
            plant=plant,
            joint=SENSOR_JOINT,
            tip_frame=TOOL_TIP_FRAME,
            time_step=1e-3,
            cutoff_hz=-1.0,
        )


def test_force_level_ports():
    """A level with a force task also reads force_measured; other levels do not. Each task
    reads its reference on its own `<task>_desired` input."""
    built = build_scenario(load_scenario("case1"))
    level1, level2 = built.systems["level_1"], built.systems["level_2"]
    names = [t.name for t in level1.tasks]
    assert [level1.get_input_port(i).get_name() for i in range(level1.num_input_ports())] == [
        "hierarchy",
        "external_generalized_force_estimated",
        *[f"{name}_desired" for name in names],
        "force_measured",
    ]
    assert level2.num_input_ports() == 2 + len(level2.tasks)  # level 1 holds still: no input
    assert "ft_sensor" in built.systems


@pytest.fixture(
    scope="module",
    params=[
        pytest.param(4.5, id="through_push_A"),
        pytest.param(None, id="whole_run", marks=pytest.mark.slow),
    ],
)
def case1_runs(request):
    """Case I with and without the observer: through push A (default suite), or whole (slow)."""
    s = load_scenario("case1")
    on, log_on = simulate(s, compensate=True, duration=request.param)
    off, log_off = simulate(s, compensate=False, duration=request.param)
    return on, log_on, off, log_off


def test_case1_force_settles_after_first_contact(case1_runs):
    """Interval I: the tip moves down to the panel; then the force settles to −5 ± 0.1 N within
    1.5 s of first contact, before any push."""
    on, log, _, _ = case1_runs
    force = _task(on, "tip_force_z")
    assert force["time_to_first_contact_s"] is not None and force["time_to_first_contact_s"] > 0.3
    assert force["force_settling_time_s"] is not None and force["force_settling_time_s"] <= 1.5
    t = log["t"]
    first = force["time_to_first_contact_s"]
    settled = (t > first + 1.5) & (t < 2.5)
    np.testing.assert_allclose(log["force"][settled, 2], -5.0, atol=0.1)
    # A sane approach: the tip moves steadily down at no more than |f_d| K_fp / K_fd.
    built = build_scenario(load_scenario("case1"))
    ctx = built.plant.CreateDefaultContext()
    tip = built.plant.GetFrameByName(TOOL_TIP_FRAME)
    samples = np.flatnonzero(t < first - 0.05)[::20]
    z = []
    for k in samples:
        built.plant.SetPositions(ctx, log["q"][k])
        z.append(tip.CalcPoseInWorld(ctx).translation()[2])
    speed = -np.diff(z) / np.diff(t[samples])
    task = built.systems["level_1"].tasks[0]
    limit = abs(task.target[2]) * task.kp[0] / task.kd[0]
    assert speed.max() <= 1.05 * limit and speed[len(speed) // 2 :].min() > 0.5 * limit


def test_case1_force_and_positions_hold_under_pushes(case1_runs):
    """With the observer, during the pushes the force error peak is ≤ 0.5 N and the tip XY error
    peak ≤ 1 mm."""
    on, _, _, _ = case1_runs
    assert _task(on, "tip_force_z")["peak_error_during_pushes"] <= 0.5
    assert _task(on, "tip_xy")["peak_error_during_pushes"] <= 1e-3
    assert on["observer_estimate"]["peak_true"] > 3.0  # the pushes are felt (push A: 3.4 Nm)


def test_case1_without_observer_is_worse(case1_runs):
    """Without the observer, the force error peak and the level-2 error are at least 3× larger."""
    on, _, off, _ = case1_runs
    for name in ("tip_force_z", "wrist_xy"):
        assert (
            _task(off, name)["peak_error_during_pushes"]
            >= 3 * _task(on, name)["peak_error_during_pushes"]
        )


def test_observer_excludes_the_panel_force(constant_push_run):
    """On the panel, under a constant push, r reaches the push's Σ Jᵀ F within 5 % after 5/K_obs
    — the intentional contact is excluded (eq 21)."""
    log, after, relative = constant_push_run(load_scenario("case1"), start=2.0, extra=0.1)
    assert np.abs(log["force"][after, 2]).min() > 4.0, "the tool should be pressing"
    assert relative.max() < 0.05


def test_case2_orientation_holds():
    """Case II with the observer: the orientation error peak is ≤ 0.5° during the pushes and η
    stays near 1."""
    metrics, _ = simulate(load_scenario("case2"))
    ori = _task(metrics, "ee_orientation")
    assert ori["peak_angle_during_pushes_deg"] <= 0.5
    assert ori["min_eta"] > 0.9999
    assert _task(metrics, "wrist_xy")["peak_error_during_pushes"] <= 1e-3


def test_quaternion_error_chooses_eta_nonnegative():
    """The mutual rotation's quaternion is taken with η ≥ 0, and ε is its world-frame vector
    part: a 200° error is corrected as −160° about the same axis."""
    rng = np.random.default_rng(4)
    for _ in range(50):
        R_e = RotationMatrix(RollPitchYaw(rng.uniform(-3, 3, 3))).matrix()
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(-np.pi, np.pi)
        R_err = RotationMatrix(AngleAxis(angle, axis)).matrix()
        R_d = R_err @ R_e  # world-frame rotation from E to D
        eta, eps = quaternion_error(R_d, R_e)
        assert eta >= 0
        np.testing.assert_allclose(eta, abs(np.cos(angle / 2)), atol=1e-12)
        np.testing.assert_allclose(
            eps, np.sign(np.cos(angle / 2)) * np.sin(angle / 2) * axis, atol=1e-9
        )


def test_no_flip_to_eta_minus_one():
    """From a start whose raw quaternion error has η < 0 (a 200° twist about the flange axis),
    the attitude converges to η = 1 the short way (−160°), never toward η = −1."""
    s = load_scenario("case2")
    s.pushes = []
    s.levels[0].tasks[0].kp = [100.0]
    s.levels[0].tasks[0].kd = [20.0]
    # At the default bound on the rate of ε the 160° turn drives joint 7 past its velocity
    # limit, which the loop watchdog treats as a fault; a slower turn keeps it within.
    s.limits.task_angular_velocity = 1.0
    from drake_prioctl.scenarios import resolved

    r = resolved(s)
    built = build_scenario(r)
    ctx = built.plant.CreateDefaultContext()
    built.plant.SetPositions(ctx, r.q_initial)
    R0 = built.plant.GetFrameByName("flange").CalcPoseInWorld(ctx).rotation()
    R_target = R0 @ RotationMatrix.MakeZRotation(np.radians(200.0))
    s.levels[0].tasks[0].target = list(RollPitchYaw(R_target).vector())
    assert np.cos(np.radians(200.0) / 2) < 0  # the raw quaternion of the error has η < 0
    metrics, log = simulate(s, duration=4.0)
    err = log["error_level_1"][:, :3]
    eta = np.sqrt(1 - np.clip(np.sum(err**2, axis=1), 0, 1))
    assert eta[-1] > 0.9999
    assert eta.min() >= 0.0 and eta[0] == pytest.approx(np.cos(np.radians(80.0)), abs=1e-3)
    # The path: the flange's rotation about its own axis, relative to the start, goes the short
    # way from 0 to −160° (the long way would pass +90°).
    twist = []
    for q in log["q"][::50]:
        built.plant.SetPositions(ctx, q)
        rel = R0.inverse() @ built.plant.GetFrameByName("flange").CalcPoseInWorld(ctx).rotation()
        m = rel.matrix()
        twist.append(np.degrees(np.arctan2(m[1, 0], m[0, 0])))
    twist = np.unwrap(np.radians(twist))
    assert np.degrees(twist.max()) < 5.0
    assert np.degrees(twist[-1]) == pytest.approx(-160.0, abs=0.5)


def test_force_bad_input():
    """Force-task mistakes are refused before simulating, naming the field."""
    s = load_scenario("case1")
    wrong_sign = copy.deepcopy(s)
    wrong_sign.levels[0].tasks[0].target = [0.0, 0.0, 5.0]
    with pytest.raises(ConfigError, match=r"levels\[0\]\.tasks\[0\]\.target"):
        build_scenario(wrong_sign)
    overlap = copy.deepcopy(s)
    overlap.levels[0].tasks[1].axes = "xz"
    with pytest.raises(ConfigError, match=r"levels\[0\]\.tasks\[1\]\.axes"):
        build_scenario(overlap)
    no_tool = copy.deepcopy(s)
    no_tool.tool.enabled = False
    with pytest.raises(ConfigError, match="sensor"):
        build_scenario(no_tool)
    intersecting = copy.deepcopy(s)
    intersecting.environment[1].position = [-0.5378, 0.0, 0.30]
    with pytest.raises(ConfigError, match=r"environment\[1\]"):
        build_scenario(intersecting)
    wrong_frame = copy.deepcopy(s)
    wrong_frame.levels[0].tasks[0].frame = "flange"
    with pytest.raises(ConfigError, match=r"levels\[0\]\.tasks\[0\]\.frame"):
        build_scenario(wrong_frame)


def test_sensor_noise_and_filter():
    """Sensor noise is repeatable (a function of the tick) and the low-pass filter reduces it.

    The noise stays below the force task's contact threshold (0.2 N): above it the contact-gated
    integral would start during the approach (see SensorConfig)."""

    def reading(noise, cutoff):
        s = load_scenario("case1")
        s.pushes = []
        s.sensor.noise_std, s.sensor.cutoff_hz = noise, cutoff
        _, log = simulate(s, duration=0.4)
        return log["force"][50:]

    raw = reading(0.04, 0.0)
    np.testing.assert_array_equal(raw, reading(0.04, 0.0))
    assert 0.03 < raw[:, 2].std() < 0.05
    filtered = reading(0.04, 10.0)
    assert filtered[:, 2].std() < 0.5 * raw[:, 2].std()


def test_case1_first_contact_is_clean(case1_runs):
    """Shipped Case I touches the panel without a large overshoot: the first-contact peak is at
    most 1.2 |f_d|, with the observer and without (issue 8)."""
    for metrics in (case1_runs[0], case1_runs[2]):
        force = _task(metrics, "tip_force_z")
        assert force["first_contact_overshoot"] <= 0.2
        assert force["first_contact_peak"] == pytest.approx(
            force["force_desired"] * (1 + force["first_contact_overshoot"])
        )


def test_case1_needs_no_limiting_and_no_safety_event(case1_runs):
    """Shipped Case I, first contact included, stays inside the safety layer's limits: no tick
    is limited (the rate limit included: K_fd blends into kd_contact as the force rises), no
    fallback and no singular level (issue 7)."""
    for metrics in (case1_runs[0], case1_runs[2]):
        assert metrics["limits"]["saturated_fraction"] == 0.0
        assert metrics["limits"]["peak_rate_Nm_per_ms"] < 1.0
        assert metrics["safety"]["events"] == [] and metrics["singularity"]["events"] == []


def test_contact_weight_blends_the_damping_smoothly():
    """K_fd moves from kd to kd_contact with a C¹ weight of |f_f|: 0 below the contact
    threshold, 1 from |f_d| on, monotone between (so no torque step at first contact)."""
    from drake_prioctl.builder import make_tasks
    from drake_prioctl.models import make_model_plant
    from drake_prioctl.scenarios import resolved

    s = resolved(load_scenario("case1"))
    plant = make_model_plant(robot=s.robot, time_step=s.time_step, tool=s.tool)
    (task,) = [t for level in make_tasks(plant, s) for t in level if t.kind == "force"]
    forces = np.linspace(0.0, 6.0, 61)
    w = np.array([task.contact_weight(np.array([0.0, 0.0, -f])) for f in forces])
    assert np.all(w[forces <= task.contact_threshold] == 0.0)
    assert np.all(w[forces >= 5.0] == 1.0)
    assert np.all(np.diff(w) >= 0.0) and np.max(np.diff(w)) < 0.1
