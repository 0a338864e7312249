"""The tick's shared plant queries give what each task and the old per-system queries gave.

`StackKinematics` asks Drake once per frame and point; `ArmDynamicsSystem(stack=...)` computes
the task kinematics and J̇_i on the contexts of M and Ṁ. These tests pin both to the tasks' own
kinematics, to Drake's own J̇ q̇ and to exact derivatives (Drake's AutoDiffXd plant).
"""

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd
from pydrake.multibody.tree import JacobianWrtVariable

from drake_prioctl.builder import make_tasks
from drake_prioctl.controller.dynamics import ArmDynamicsSystem
from drake_prioctl.controller.hierarchy_system import TaskHierarchy
from drake_prioctl.controller.kinematics import StackKinematics
from drake_prioctl.models import make_model_plant
from drake_prioctl.scenarios import load_scenario, resolved


def _setup(case: str):
    s = resolved(load_scenario(case))
    plant = make_model_plant(robot=s.robot, time_step=s.time_step, tool=s.tool)
    levels = make_tasks(plant, s)
    hierarchy = TaskHierarchy(plant=plant, levels=levels, q_reference=s.q_initial)
    rng = np.random.default_rng(7)
    q = np.asarray(s.q_initial) + 0.1 * rng.standard_normal(7)
    return s, plant, levels, hierarchy, np.r_[q, 0.5 * rng.standard_normal(7)]


@pytest.mark.parametrize("case", ["case1", "case2", "case3"])
def test_stack_kinematics_equal_each_tasks_own(case):
    """Per task, the shared queries give the task's own position, rotation, Jacobian rows and
    (on level 1) bias J̇ q̇ to 1e-12; below level 1 the bias is skipped (None); each level's J_i
    is its tasks' Jacobians stacked (C-ordered, as np.vstack gave it); tasks on one frame and
    point share one query (Case I: tip force and tip position; Case II: the flange's attitude
    and height)."""
    _, plant, levels, _, x = _setup(case)
    stack = StackKinematics(plant=plant, levels=levels)
    ctx = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(ctx, x)
    jacobians, kinematics = stack.kinematics(plant, ctx)
    for i, (level, J, kins) in enumerate(zip(levels, jacobians, kinematics, strict=True)):
        assert J.flags["C_CONTIGUOUS"]  # like the stacked tasks' Jacobians (Drake's are F-ordered)
        np.testing.assert_allclose(
            J, np.vstack([t.jacobian(plant, ctx) for t in level]), rtol=0, atol=1e-12
        )
        for task, kin in zip(level, kins, strict=True):
            own = task.kinematics(plant, ctx)
            np.testing.assert_allclose(kin.p_WP, own.p_WP, rtol=0, atol=1e-12)
            np.testing.assert_allclose(kin.R_WF, own.R_WF, rtol=0, atol=1e-12)
            np.testing.assert_allclose(kin.J, own.J, rtol=0, atol=1e-12)
            if i == 0:
                np.testing.assert_allclose(kin.bias, own.bias, rtol=0, atol=1e-12)
            else:
                assert kin.bias is None
    for J, again in zip(jacobians, stack.jacobians(plant, ctx), strict=True):
        np.testing.assert_array_equal(J, again)
    tasks = sum(len(level) for level in levels)
    shared = {"case1": 1, "case2": 1, "case3": 0}[case]
    assert stack.num_queries == tasks - shared


