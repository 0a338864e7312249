"""Coulomb friction with a Stribeck peak in the simulated robot's joints (not in the model)."""

import numpy as np
from pydrake.systems.framework import Context, LeafSystem

from drake_prioctl.errors import ConfigError


def coulomb_stribeck(
    v: np.ndarray, coulomb: np.ndarray, static: np.ndarray, stribeck: float, smoothing: float
) -> np.ndarray:
    """The joint torque of dry friction at joint velocity v, (n,):

    −[τ_c + (τ_s − τ_c) exp(−(v/v_s)²)] tanh(v/v_ε).
    """
    magnitude = coulomb + (static - coulomb) * np.exp(-((v / stribeck) ** 2))
    return -magnitude * np.tanh(v / smoothing)


class JointFriction(LeafSystem):
    """The dry friction of the robot's joints, to the plant's applied generalized force input.

    A part of the simulated robot, like its masses: it reads the plant's true state, and the
    controller never sees it. The viscous part is the joints' damping in the plant (implicit in
    Drake's discrete step); this system adds the Coulomb and Stribeck terms, which Drake's joints
    do not have. The output is a direct function of the state the plant has reached, applied over
    the next step (explicit). The tanh regularisation keeps that explicit step stable when
    h τ_s / v_ε stays below the joint's inertia; the constructor checks it against `inertia`.

    .. pydrake_system::

        name: JointFriction
        input_ports:
        - state
        output_ports:
        - generalized_force

    Args:
        num_velocities: nv of the robot.
        coulomb: τ_c per joint [N m], (n,).
        static: breakaway τ_s per joint [N m], (n,).
        stribeck_velocity: v_s [rad/s].
        smoothing_velocity: v_ε [rad/s].
        time_step: the plant's period [s].
        inertia: the smallest diagonal inertia seen by each joint [kg m²], (n,), for the check.
    """

    def __init__(
        self,
        *,
        num_velocities: int,
        coulomb,
        static,
        stribeck_velocity: float,
        smoothing_velocity: float,
        time_step: float,
        inertia,
    ):
        super().__init__()
        n = int(num_velocities)
        self._coulomb = np.asarray(coulomb, dtype=float).reshape(n)
        self._static = np.asarray(static, dtype=float).reshape(n)
        self._stribeck = float(stribeck_velocity)
        self._smoothing = float(smoothing_velocity)
        peak = np.maximum(self._coulomb, self._static)
        # The slope of tanh at 0 is τ_s / v_ε; the explicit step is stable if h·slope < inertia.
        limit = np.asarray(inertia, dtype=float) / float(time_step)
        if np.any(peak / self._smoothing >= limit):
            needed = float(np.max(peak * time_step / np.asarray(inertia, dtype=float)))
            raise ConfigError(
                "robot_errors.friction.smoothing_velocity",
                self._smoothing,
                f"a velocity above {needed:.3g} rad/s for this friction and time step",
            )
        self._n = n
        self._state_input = self.DeclareVectorInputPort("state", 2 * n)
        self.DeclareVectorOutputPort(
            "generalized_force",
            n,
            self._calc,
            prerequisites_of_calc={self.input_port_ticket(self._state_input.get_index())},
        )

    def _calc(self, context: Context, output) -> None:
        v = self._state_input.Eval(context)[self._n :]
        output.SetFromVector(
            coulomb_stribeck(v, self._coulomb, self._static, self._stribeck, self._smoothing)
        )
