"""The baseline controllers alone (FixValue): torques at a fixed state against hand formulas,
their ports, the gain mapping, and the `controller:` field."""

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

from drake_prioctl.baselines.impedance import CartesianImpedanceController
from drake_prioctl.baselines.joint_pd_id import JointPdInverseDynamics
from drake_prioctl.baselines.monitor import TaskErrorMonitor
from drake_prioctl.baselines.operational_space import OperationalSpaceController
from drake_prioctl.builder import build_scenario, make_baseline, make_tasks
from drake_prioctl.errors import ConfigError
from drake_prioctl.models import PAPER_Q, make_model_plant
from drake_prioctl.run import simulate
from drake_prioctl.scenarios import load_scenario, resolved

KP, KD, K_NULL, D_NULL = 900.0, 60.0, 30.0, 6.0  # case3's gains


@pytest.fixture(scope="module")
def case3():
    """Case III's tasks on a robot-only plant, a moving state x and the hand-computed terms."""
    scenario = resolved(load_scenario("case3"))
    plant = make_model_plant(robot="lwr4plus", time_step=0.0)
    levels = make_tasks(plant, scenario)
    rng = np.random.default_rng(7)
    q = np.asarray(PAPER_Q) + 0.1 * rng.standard_normal(7)
    v = 0.5 * rng.standard_normal(7)
    ctx = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(ctx, np.r_[q, v])
    W = plant.world_frame()
    terms = {"M": plant.CalcMassMatrix(ctx)}
    terms["h"] = plant.CalcBiasTerm(ctx) - plant.CalcGravityGeneralizedForces(ctx)
    for i, (frame, rows) in enumerate([("flange", [0, 1, 2]), ("wrist", [0, 1])]):
        F = plant.GetFrameByName(frame)
        J = plant.CalcJacobianTranslationalVelocity(ctx, JacobianWrtVariable.kV, F, [0] * 3, W, W)
        b = plant.CalcBiasTranslationalAcceleration(ctx, JacobianWrtVariable.kV, F, [0] * 3, W, W)
        x = F.CalcPoseInWorld(ctx).translation()
        target = levels[i][0].target
        terms[f"J{i + 1}"] = J[rows]
        terms[f"b{i + 1}"] = b.reshape(-1)[rows]
        terms[f"e{i + 1}"] = (target - x)[rows]
        terms[f"a{i + 1}"] = KP * (target - x)[rows] - KD * J[rows] @ v
    terms["tau0"] = K_NULL * (np.asarray(scenario.q_initial) - q) - D_NULL * v
    yield scenario, plant, levels, np.r_[q, v], terms


def _torque(system, x):
    context = system.CreateDefaultContext()
    system.GetInputPort("state_estimated").FixValue(context, x)
    return system.GetOutputPort("generalized_force_commanded").Eval(context)


def _posture(scenario):
    n = scenario.nullspace
    return dict(q_desired=n.q_desired, stiffness=n.stiffness, damping=n.damping)


def test_osc_torque_is_khatib_1987(case3):
    """osc: τ = J₁ᵀΛ₁(ẍ₁ − J̇₁q̇) + (I − J₁ᵀJ₁^#ᵀ)[J₂ᵀΛ₂(ẍ₂ − J̇₂q̇) + τ₀] + C q̇ + g, so the
    flange gets exactly its command while the wrist and the posture share N₁."""
    scenario, plant, levels, x, t = case3
    dut = OperationalSpaceController(plant=plant, levels=levels, **_posture(scenario))
    Minv = np.linalg.inv(t["M"])
    L1 = np.linalg.inv(t["J1"] @ Minv @ t["J1"].T)
    L2 = np.linalg.inv(t["J2"] @ Minv @ t["J2"].T)
    N1T = np.eye(7) - t["J1"].T @ L1 @ t["J1"] @ Minv
    expected = (
        t["J1"].T @ L1 @ (t["a1"] - t["b1"])
        + N1T @ (t["J2"].T @ L2 @ (t["a2"] - t["b2"]) + t["tau0"])
        + t["h"]
    )
    tau = _torque(dut, x)
    np.testing.assert_allclose(tau, expected, rtol=1e-9, atol=1e-9)
    qdd = Minv @ (tau - t["h"])
    np.testing.assert_allclose(t["J1"] @ qdd + t["b1"], t["a1"], atol=1e-8)
    assert np.linalg.norm(t["J2"] @ qdd + t["b2"] - t["a2"]) > 1e-3  # level 2 is not decoupled


def test_osc_strict_torque_is_sentis_khatib(case3):
    """osc_strict: F₂ acts through J₂N₁ and the posture through N₁N₂|₁ (hand formula), so both
    levels get exactly their commanded accelerations."""
    scenario, plant, levels, x, t = case3
    dut = OperationalSpaceController(plant=plant, levels=levels, strict=True, **_posture(scenario))
    Minv = np.linalg.inv(t["M"])
    J1, J2 = t["J1"], t["J2"]
    L1 = np.linalg.inv(J1 @ Minv @ J1.T)
    F1 = L1 @ (t["a1"] - t["b1"])
    N1 = np.eye(7) - Minv @ J1.T @ L1 @ J1
    J21 = J2 @ N1
    L21 = np.linalg.inv(J21 @ Minv @ J21.T)
    F2 = L21 @ (t["a2"] - t["b2"] - J2 @ Minv @ J1.T @ F1)
    N = N1 @ (np.eye(7) - Minv @ J21.T @ L21 @ J21)
    expected = J1.T @ F1 + J21.T @ F2 + N.T @ t["tau0"] + t["h"]
    tau = _torque(dut, x)
    np.testing.assert_allclose(tau, expected, rtol=1e-9, atol=1e-9)
    qdd = Minv @ (tau - t["h"])
    np.testing.assert_allclose(J1 @ qdd + t["b1"], t["a1"], atol=1e-8)
    np.testing.assert_allclose(J2 @ qdd + t["b2"], t["a2"], atol=1e-8)


