"""The force task of eq 23: press a point of a frame against the environment with f_d."""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context

from drake_prioctl.controller.kinematics import TaskKinematics
from drake_prioctl.controller.level_inertia import singular_weights
from drake_prioctl.controller.tasks import (
    PositionTask,
    Task,
    TaskInputs,
    finite_vector,
    positive_gains,
)
from drake_prioctl.errors import ConfigError


class ForceTask(Task):
    """Press point P of `frame` with force `target` along the selected world axes (eq 23).

    ẍ_cf = K_fp f̃ + K_fi ∫f̃ − K_fd ẋ̄_f with f̃ = f_d − f_f, f_f the measured force the tool
    exerts on the environment (docs/paper_readings.md: pressing down on a panel is f_z < 0). The
    integral is the level controller's state; the observer term is the level's, and the level
    adds the measured J̄_fᵀ f_f to the torque (eq 19).

    Before contact f_f = 0, so f̃ = f_d and the tip accelerates toward the surface until the
    damping holds it at the approach speed |K_fp f_d| / K_fd. Anti-windup: the integral runs only
    in contact (|f_f| above `contact_threshold` along the axes) and its contribution K_fi ∫f̃ is
    clamped to ±`integral_limit`, so it neither winds up during the approach nor after a lift-off.

    Args:
        plant: finalized MultibodyPlant holding `frame`.
        name: label used in logs and metrics.
        frame: frame carrying the contact point, normally "tool_tip".
        point: P in `frame` [m].
        axes: world axes under force control, an ordered subset of "xyz".
        target: f_d in world [N] (3 values; only `axes` are used).
        kp: K_fp per axis [m/s^2/N].
        ki: K_fi per axis [m/s^2/(N s)].
        kd: K_fd per axis [1/s], during the approach.
        integral_limit: bound on |K_fi ∫f̃| per axis [m/s^2].
        contact_threshold: |f_f| above which the tool is in contact [N].
        kd_contact: K_fd per axis in contact [1/s]; None or empty: `kd`. A contact-transition
            gain schedule: a light damping sets the approach speed |K_fp f_d| / K_fd, a heavier
            one damps the force loop once the tool touches (docs/force_and_contact.md). The
            damping moves from `kd` to `kd_contact` smoothly as |f_f| rises from the contact
            threshold to |f_d| (`contact_weight`), not in one tick: a step in K_fd at the
            approach speed would step the torque past the rate limit of `limits:`.
        integral_band: integrate only while |f̃| is within this band [N] (conditional
            integration: the integral does not wind up while the force first rises); 0: always.
        field: where the task came from, used to name the bad field in errors (default `name`).
    """

    kind = "force"
    units = "N"
    uses_force = True
    desired_size = target_size = 3  # f_d in world

    def __init__(
        self,
        *,
        plant: MultibodyPlant,
        name: str,
        frame: str,
        point=(0.0, 0.0, 0.0),
        axes: str = "z",
        target=(0.0, 0.0, -5.0),
        kp=0.2,
        ki=1.0,
        kd=30.0,
        integral_limit: float = 2.0,
        contact_threshold: float = 0.2,
        kd_contact=None,
        integral_band: float = 0.0,
        field: str | None = None,
    ):
        f = field or name
        self._position = PositionTask(
            plant=plant, name=name, frame=frame, point=point, axes=axes, field=f
        )
        self.name = name
        self.frame = self._position.frame
        self.point = self._position.point
        self.axes = axes
        self.rows = self._position.rows
        self.dim = self._position.dim
        self.state_size = self.dim  # ∫f̃ on the controlled axes
        self.target = finite_vector(f"{f}.target", target, 3)
        self.kp = positive_gains(f"{f}.kp", kp, self.dim)
        self.ki = np.atleast_1d(np.asarray(ki, dtype=float))
        if self.ki.size == 1:
            self.ki = np.full(self.dim, float(self.ki[0]))
        if self.ki.shape != (self.dim,) or not np.all(np.isfinite(self.ki)) or np.any(self.ki < 0):
            raise ConfigError(f"{f}.ki", ki, f"a number >= 0 or {self.dim} of them")
        self.kd = positive_gains(f"{f}.kd", kd, self.dim)
        empty = kd_contact is None or np.size(kd_contact) == 0
        self.kd_contact = (
            self.kd if empty else positive_gains(f"{f}.kd_contact", kd_contact, self.dim)
        )
        if not (np.isfinite(integral_band) and integral_band >= 0):
            raise ConfigError(f"{f}.integral_band", integral_band, "a force >= 0 [N] (0: off)")
        self.integral_band = float(integral_band)
        if not (np.isfinite(integral_limit) and integral_limit >= 0):
            raise ConfigError(f"{f}.integral_limit", integral_limit, "a number >= 0 [m/s^2]")
        if not (np.isfinite(contact_threshold) and contact_threshold > 0):
            raise ConfigError(f"{f}.contact_threshold", contact_threshold, "a positive force [N]")
        self.integral_limit = float(integral_limit)
        self.contact_threshold = float(contact_threshold)
        # |∫f̃| bound per axis so that |K_fi ∫f̃| ≤ integral_limit (no integral where K_fi = 0).
        self._bound = np.array(
            [self.integral_limit / k if k > 0 else 0.0 for k in self.ki], dtype=float
        )

    def jacobian(self, plant: MultibodyPlant, context: Context) -> np.ndarray:
        """J_f, (k, nv): rows of the translational Jacobian of P in world."""
        return self._position.jacobian(plant, context)

    def kinematics(self, plant: MultibodyPlant, context: Context) -> TaskKinematics:
        return self._position.kinematics(plant, context)

    def frame_query(self):
        return (self.frame, self.point, "translational", self.rows)

    def desired(self) -> np.ndarray:
        return self.target.copy()

    def measured(self, force_W: np.ndarray) -> np.ndarray:
        """f_f on the controlled axes, (k,)."""
        return np.asarray(force_W)[self.rows]

    def _f_d(self, inputs: TaskInputs | None) -> np.ndarray:
        desired = None if inputs is None else inputs.desired
        return self.target if desired is None else desired

    def force_error(self, force_W: np.ndarray, f_d: np.ndarray | None = None) -> np.ndarray:
        """f̃ = f_d − f_f on the controlled axes [N], (k,); f_d in world, by default `target`."""
        return (self.target if f_d is None else f_d)[self.rows] - self.measured(force_W)

    def error(self, kin: TaskKinematics, inputs: TaskInputs | None = None) -> np.ndarray:
        """f̃ [N], (k,): the force error, from the measured force of `inputs`."""
        return self.force_error(inputs.force, self._f_d(inputs))

    def in_contact(self, force_W: np.ndarray) -> bool:
        return bool(np.linalg.norm(self.measured(force_W)) > self.contact_threshold)

    def integrate(self, state: np.ndarray, inputs: TaskInputs, h: float) -> np.ndarray:
        """∫f̃ after one step of h, with the anti-windup rules above."""
        force_W = inputs.force
        if not self.in_contact(force_W):
            return state
        error = self.force_error(force_W, self._f_d(inputs))
        if self.integral_band > 0 and np.linalg.norm(error) > self.integral_band:
            return state
        new = state + h * error
        return np.minimum(np.maximum(new, -self._bound), self._bound)

    def contact_weight(self, force_W: np.ndarray, f_d: np.ndarray | None = None) -> float:
        """0 off contact, 1 from |f_f| = |f_d| on, a C¹ smoothstep between the contact threshold
        and |f_d|: how far K_fd has moved from `kd` to `kd_contact`."""
        f = float(np.linalg.norm(self.measured(force_W)))
        f_d = self.target if f_d is None else f_d
        top = max(float(np.linalg.norm(f_d[self.rows])), 2.0 * self.contact_threshold)
        return float(singular_weights(f, top, self.contact_threshold))  # the same C¹ smoothstep

    def command(
        self, kin: TaskKinematics, xdot_bar: np.ndarray, inputs: TaskInputs | None = None
    ) -> np.ndarray:
        """ẍ_cf of eq 23 without the observer term, (k,), from the measured force and the
        integral in `inputs`; K_fd blends from `kd` to `kd_contact` with `contact_weight`."""
        force_W, f_d = inputs.force, self._f_d(inputs)
        kd = self.kd + self.contact_weight(force_W, f_d) * (self.kd_contact - self.kd)
        return self.kp * self.force_error(force_W, f_d) + self.ki * inputs.state - kd * xdot_bar
