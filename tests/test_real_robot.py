"""The real robot (issue 8): two plants, robot errors, friction, sensing, delay, the residual split
and the realistic twins of the three cases."""

import copy

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus

from drake_prioctl.builder import build_scenario
from drake_prioctl.controller.tare import ResidualTare
from drake_prioctl.errors import ConfigError
from drake_prioctl.overrides import apply_overrides, parse_assignment
from drake_prioctl.run import simulate
from drake_prioctl.scenarios import (
    JointFrictionConfig,
    LinkErrorConfig,
    PayloadConfig,
    RobotErrorsConfig,
    load_scenario,
    resolved,
)
from drake_prioctl.world.friction import JointFriction, coulomb_stribeck
from drake_prioctl.world.scene import PAYLOAD_BODY, add_scene
from drake_prioctl.world.sensing import JitteredDelay, JointSensing


def _errors() -> RobotErrorsConfig:
    """The realistic robot of the shipped twins."""
    return load_scenario("case3_real").robot_errors


def _case3(*, errors: bool, pushes: bool = True, sensing: bool = False):
    s = load_scenario("case3_real" if sensing else "case3")
    if errors:
        s.robot_errors = _errors()
    elif sensing:
        s.robot_errors = RobotErrorsConfig()
    if not pushes:
        s.pushes = []
    return s


def _torque_at(scenario, x: np.ndarray) -> np.ndarray:
    built = build_scenario(scenario)
    context = built.diagram.CreateDefaultContext()
    built.plant.SetPositionsAndVelocities(built.plant.GetMyMutableContextFromRoot(context), x)
    total = built.systems["torque_sum"]
    return total.get_output_port().Eval(total.GetMyContextFromRoot(context)), built


def test_controller_cannot_read_the_simulated_robot():
    """The controller's torque at a given state is bit-identical whether or not the simulated
    robot has robot_errors, while the two simulated robots' dynamics differ: the controller
    computes with its own nominal model and reads nothing of the simulated plant's parameters."""
    s = _case3(errors=False)
    q = np.asarray(resolved(s).q_initial) + 0.05
    x = np.concatenate([q, np.linspace(-0.2, 0.2, 7)])
    nominal, built_nominal = _torque_at(s, x)
    perturbed, built_real = _torque_at(_case3(errors=True), x)
    np.testing.assert_array_equal(nominal, perturbed)
    assert built_real.systems["model_plant"] is not built_real.plant
    masses = []
    for plant in (built_nominal.plant, built_real.plant, built_real.systems["model_plant"]):
        ctx = plant.CreateDefaultContext()
        plant.SetPositions(ctx, q)
        masses.append(plant.CalcMassMatrix(ctx))
    assert np.abs(masses[1] - masses[0]).max() > 1e-2  # the simulated robots differ
    np.testing.assert_array_equal(masses[2], masses[0])  # the model is the nominal robot