def _exact_derivatives(plant, stack, x):
    """Ṁ and J̇_i along q̇ from Drake's AutoDiffXd plant (derivative seeded with q̇)."""
    ad = plant.ToAutoDiffXd()
    ctx = ad.CreateDefaultContext()
    q, v = x[:7], x[7:]
    ad.SetPositions(
        ctx, np.array([AutoDiffXd(a, np.array([b])) for a, b in zip(q, v, strict=True)])
    )

    def d(A):
        return np.array(
            [[e.derivatives()[0] if e.derivatives().size else 0.0 for e in row] for row in A]
        )

    w, kV = ad.world_frame(), JacobianWrtVariable.kV
    jacobian_dots = []
    for level in stack.levels:
        rows = []
        for task in level:
            frame = ad.GetFrameByName(task.frame.name())
            if task.kind == "orientation":
                rows.append(d(ad.CalcJacobianAngularVelocity(ctx, kV, frame, w, w)))
            else:
                J = ad.CalcJacobianTranslationalVelocity(ctx, kV, frame, task.point, w, w)
                rows.append(d(J)[task.rows])
        jacobian_dots.append(np.vstack(rows))
    return d(ad.CalcMassMatrix(ctx)), jacobian_dots


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_shared_derivatives_are_exact_and_match_drakes_bias(case):
    """Ṁ and every J̇_i from the shared ± contexts are within 1e-8 (relative to the largest
    entry) of the exact derivatives, and level 1's J̇_1 q̇ equals Drake's own bias J̇_1 q̇ to
    1e-8 relative."""
    _, plant, _, hierarchy, x = _setup(case)
    dyn = ArmDynamicsSystem(plant=plant, stack=hierarchy.stack).compute(x)
    M_dot, jacobian_dots = _exact_derivatives(plant, hierarchy.stack, x)
    scale = np.abs(M_dot).max()
    np.testing.assert_allclose(dyn.M_dot, M_dot, rtol=0, atol=1e-8 * scale)
    assert len(dyn.task_jacobian_dots) == len(jacobian_dots)
    for got, exact in zip(dyn.task_jacobian_dots, jacobian_dots, strict=True):
        assert got.flags["C_CONTIGUOUS"]
        np.testing.assert_allclose(got, exact, rtol=0, atol=1e-8 * np.abs(exact).max())
    drake_bias = np.concatenate([k.bias for k in dyn.task_kinematics[0]])
    np.testing.assert_allclose(
        dyn.task_jacobian_dots[0] @ x[7:],
        drake_bias,
        rtol=0,
        atol=1e-8 * np.abs(drake_bias).max(),
    )


@pytest.mark.parametrize("case", ["case2", "case3"])
def test_hierarchy_same_from_shared_or_own_queries(case):
    """TaskHierarchy gives the same snapshot (J̄_i, Λ̄_i, biases, ẋ̄_i; to 1e-12 relative)
    whether the stack's kinematics come with `arm_dynamics` (the diagram's wiring) or from its
    own contexts (the system alone, fed a plain ArmDynamics)."""
    _, plant, _, hierarchy, x = _setup(case)
    shared = hierarchy.compute(ArmDynamicsSystem(plant=plant, stack=hierarchy.stack).compute(x))
    own_dynamics = ArmDynamicsSystem(plant=plant).compute(x)
    assert own_dynamics.task_kinematics is None
    own = hierarchy.compute(own_dynamics)
    for a, b in zip(shared.hierarchy.levels, own.hierarchy.levels, strict=True):
        for name in ("Jbar", "Lambda", "Jbar_pinv"):
            A, B = getattr(a, name), getattr(b, name)
            np.testing.assert_allclose(A, B, rtol=0, atol=1e-12 * np.abs(B).max())
    pairs = [*zip(shared.bias, own.bias, strict=True)]
    pairs += zip(shared.xdot_bar, own.xdot_bar, strict=True)
    for A, B in pairs:
        np.testing.assert_allclose(A, B, rtol=0, atol=1e-12 * max(np.abs(B).max(), 1.0))


def test_shared_derivatives_at_rest_are_zero_with_the_levels_shapes():
    """At rest Ṁ and every J̇_i are exactly zero, with the shapes of M and of each J_i."""
    _, plant, _, hierarchy, x = _setup("case2")
    x[7:] = 0.0
    dyn = ArmDynamicsSystem(plant=plant, stack=hierarchy.stack).compute(x)
    assert not dyn.M_dot.any() and dyn.M_dot.shape == dyn.M.shape
    for J, J_dot in zip(dyn.task_jacobians, dyn.task_jacobian_dots, strict=True):
        assert J_dot.shape == J.shape and not J_dot.any()