def test_impedance_torque_is_franka_style(case3):
    """impedance: τ = Jᵀ(K x̃ − D J q̇) + (I − JᵀJ^+ᵀ)τ₀ + C q̇ + g with K = K_p Λ₀, D = K_d Λ₀ at
    q_initial (the equivalent stiffness), J the stacked flange and wrist Jacobians."""
    scenario, plant, levels, x, t = case3
    dut = CartesianImpedanceController(
        plant=plant, levels=levels, q_reference=scenario.q_initial, **_posture(scenario)
    )
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, scenario.q_initial)
    J0 = np.vstack([task.jacobian(plant, ctx) for level in levels for task in level])
    Lambda0 = np.linalg.inv(J0 @ np.linalg.inv(plant.CalcMassMatrix(ctx)) @ J0.T)
    np.testing.assert_allclose(dut.K, KP * Lambda0, rtol=1e-12)
    np.testing.assert_allclose(dut.D, KD * Lambda0, rtol=1e-12)
    J = np.vstack([t["J1"], t["J2"]])
    e = np.r_[t["e1"], t["e2"]]
    v = x[7:]
    null_T = np.eye(7) - J.T @ np.linalg.pinv(J.T)
    expected = J.T @ (KP * Lambda0 @ e - KD * Lambda0 @ (J @ v)) + null_T @ t["tau0"] + t["h"]
    np.testing.assert_allclose(_torque(dut, x), expected, rtol=1e-9, atol=1e-9)


def test_joint_pd_id_is_inverse_dynamics_toward_q_d(case3):
    """joint_pd_id (Drake's InverseDynamicsController): τ = M(K_p q̃ − K_d q̇) + C q̇ + g with
    level 1's K_p, K_d on every joint (the same end-effector stiffness K_p Λ)."""
    scenario, plant, levels, x, t = case3
    s = resolved(load_scenario("case3"))
    s.controller = "joint_pd_id"
    dut = make_baseline(plant, s, levels)
    assert isinstance(dut, JointPdInverseDynamics)
    np.testing.assert_allclose(dut.kp, KP)
    np.testing.assert_allclose(dut.kd, KD)
    q, v = x[:7], x[7:]
    expected = t["M"] @ (KP * (np.asarray(s.q_initial) - q) - KD * v) + t["h"]
    np.testing.assert_allclose(_torque(dut, x), expected, rtol=1e-8, atol=1e-7)


def test_port_names_and_monitor(case3):
    """Every baseline has exactly state_estimated → generalized_force_commanded (port names are
    API); the monitor reports the tasks' x̃ at the state."""
    scenario, plant, levels, x, t = case3
    for name in ("osc", "osc_strict", "impedance", "joint_pd_id"):
        s = resolved(load_scenario("case3"))
        s.controller = name
        dut = make_baseline(plant, s, levels)
        inputs = [dut.get_input_port(i).get_name() for i in range(dut.num_input_ports())]
        outputs = [dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())]
        assert (inputs, outputs) == (["state_estimated"], ["generalized_force_commanded"]), name
    monitor = TaskErrorMonitor(plant=plant, tasks=levels[1])
    context = monitor.CreateDefaultContext()
    monitor.GetInputPort("state_estimated").FixValue(context, x)
    np.testing.assert_allclose(monitor.GetOutputPort("task_error").Eval(context), t["e2"])


def test_controller_field_errors():
    """A misspelt controller and a baseline asked to run a force task are ConfigErrors that name
    the field, before anything is simulated."""
    s = load_scenario("case3")
    s.controller = "oscc"
    with pytest.raises(ConfigError, match=r"controller: got 'oscc'.*did you mean 'osc'"):
        resolved(s)
    s = load_scenario("case1")
    s.controller = "impedance"
    with pytest.raises(ConfigError, match=r"controller: got 'impedance'.*force task"):
        build_scenario(s)


@pytest.mark.parametrize("controller", ["osc", "impedance", "joint_pd_id"])
def test_baseline_runs_give_the_same_metrics(controller):
    """A baseline's run yields the same metrics keys as the prioritized one's, with no observer
    estimate or priority audit, and a finite measured task error under a push."""
    s = load_scenario("case3")
    s.pushes = s.pushes[1:2]
    s.pushes[0].start, s.pushes[0].end, s.pushes[0].ramp = 0.05, 0.3, 0.05
    ours, _ = simulate(s, duration=0.3)
    theirs, log = simulate(s, duration=0.3, controller=controller)
    assert set(theirs) == set(ours)
    assert [set(t) for t in theirs["tasks"]] == [set(t) for t in ours["tasks"]]
    assert theirs["controller"] == controller and not theirs["observer"]
    assert theirs["observer_estimate"] is None and theirs["priority_audit"] is None
    peak = theirs["tasks"][0]["peak_error_during_pushes"]
    assert 0 < peak < 0.01 and peak > 5 * ours["tasks"][0]["peak_error_during_pushes"]
    assert np.all(np.isfinite(log["tau"]))