def test_robot_errors_change_the_simulated_plant():
    """robot_errors scale and offset a link's mass, move its centre of mass, scale its inertia,
    weld a payload at the flange, add joint damping and scale the rotor inertia."""
    errors = RobotErrorsConfig(
        links=[
            LinkErrorConfig(
                link="lwr_3_link",
                mass_scale=1.2,
                mass_offset=0.1,
                com_offset=[0.0, 0.01, 0.0],
                inertia_scale=0.5,
            )
        ],
        payload=PayloadConfig(mass=0.3, com=[0.0, 0.0, 0.03]),
        friction=JointFrictionConfig(viscous=[0.7]),
        rotor_inertia_scale=[1.1],
    )
    plants = []
    for e in (None, errors):
        plant, _, _ = add_scene(DiagramBuilder(), robot="lwr4plus", robot_errors=e)
        plants.append(plant)
    nominal, real = plants
    a, b = nominal.GetBodyByName("lwr_3_link"), real.GetBodyByName("lwr_3_link")
    assert b.default_mass() == pytest.approx(1.2 * a.default_mass() + 0.1)
    np.testing.assert_allclose(b.default_com(), a.default_com() + [0.0, 0.01, 0.0])
    I_a = a.default_rotational_inertia().ShiftToCenterOfMass(a.default_mass(), a.default_com())
    I_b = b.default_rotational_inertia().ShiftToCenterOfMass(b.default_mass(), b.default_com())
    np.testing.assert_allclose(I_b.CopyToFullMatrix3(), 0.5 * I_a.CopyToFullMatrix3(), atol=1e-12)
    assert real.GetBodyByName(PAYLOAD_BODY).default_mass() == 0.3
    assert not nominal.HasBodyNamed(PAYLOAD_BODY)
    joint = real.GetJointByName("lwr_a1_joint")
    assert joint.default_damping() == pytest.approx(0.7)
    assert nominal.GetJointByName("lwr_a1_joint").default_damping() == 0.0
    rotor = [
        p.get_joint_actuator(p.GetJointActuatorIndices()[0]).default_rotor_inertia() for p in plants
    ]
    assert rotor[1] == pytest.approx(1.1 * rotor[0])


def test_robot_errors_bad_input():
    """Bad robot_errors and sensing entries are refused with their field path, before simulating."""
    cases = [
        ("robot_errors.links[0].link", lambda s: s.robot_errors.links.append(LinkErrorConfig())),
        (
            "robot_errors.links[0].mass_scale",
            lambda s: s.robot_errors.links.append(LinkErrorConfig("lwr_2_link", mass_scale=0)),
        ),
        (
            "robot_errors.friction.coulomb",
            lambda s: setattr(s.robot_errors.friction, "coulomb", [1, 2]),
        ),
        ("robot_errors.payload.mass", lambda s: setattr(s.robot_errors.payload, "mass", -1.0)),
        ("sensing.velocity", lambda s: setattr(s.sensing, "velocity", "estimated")),
        ("sensing.command_delay_ticks", lambda s: setattr(s.sensing, "command_jitter_ticks", 2)),
        ("sensor.bias", lambda s: setattr(s.sensor, "bias", [0.1])),
    ]
    for field, spoil in cases:
        s = load_scenario("case3")
        spoil(s)
        with pytest.raises(ConfigError) as info:
            resolved(s)
        assert info.value.field == field


def test_joint_friction_system():
    """JointFriction outputs −[τ_c + (τ_s − τ_c) e^{−(v/v_s)²}] tanh(v/v_ε): the breakaway τ_s
    near rest, τ_c when sliding, opposing the motion; its port names are API; a smoothing
    velocity too small for the explicit step is refused."""
    kw = dict(
        num_velocities=2,
        coulomb=[1.0, 0.5],
        static=[1.2, 0.6],
        stribeck_velocity=0.05,
        smoothing_velocity=0.01,
        time_step=1e-3,
        inertia=[1.0, 1.0],
    )
    friction = JointFriction(**kw)
    assert friction.get_input_port(0).get_name() == "state"
    assert friction.get_output_port(0).get_name() == "generalized_force"
    context = friction.CreateDefaultContext()
    friction.get_input_port(0).FixValue(context, [0.0, 0.0, 0.06, -1.0])
    tau = friction.get_output_port(0).Eval(context)
    np.testing.assert_allclose(tau, coulomb_stribeck(np.array([0.06, -1.0]), *_law(kw)))
    assert tau[0] < -1.0 and tau[1] == pytest.approx(0.5, rel=1e-6)
    assert coulomb_stribeck(np.array([0.05]), *_law(kw, 0))[0] < -1.05  # the Stribeck peak
    with pytest.raises(ConfigError, match="smoothing_velocity"):
        JointFriction(**{**kw, "smoothing_velocity": 1e-4, "inertia": [0.01, 0.01]})


