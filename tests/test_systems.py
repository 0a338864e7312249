"""Each LeafSystem alone (FixValue), the torque law of eq 19, and the port names (they are API)."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

from drake_prioctl.builder import build_scenario, make_tasks
from drake_prioctl.controller.dynamics import ArmDynamicsSystem, GravityCoriolisCompensation
from drake_prioctl.controller.hierarchy_system import TaskHierarchy
from drake_prioctl.controller.null_space import NullSpaceImpedance
from drake_prioctl.controller.observer import MomentumObserver
from drake_prioctl.controller.task_level import TaskLevelController
from drake_prioctl.models import PAPER_Q, add_robot
from drake_prioctl.scenarios import load_scenario, resolved
from drake_prioctl.world.pushes import Push, PushSource


def _ports(system):
    inputs = [system.get_input_port(i).get_name() for i in range(system.num_input_ports())]
    outputs = [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]
    return inputs, outputs


@pytest.fixture(scope="module")
def case3():
    """The Case III controller on a robot-only plant, with a random moving state."""
    scenario = resolved(load_scenario("case3"))
    plant = MultibodyPlant(1e-3)
    add_robot(plant, "lwr4plus")
    plant.Finalize()
    levels = make_tasks(plant, scenario)
    hierarchy = TaskHierarchy(plant=plant, levels=levels, q_reference=scenario.q_initial)
    hierarchy.dynamics = ArmDynamicsSystem(plant=plant)
    rng = np.random.default_rng(3)
    x = np.r_[np.asarray(PAPER_Q) + 0.1 * rng.standard_normal(7), 0.5 * rng.standard_normal(7)]
    return scenario, plant, levels, hierarchy, x


def _dynamics(hierarchy, x):
    """The arm_dynamics value at x, through the ArmDynamicsSystem's port."""
    ctx = hierarchy.dynamics.CreateDefaultContext()
    hierarchy.dynamics.GetInputPort("state_estimated").FixValue(ctx, x)
    return hierarchy.dynamics.GetOutputPort("arm_dynamics").Eval(ctx)


def _snapshot(hierarchy, x):
    ctx = hierarchy.CreateDefaultContext()
    hierarchy.GetInputPort("arm_dynamics").FixValue(
        ctx, AbstractValue.Make(_dynamics(hierarchy, x))
    )
    return hierarchy.GetOutputPort("hierarchy").Eval(ctx)


def test_port_names():
    """Every public system exposes exactly the documented ports."""
    plant = MultibodyPlant(1e-3)
    add_robot(plant, "lwr4plus")
    plant.Finalize()
    scenario = resolved(load_scenario("case3"))
    levels = make_tasks(plant, scenario)
    expected = {
        ArmDynamicsSystem(plant=plant): (["state_estimated"], ["arm_dynamics"]),
        TaskHierarchy(plant=plant, levels=levels, q_reference=PAPER_Q): (
            ["arm_dynamics"],
            ["hierarchy"],
        ),
        TaskLevelController(level=0, tasks=levels[0], num_velocities=7): (
            ["hierarchy", "external_generalized_force_estimated"]
            + [f"{task.name}_desired" for task in levels[0]],
            ["generalized_force_commanded", "task_error"],
        ),
        NullSpaceImpedance(q_desired=PAPER_Q, stiffness=30.0, damping=5.0): (
            ["hierarchy"],
            ["generalized_force_commanded"],
        ),
        GravityCoriolisCompensation(num_velocities=7): (
            ["arm_dynamics"],
            ["generalized_force_commanded"],
        ),
        MomentumObserver(num_velocities=7, gain=100.0, time_step=1e-3): (
            ["arm_dynamics", "actuation_measured", "contact_generalized_force_measured"],
            ["external_generalized_force_estimated"],
        ),
        PushSource(plant=plant, pushes=[]): (
            ["state"],
            ["spatial_forces", "external_generalized_force"],
        ),
    }
    for system, (inputs, outputs) in expected.items():
        assert _ports(system) == (inputs, outputs), type(system).__name__


