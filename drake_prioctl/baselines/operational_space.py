"""Operational-space control: Khatib 1987 (`osc`) and strict priorities (`osc_strict`)."""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from drake_prioctl.baselines.common import StateFeedbackController
from drake_prioctl.baselines.laws import osc_strict_torque, osc_torque


class OperationalSpaceController(StateFeedbackController):
    """Khatib's operational-space controller over the scenario's task levels.

    With `strict` (Sentis–Khatib), level i acts through J_i N_{i−1} and the posture in the null
    space of every level (`laws.osc_strict_torque`); without it (Khatib 1987) level 1 is the
    task and the lower levels and the posture share its null space through the dynamically
    consistent N₁ᵀ = I − J₁ᵀJ₁^#ᵀ (`laws.osc_torque`). The task gains K_p, K_d are the
    scenario's (eq 24's ẍ_c without the observer term), the posture gains its null-space K and B.

    .. pydrake_system::

        name: OperationalSpaceController
        input_ports:
        - state_estimated
        output_ports:
        - generalized_force_commanded

    Args:
        plant: finalized plant of the robot.
        levels: task levels, highest priority first; each a list of tasks (tasks.py).
        strict: strict priorities between the levels (osc_strict).
        posture: q_desired, stiffness, damping (see StateFeedbackController).
    """

    def __init__(self, *, plant: MultibodyPlant, levels, strict: bool = False, **posture):
        super().__init__(plant=plant, levels=levels, **posture)
        self.strict = bool(strict)
        self._law = osc_strict_torque if self.strict else osc_torque

    def torque(self, x: np.ndarray) -> np.ndarray:
        fb = self.feedback(x)
        return self._law(fb.M, fb.h, fb.jacobians, fb.biases, fb.commands, self.posture(fb))
