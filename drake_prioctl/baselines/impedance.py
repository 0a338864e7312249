"""Franka-style Cartesian impedance (`impedance`), as franka_ros' example controller."""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from drake_prioctl.baselines.common import StateFeedbackController
from drake_prioctl.baselines.laws import (
    gains_times_inertia,
    impedance_torque,
    task_inertia,
)


class CartesianImpedanceController(StateFeedbackController):
    """τ = Jᵀ(K x̃ − D J q̇) + (I − JᵀJ^+ᵀ)(K_n q̃ − D_n q̇) + C q̇ + g (`laws.impedance_torque`).

    J stacks every task of every level (an impedance has no priorities). Equivalent stiffness:
    K = K_p Λ₀ and D = K_d Λ₀, with Λ₀ = (J M⁻¹ Jᵀ)⁻¹ at `q_reference` and the tasks' K_p, K_d
    (as S Λ₀ S, S = diag(√gains), when the gains differ per axis), so at the start a task point
    is as stiff as under eq 24's K_p; the posture gains are the scenario's null-space K and B.
    K and D are constant, as in franka_ros.

    .. pydrake_system::

        name: CartesianImpedanceController
        input_ports:
        - state_estimated
        output_ports:
        - generalized_force_commanded

    Args:
        plant: finalized plant of the robot.
        levels: task levels; their tasks are stacked.
        q_reference: where Λ₀ is taken (the scenario's q_initial).
        posture: q_desired, stiffness, damping (see StateFeedbackController).
    """

    def __init__(self, *, plant: MultibodyPlant, levels, q_reference, **posture):
        super().__init__(plant=plant, levels=levels, **posture)
        q_reference = np.asarray(q_reference, dtype=float)
        fb = self.feedback(np.r_[q_reference, np.zeros(plant.num_velocities())])
        J0 = np.vstack(fb.jacobians)
        Lambda0 = task_inertia(np.linalg.inv(fb.M), J0)
        kp = np.concatenate([t.kp for level in self.levels for t in level])
        kd = np.concatenate([t.kd for level in self.levels for t in level])
        self.K = gains_times_inertia(Lambda0, kp)
        self.D = gains_times_inertia(Lambda0, kd)

    def torque(self, x: np.ndarray) -> np.ndarray:
        fb = self.feedback(x)
        J = np.vstack(fb.jacobians)
        error = np.concatenate(fb.errors)
        return impedance_torque(J, error, fb.v, self.K, self.D, self.posture(fb), fb.h)
