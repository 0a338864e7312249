"""Task kinematics against finite differences: Jacobians, biases J̇ q̇, errors."""

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from drake_prioctl.controller.tasks import OrientationTask, PositionTask, quaternion_error
from drake_prioctl.models import PAPER_Q, add_robot


@pytest.fixture(scope="module", params=["lwr4plus", "iiwa14"])
def plant(request):
    plant = MultibodyPlant(1e-3)
    add_robot(plant, request.param)
    plant.Finalize()
    return plant


def _tasks(plant):
    return [
        PositionTask(plant=plant, name="p", frame="flange", point=[0.01, -0.02, 0.1], axes="xyz"),
        PositionTask(plant=plant, name="w", frame="wrist", axes="xy"),
        PositionTask(plant=plant, name="z", frame="flange", axes="z"),
        OrientationTask(plant=plant, name="o", frame="flange", target=np.eye(3)),
    ]


def _value(task, plant, ctx):
    kin = task.kinematics(plant, ctx)
    if task.kind == "position":
        return kin.p_WP[task.rows]
    return kin.R_WF


def test_jacobians_match_finite_differences(plant):
    """J_i q̇ is the time derivative of the task value along q(t) = q + t q̇ (for orientation:
    Ṙ = [ω]× R with ω = J_ω q̇), to 1e-6."""
    rng = np.random.default_rng(1)
    ctx = plant.CreateDefaultContext()
    for _ in range(5):
        q = np.asarray(PAPER_Q) + 0.2 * rng.standard_normal(7)
        v = rng.standard_normal(7)
        dt = 1e-6
        for task in _tasks(plant):
            plant.SetPositions(ctx, q + dt * v)
            plus = _value(task, plant, ctx)
            plant.SetPositions(ctx, q - dt * v)
            minus = _value(task, plant, ctx)
            plant.SetPositions(ctx, q)
            J = task.jacobian(plant, ctx)
            if task.kind == "position":
                np.testing.assert_allclose(J @ v, (plus - minus) / (2 * dt), atol=1e-6)
            else:
                R = _value(task, plant, ctx)
                W = (plus - minus) / (2 * dt) @ R.T  # [ω]×
                omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
                np.testing.assert_allclose(J @ v, omega, atol=1e-6)


def test_biases_match_finite_differences(plant):
    """The bias J̇_i q̇ equals the central difference of J_i along q̇, times q̇, to 1e-5."""
    rng = np.random.default_rng(2)
    ctx = plant.CreateDefaultContext()
    for _ in range(5):
        q = np.asarray(PAPER_Q) + 0.2 * rng.standard_normal(7)
        v = rng.standard_normal(7)
        dt = 1e-6
        for task in _tasks(plant):
            plant.SetPositions(ctx, q + dt * v)
            J_plus = task.jacobian(plant, ctx)
            plant.SetPositions(ctx, q - dt * v)
            J_minus = task.jacobian(plant, ctx)
            plant.SetPositionsAndVelocities(ctx, np.r_[q, v])
            bias = task.kinematics(plant, ctx).bias
            np.testing.assert_allclose(bias, (J_plus - J_minus) / (2 * dt) @ v, atol=1e-5)


def test_errors_and_commands(plant):
    """x̃ = x_d − x on the selected axes, ε ≈ θ/2 k for a small rotation, and the commands are
    K_p x̃ − K_d ẋ̄ (eqs 24, 25)."""
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, PAPER_Q)
    p = PositionTask(plant=plant, name="w", frame="wrist", axes="xy", kp=[100.0, 200.0], kd=10.0)
    kin = p.kinematics(plant, ctx)
    p.target = kin.p_WP + [0.01, -0.02, 0.5]
    np.testing.assert_allclose(p.error(kin), [0.01, -0.02])
    np.testing.assert_allclose(p.command(kin, np.array([1.0, 2.0])), [1.0 - 10, -4.0 - 20])
    R = plant.GetFrameByName("flange").CalcPoseInWorld(ctx).rotation().matrix()
    theta = 1e-3
    k = np.array([0.0, 0.0, 1.0])
    Rz = np.array(
        [[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0], [0, 0, 1]]
    )
    eta, eps = quaternion_error(Rz @ R, R)
    np.testing.assert_allclose(eps, 0.5 * theta * k, atol=1e-9)
    assert eta == pytest.approx(np.cos(theta / 2))