def test_torque_law_gives_eq20_closed_loop(case3):
    """With τ of eq 19, every task level's acceleration is its command minus J̄_i M⁻¹ (r + τ_ext)
    (eq 20), to 1e-9: levels decouple and the observer term cancels a push estimated exactly."""
    scenario, plant, levels, hierarchy, x = case3
    snap = _snapshot(hierarchy, x)
    dyn = snap.dynamics
    rng = np.random.default_rng(5)
    tau_push = rng.standard_normal(7) * 5.0  # Σ Jᵀ F = −τ_ext, known exactly to the observer
    controllers = [
        TaskLevelController(level=i, tasks=tasks, num_velocities=7)
        for i, tasks in enumerate(levels)
    ]
    tau = sum(c.torque(snap, tau_push) for c in controllers)
    tau += NullSpaceImpedance(q_desired=PAPER_Q, stiffness=30.0, damping=5.0).torque(snap)
    tau += dyn.Cv - dyn.tau_g
    vdot = np.linalg.solve(dyn.M, tau - dyn.Cv + dyn.tau_g + tau_push)
    for i, c in enumerate(controllers):
        level = snap.hierarchy.levels[i]
        xddot_bar = level.Jbar @ vdot + snap.bias[i]
        np.testing.assert_allclose(
            xddot_bar, c.command(snap), atol=1e-9 * (1 + np.abs(c.command(snap)).max())
        )


def test_nullspace_torque_does_not_reach_tasks(case3):
    """The null-space impedance produces no acceleration in any task level (eqs 13–14)."""
    _, _, _, hierarchy, x = case3
    snap = _snapshot(hierarchy, x)
    tau = NullSpaceImpedance(q_desired=np.zeros(7), stiffness=50.0, damping=5.0).torque(snap)
    qdd = snap.hierarchy.M_inv @ tau
    assert np.linalg.norm(tau) > 1.0
    for level in snap.hierarchy.levels[:-1]:
        assert np.abs(level.Jbar @ qdd).max() < 1e-9 * np.linalg.norm(tau)


def test_compensation_switch(case3):
    """Without compensation a level ignores r; with it, r enters as −J̄ᵀ Λ̄ J̄ M⁻¹ r."""
    _, _, levels, hierarchy, x = case3
    snap = _snapshot(hierarchy, x)
    r = np.arange(7.0)
    on = TaskLevelController(level=1, tasks=levels[1], num_velocities=7, compensate=True)
    off = TaskLevelController(level=1, tasks=levels[1], num_velocities=7, compensate=False)
    level = snap.hierarchy.levels[1]
    expected = -level.Jbar.T @ level.Lambda @ level.Jbar @ snap.hierarchy.M_inv @ r
    np.testing.assert_allclose(on.torque(snap, r) - off.torque(snap, r), expected, atol=1e-10)
    np.testing.assert_allclose(off.torque(snap, r), off.torque(snap, None), atol=0)
    # Through the ports, with FixValue.
    ctx = on.CreateDefaultContext()
    on.GetInputPort("hierarchy").FixValue(ctx, AbstractValue.Make(snap))
    on.GetInputPort("external_generalized_force_estimated").FixValue(ctx, r)
    np.testing.assert_allclose(
        on.GetOutputPort("generalized_force_commanded").Eval(ctx), on.torque(snap, r)
    )
    np.testing.assert_allclose(
        on.GetOutputPort("task_error").Eval(ctx), levels[1][0].error(snap.kinematics[1][0])
    )


def test_level2_bias_matches_finite_difference(case3):
    """J̄̇_2 q̇ of the hierarchy equals d/dt(J̄_2(q(t))) q̇ along q(t) = q + t q̇, by central
    differences of the whole hierarchy (Drake kinematics + eqs 6–11)."""
    _, _, _, hierarchy, x = case3
    q, v = x[:7], x[7:]
    snap = _snapshot(hierarchy, x)
    dt = 1e-6
    plus = hierarchy.compute(hierarchy.dynamics.compute(np.r_[q + dt * v, v]))
    minus = hierarchy.compute(hierarchy.dynamics.compute(np.r_[q - dt * v, v]))
    plus, minus = plus.hierarchy.levels[1].Jbar, minus.hierarchy.levels[1].Jbar
    fd = (plus - minus) / (2 * dt) @ v
    np.testing.assert_allclose(snap.bias[1], fd, rtol=1e-5, atol=1e-6)


def test_gravity_coriolis_compensation(case3):
    """The compensation term is C q̇ + g = Cv − τ_g (Drake's sign)."""
    _, plant, _, hierarchy, x = case3
    snap = _snapshot(hierarchy, x)
    sys = GravityCoriolisCompensation(num_velocities=7)
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("arm_dynamics").FixValue(ctx, AbstractValue.Make(snap.dynamics))
    pc = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(pc, x)
    np.testing.assert_allclose(
        sys.get_output_port().Eval(ctx),
        plant.CalcBiasTerm(pc) - plant.CalcGravityGeneralizedForces(pc),
        atol=1e-12,
    )