def _law(kw, joint=None):
    pick = (
        (lambda a: np.asarray(a)) if joint is None else (lambda a: np.asarray(a[joint : joint + 1]))
    )
    return (
        pick(kw["coulomb"]),
        pick(kw["static"]),
        kw["stribeck_velocity"],
        kw["smoothing_velocity"],
    )


def test_joint_sensing_measures_like_an_encoder():
    """JointSensing quantizes q to whole counts, draws its noise from (seed, tick) alone, and
    differentiates the measured q into a velocity that converges to the true one through its
    low-pass filter; its port names are API."""
    kw = dict(num_positions=2, resolution=1e-4, noise_std=0.0, time_step=1e-3, seed=3)
    plain = JointSensing(differentiate=True, cutoff_hz=0.0, **kw)
    assert [plain.get_input_port(0).get_name(), plain.get_output_port(0).get_name()] == [
        "state",
        "state_measured",
    ]
    q_m = plain.measure_position(np.array([0.12345678, -0.5]), 7)
    np.testing.assert_allclose(q_m / 1e-4, np.round(q_m / 1e-4), atol=1e-9)
    assert np.abs(q_m - [0.12345678, -0.5]).max() <= 0.5e-4
    noisy = JointSensing(differentiate=True, cutoff_hz=0.0, **{**kw, "noise_std": 1e-3})
    q = np.array([0.1, 0.2])
    np.testing.assert_array_equal(noisy.measure_position(q, 5), noisy.measure_position(q, 5))
    assert not np.array_equal(noisy.measure_position(q, 5), noisy.measure_position(q, 6))
    filtered = JointSensing(differentiate=True, cutoff_hz=50.0, **{**kw, "resolution": 0.0})
    w = np.array([0.3, -0.2])  # a constant true velocity
    memory = np.zeros(4)
    for k in range(200):
        memory = filtered.step(memory, np.concatenate([w * k * 1e-3, w]), k)
    np.testing.assert_allclose(memory[2:], w, rtol=1e-6)


def test_command_delay_applies_the_command_k_ticks_late():
    """With a k-tick delay the plant applies the command the controller computed k ticks
    earlier, exactly; with jitter, one of the k … k+J previous commands."""
    for jitter in (0, 2):
        s = _case3(errors=False, pushes=False, sensing=True)
        s.sensing.command_delay_ticks = 2
        s.sensing.command_jitter_ticks = jitter
        built = build_scenario(s)
        simulator = Simulator(built.diagram)
        context = simulator.get_mutable_context()
        plant_context = built.plant.GetMyMutableContextFromRoot(context)
        built.plant.SetPositions(plant_context, built.scenario.q_initial)
        # The command as sent: the torque limiter's output (the safety layer is on by default).
        sent = built.systems["limiter"].GetOutputPort("generalized_force_commanded")
        commands, applied = [], []

        def record(root, sent=sent, plant=built.plant, commands=commands, applied=applied):
            commands.append(sent.Eval(sent.get_system().GetMyContextFromRoot(root)).copy())
            applied.append(
                plant.get_net_actuation_output_port().Eval(plant.GetMyContextFromRoot(root)).copy()
            )
            return EventStatus.Succeeded()

        simulator.set_monitor(record)
        simulator.AdvanceTo(0.05)
        commands, applied = np.array(commands), np.array(applied)
        k = 2
        for j in range(k + 1 + jitter, len(applied)):
            late = [np.array_equal(applied[j], commands[j - 1 - k - i]) for i in range(jitter + 1)]
            assert any(late), j
        if jitter:
            assert isinstance(built.systems["command_delay"], JitteredDelay)


def test_observer_estimates_what_the_model_misses():
    """On a robot with model errors and friction, read ideally, the residual r follows d — the
    generalized force the nominal model misses, from the two plants — to within its lag, while
    against the pushes alone it is off by the model part; on the nominal robot d is the pushes
    to 1e-9 Nm."""
    metrics, _ = simulate(_case3(errors=False), duration=1.2, figures=False, replay=False)
    assert metrics["observer_estimate"]["peak_model_part"] < 1e-9
    s = _case3(errors=True)
    s.observer.tare_duration = 0.5  # at rest until the first push at 1.0 s
    metrics, _ = simulate(s, duration=1.2, figures=False, replay=False)
    est = metrics["observer_estimate"]
    assert est["peak_model_part"] > 1.0
    assert est["peak_error_vs_all"] < 0.05 * est["peak_model_part"]
    assert est["peak_error_vs_pushes"] > 0.5 * est["peak_model_part"]
    # The tare removes the offset at rest: the tared r is close to the push alone (what it
    # cannot remove is the friction, which changes once the push moves the arm).
    assert est["rms_error_vs_pushes_tared"] < 0.25 * est["rms_error_vs_pushes"]


def test_residual_tare_removes_the_offset_at_rest():
    """ResidualTare outputs r minus the mean of r over its window: a constant offset seen at
    rest is removed, and what changes after the window passes through; port names are API."""
    tare = ResidualTare(num_velocities=2, duration=0.005, time_step=1e-3)
    assert tare.get_input_port(0).get_name() == "external_generalized_force_estimated"
    assert tare.get_output_port(0).get_name() == "contact_generalized_force_estimated"
    simulator = Simulator(tare)
    context = simulator.get_mutable_context()
    tare.get_input_port(0).FixValue(context, [1.5, -0.5])
    simulator.AdvanceTo(0.02)
    np.testing.assert_allclose(tare.get_output_port(0).Eval(context), 0.0, atol=1e-12)
    tare.get_input_port(0).FixValue(context, [2.0, -0.5])
    simulator.AdvanceTo(0.03)
    np.testing.assert_allclose(tare.get_output_port(0).Eval(context), [0.5, 0.0], atol=1e-12)


def test_observer_contact_filter():
    """observer.contact_cutoff_hz low-passes the J_fᵀ f_f the observer excludes, and only that
    term: with an unfiltered noisy F/T sensor (σ = 0.1 N) the panel's force stays excluded —
    r at rest in contact is no larger than without the filter — and the filter is wired only
    when asked. (Measured: r's noise barely changes, 0.0134 → 0.0131 N m, since r is already a
    1/K_obs low-pass of that term; the sensor's own cutoff_hz is what quiets the force loop.)"""
    size = []
    for cutoff in (0.0, 30.0):
        s = load_scenario("case1")
        s.sensor.noise_std = 0.1
        s.levels[0].tasks[0].contact_threshold = 0.5  # above the noise
        s.observer.contact_cutoff_hz = cutoff
        _, log = simulate(s, duration=1.7, figures=False, replay=False)
        assert ("contact_filter" in build_scenario(s).systems) == (cutoff > 0)
        at_rest = log["t"] > 1.4  # in contact (first contact ≈ 1 s), before the pushes
        size.append(float(np.abs(log["r"][at_rest]).max()))
    assert size[1] <= 1.1 * size[0] and size[1] < 0.2


def test_realistic_runs_repeat_bit_for_bit():
    """case1_real — noise, quantization, friction and delay — gives the same log twice with the
    same seeds, and a different one with another sensing seed."""
    s = load_scenario("case1_real")
    logs = [simulate(s, duration=0.15, figures=False, replay=False)[1] for _ in range(2)]
    for key in logs[0]:
        np.testing.assert_array_equal(logs[0][key], logs[1][key], err_msg=key)
    other = copy.deepcopy(s)
    other.sensing.seed += 1
    _, log = simulate(other, duration=0.15, figures=False, replay=False)
    assert not np.array_equal(log["q"], logs[0]["q"])


@pytest.fixture(scope="module")
def case3_real_short():
    """case3_real up to the end of its first push (A, the upper arm, 1.0–3.0 s), with and
    without the observer."""
    s = load_scenario("case3_real")
    return [simulate(s, duration=2.2, compensate=c, figures=False, replay=False)[0] for c in (1, 0)]