def test_push_source_profile_and_ground_truth():
    """A push rises and falls smoothly, and its ground truth is Jᵀ F at the pushed point."""
    plant = MultibodyPlant(1e-3)
    add_robot(plant, "lwr4plus")
    plant.Finalize()
    push = Push("lwr_4_link", (0.0, 0.0, 0.1), (0.0, 10.0, 5.0), 1.0, 2.0, 0.2)
    source = PushSource(plant=plant, pushes=[push])
    assert push.scale(0.99) == 0.0 and push.scale(1.1) == pytest.approx(0.5)
    assert push.scale(1.5) == 1.0 and push.scale(1.9) == pytest.approx(0.5)
    ctx = source.CreateDefaultContext()
    x = np.r_[PAPER_Q, np.zeros(7)]
    source.GetInputPort("state").FixValue(ctx, x)
    ctx.SetTime(1.5)
    forces = source.GetOutputPort("spatial_forces").Eval(ctx)
    assert len(forces) == 1
    np.testing.assert_allclose(forces[0].F_Bq_W.translational(), push.force)
    pc = plant.CreateDefaultContext()
    plant.SetPositions(pc, PAPER_Q)
    from pydrake.multibody.tree import JacobianWrtVariable

    J = plant.CalcJacobianTranslationalVelocity(
        pc,
        JacobianWrtVariable.kV,
        plant.GetFrameByName("lwr_4_link"),
        [0, 0, 0.1],
        plant.world_frame(),
        plant.world_frame(),
    )
    np.testing.assert_allclose(
        source.GetOutputPort("external_generalized_force").Eval(ctx), J.T @ push.force, atol=1e-12
    )
    ctx.SetTime(2.5)
    assert len(source.GetOutputPort("spatial_forces").Eval(ctx)) == 0


def test_observer_alone_initialises_to_zero():
    """At the first tick the residual is zero and the memory holds p(0) = M q̇(0)."""
    plant = MultibodyPlant(1e-3)
    add_robot(plant, "lwr4plus")
    plant.Finalize()
    obs = MomentumObserver(num_velocities=7, gain=100.0, time_step=1e-3)
    ctx = obs.CreateDefaultContext()
    x = np.r_[PAPER_Q, 0.3 * np.ones(7)]
    dynamics = ArmDynamicsSystem(plant=plant).compute(x)
    obs.GetInputPort("arm_dynamics").FixValue(ctx, AbstractValue.Make(dynamics))
    obs.GetInputPort("actuation_measured").FixValue(ctx, np.zeros(7))
    np.testing.assert_array_equal(obs.get_output_port().Eval(ctx), np.zeros(7))
    state = ctx.get_discrete_state_vector().CopyToVector()
    pc = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(pc, x)
    memory = obs.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector().CopyToVector()
    assert state[0] == 0.0 and memory[0] == 1.0
    np.testing.assert_allclose(memory[1:8], plant.CalcMassMatrix(pc) @ x[7:], atol=1e-12)


def test_diagram_holds_separate_systems():
    """The built diagram joins the simulated robot and the controller, which has the observer,
    one controller per level and the null-space impedance as separate named systems."""
    built = build_scenario(load_scenario("case3"))
    assert {s.get_name() for s in built.diagram.GetSystems()} == {"robot", "controller"}
    names = {s.get_name() for d in (built.station, built.controller) for s in d.GetSystems()}
    assert {
        "observer",
        "level_1",
        "level_2",
        "nullspace",
        "gravity_coriolis",
        "dynamics",
        "hierarchy",
        "torque_sum",
        "pushes",
        "plant",
        "scene_graph",
    } <= names
    assert isinstance(built.systems["observer"], MomentumObserver)
    assert isinstance(built.systems["nullspace"], NullSpaceImpedance)
    assert all(isinstance(built.systems[f"level_{i}"], TaskLevelController) for i in (1, 2))
    dot = built.diagram.GetGraphvizString(max_depth=2)
    for name in ("observer", "level_1", "level_2", "nullspace"):
        assert name in dot


def test_builder_in_user_diagram():
    """add_controller wires a controller into a user's own DiagramBuilder and plant."""
    from drake_prioctl.builder import add_controller
    from drake_prioctl.world.scene import add_scene

    builder = DiagramBuilder()
    plant, _, _ = add_scene(builder, robot="lwr4plus")
    systems = add_controller(builder, plant, load_scenario("case3"))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(ctx), PAPER_Q)
    tau = (
        systems["torque_sum"]
        .get_output_port()
        .Eval(systems["torque_sum"].GetMyContextFromRoot(ctx))
    )
    pc = plant.GetMyContextFromRoot(ctx)
    # At rest on target the controller only holds gravity.
    np.testing.assert_allclose(tau, -plant.CalcGravityGeneralizedForces(pc), atol=1e-9)