def _peak(metrics, name):
    return next(t for t in metrics["tasks"] if t["name"] == name)["peak_error_during_pushes"]


def test_case3_real_first_push_short(case3_real_short):
    """Short case3_real: during its first push the realistic robot keeps level 1 within 1 mm and
    level 2 within 2 mm with the observer, and both are at least 5× worse without it."""
    on, off = case3_real_short
    assert _peak(on, "ee_xyz") <= 1e-3 and _peak(on, "wrist_xy") <= 2e-3
    for name in ("ee_xyz", "wrist_xy"):
        assert _peak(off, name) >= 5 * _peak(on, name)


def _done_when(name):
    s = load_scenario(name)
    return [simulate(s, compensate=c, figures=False, replay=False)[0] for c in (True, False)]


@pytest.mark.slow
def test_case1_real_done_when():
    """case1_real whole: with the observer, force ≤ 0.5 N and tip XY ≤ 1 mm during the pushes,
    first-contact overshoot ≤ 0.2, and every task ≥ 5× worse without the observer."""
    on, off = _done_when("case1_real")
    assert _peak(on, "tip_force_z") <= 0.5 and _peak(on, "tip_xy") <= 1e-3
    force = next(t for t in on["tasks"] if t["kind"] == "force")
    assert force["first_contact_overshoot"] <= 0.2
    for task in on["tasks"]:
        assert _peak(off, task["name"]) >= 5 * _peak(on, task["name"]), task["name"]


@pytest.mark.slow
def test_case2_real_done_when():
    """case2_real whole: attitude ≤ 0.5°, wrist ≤ 1 mm during the pushes, ratio ≥ 5× on each."""
    on, off = _done_when("case2_real")
    assert np.degrees(_peak(on, "ee_orientation")) <= 0.5 and _peak(on, "wrist_xy") <= 1e-3
    for task in on["tasks"]:
        assert _peak(off, task["name"]) >= 5 * _peak(on, task["name"]), task["name"]


@pytest.mark.slow
def test_case3_real_done_when():
    """case3_real whole: level 1 ≤ 1 mm, level 2 ≤ 2 mm, ratio ≥ 5×, and after the last push the
    null space is back at q_d within the friction stick band max τ_s/K plus 0.005 rad."""
    on, off = _done_when("case3_real")
    assert _peak(on, "ee_xyz") <= 1e-3 and _peak(on, "wrist_xy") <= 2e-3
    for task in on["tasks"]:
        assert _peak(off, task["name"]) >= 5 * _peak(on, task["name"]), task["name"]
    assert on["nullspace"]["final_joint_error"] <= on["nullspace"]["stick_band"] + 0.005


def test_first_contact_is_the_tools_true_contact_not_the_sensors_start_transient():
    """On case1_real with a noisier, unfiltered F/T reading (0.25 N, no low-pass) the reading
    passes the 0.5 N contact threshold in the first 20 ms, long before the tool reaches the
    panel; the metric's first contact is the tool's true one, from the plant's contact results,
    and the measured crossing is kept beside it. (The shipped sensor with seed 3 crossed it too,
    from the start-up fall the delay line caused; the line now starts with the first command.)"""
    sets = ["sensor.seed=3", "sensor.noise_std=0.25", "sensor.cutoff_hz=0.0"]
    scenario = apply_overrides(load_scenario("case1_real"), [parse_assignment(a) for a in sets])
    metrics, log = simulate(scenario, duration=1.2, figures=False, replay=False)
    (force,) = [t for t in metrics["tasks"] if t["kind"] == "force"]
    assert force["first_measured_contact_s"] < 0.05
    first = force["time_to_first_contact_s"]
    assert 0.5 < first < 1.2
    # Before the true contact the reading is noise, well below the 5 N target; the approach
    # interval of the figures ends at the true contact.
    before = log["t"] < first
    assert float(np.abs(log["force"][before]).max()) < 2.0
    assert metrics["intervals"][0] == {"label": "I", "start": 0.0, "end": first}
