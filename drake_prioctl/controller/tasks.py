"""Task kinds of the paper: force (eq 23), position (eq 24) and orientation (eq 25) tasks.

A task maps a plant and a plant Context to its kinematics — value, Jacobian J_i and bias
J̇_i q̇ — and maps those to the error and the command acceleration of its equation. Tasks never own
a Context; the LeafSystem that calls them does. The observer compensation term −Λ̄_i⁻¹ J̄_i^#ᵀ r of
eqs 23–25 is added per level by the level controller, not here, because it belongs to the level
(several tasks can share one level).

Conventions: every task quantity is expressed in the world frame W; x̃ = x_d − x (eq 24).
"""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, JacobianWrtVariable, ModelInstanceIndex
from pydrake.systems.framework import Context

from drake_prioctl.controller.kinematics import TaskKinematics, axis_selection
from drake_prioctl.controller.level_inertia import singular_weights
from drake_prioctl.errors import ConfigError

_AXES = "xyz"


def _positive_gains(field: str, value, k: int) -> np.ndarray:
    """A gain given as a scalar or k values, all finite and > 0, as a (k,) array."""
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.size == 1:
        arr = np.full(k, float(arr[0]))
    if arr.shape != (k,):
        raise ConfigError(field, value, f"a positive number or a list of {k} positive numbers")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ConfigError(field, value, "positive finite values")
    return arr


def _vector(field: str, value, k: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (k,) or not np.all(np.isfinite(arr)):
        raise ConfigError(field, list(np.atleast_1d(value)), f"{k} finite numbers")
    return arr


def frame_names(plant: MultibodyPlant) -> list[str]:
    """Names of every frame of `plant` a task may refer to (body frames and named frames)."""
    names = set()
    for m in range(plant.num_model_instances()):
        for i in plant.GetFrameIndices(ModelInstanceIndex(m)):
            names.add(plant.get_frame(i).name())
    return sorted(names - {"world", "__model__", ""})


def resolve_frame(plant: MultibodyPlant, field: str, name: str) -> Frame:
    """The frame called `name` in `plant`, or a ConfigError that lists the frames that exist."""
    if isinstance(name, str) and plant.HasFrameNamed(name):
        return plant.GetFrameByName(name)
    raise ConfigError(field, name, f"a frame of the plant, one of {frame_names(plant)}")


class PositionTask:
    """Drive point P of `frame` to `target` along the selected world axes (eq 24).

    ẍ_c = K_pp x̃ − K_pd ẋ̄ with x̃ = x_d − x, ẋ̄ = J̄_i q̇ the projected task velocity of the
    level (eq 9); the observer term is the level's.

    Args:
        plant: finalized MultibodyPlant holding `frame`.
        name: label used in logs and metrics.
        frame: name of the frame that carries P, e.g. "lwr_7_link" or "flange".
        point: P in `frame`, [m].
        axes: world axes controlled, a non-empty subset of "xyz" in that order.
        target: desired position of P in world, [m] (3 values; only `axes` are used).
        kp: stiffness per controlled axis [1/s^2].
        kd: damping per controlled axis [1/s].
        field: where the task came from, used to name the bad field in errors (default `name`).
    """

    kind = "position"
    units = "m"

    def __init__(
        self,
        *,
        plant: MultibodyPlant,
        name: str,
        frame: str,
        point=(0.0, 0.0, 0.0),
        axes: str = "xyz",
        target=(0.0, 0.0, 0.0),
        kp=400.0,
        kd=40.0,
        field: str | None = None,
    ):
        f = field or name
        if (
            not axes
            or any(a not in _AXES for a in axes)
            or len(set(axes)) != len(axes)
            or ("".join(sorted(axes, key=_AXES.index)) != axes)
        ):
            raise ConfigError(f"{f}.axes", axes, 'a non-empty ordered subset of "xyz"')
        self.name = name
        self.frame = resolve_frame(plant, f"{f}.frame", frame)
        self.point = _vector(f"{f}.point", point, 3)
        self.axes = axes
        self.rows = np.array([_AXES.index(a) for a in axes])
        self._axes = axis_selection(self.rows)  # indexes like `rows`, cheaper
        self.target = _vector(f"{f}.target", target, 3)
        self.dim = len(axes)
        self.kp = _positive_gains(f"{f}.kp", kp, self.dim)
        self.kd = _positive_gains(f"{f}.kd", kd, self.dim)
        self._world = plant.world_frame()

    def jacobian(self, plant: MultibodyPlant, context: Context) -> np.ndarray:
        """J_i, (k, nv): rows of the translational Jacobian of P in world."""
        J = plant.CalcJacobianTranslationalVelocity(
            context, JacobianWrtVariable.kV, self.frame, self.point, self._world, self._world
        )
        return J[self.rows]

    def kinematics(self, plant: MultibodyPlant, context: Context) -> TaskKinematics:
        X_WF = self.frame.CalcPoseInWorld(context)
        R_WF = X_WF.rotation().matrix()
        p_WP = R_WF @ self.point + X_WF.translation()
        a = plant.CalcBiasTranslationalAcceleration(
            context, JacobianWrtVariable.kV, self.frame, self.point, self._world, self._world
        )
        return TaskKinematics(p_WP, R_WF, self.jacobian(plant, context), a.reshape(-1)[self.rows])

    def error(self, kin: TaskKinematics) -> np.ndarray:
        """x̃ = x_d − x on the controlled axes, [m], (k,)."""
        return (self.target - kin.p_WP)[self._axes]

    def command(self, kin: TaskKinematics, xdot_bar: np.ndarray) -> np.ndarray:
        """ẍ_c of eq 24 without the observer term, (k,)."""
        return self.kp * self.error(kin) - self.kd * xdot_bar


def quaternion_error(R_WD: np.ndarray, R_WE: np.ndarray) -> tuple[float, np.ndarray]:
    """(η, ε) of the unit quaternion of the mutual rotation between desired D and current E.

    R_ED = R_WEᵀ R_WD is converted to a unit quaternion (η, ε_E) with η ≥ 0, then ε is expressed in
    world: ε_de = R_WE ε_E (eq 25, docs/paper_readings.md). For small errors ε ≈ ½ θ k with k
    the world axis that turns E toward D, so K_op ε drives E to D.

    About η < 0: a rotation has two quaternions, ±(η, ε). The paper's closed loop has a stable
    equilibrium at η = 1 and an unstable one at η = −1 (Section 4.2.2) — the same attitude reached
    the long way round. Taking the representative with η ≥ 0 always drives along the shorter
    rotation, so the controller never heads for η = −1; the error is continuous except across
    θ = π, where both directions are equally short. The conversion (Shepperd's method, largest
    pivot) is exact and finite for any rotation matrix.
    """
    R = R_WE.T @ R_WD
    tr = np.trace(R)
    diag = np.diag(R)
    k = int(np.argmax(np.r_[tr, diag]))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        eta = 0.25 * s
        eps = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / s
    else:
        i = k - 1
        j, m = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + R[i, i] - R[j, j] - R[m, m], 0.0))
        eps = np.empty(3)
        eps[i] = 0.25 * s
        eps[j] = (R[j, i] + R[i, j]) / s
        eps[m] = (R[m, i] + R[i, m]) / s
        eta = (R[m, j] - R[j, m]) / s
    if eta < 0.0:
        eta, eps = -eta, -eps
    return float(eta), R_WE @ eps


class OrientationTask:
    """Hold the attitude of `frame` at `target` (eq 25): ẍ_co = K_op ε_de − K_od ω̄_e.

    Args:
        plant: finalized MultibodyPlant holding `frame`.
        name: label used in logs and metrics.
        frame: name of the frame whose attitude is controlled (e.g. "flange").
        target: desired rotation of the frame in world, a 3×3 rotation matrix.
        kp: stiffness per world axis [1/s^2] (acts on ε, ≈ half the angle).
        kd: damping per world axis [1/s].
        field: where the task came from, used to name the bad field in errors (default `name`).
    """

    kind = "orientation"
    units = "rad"
    dim = 3

    def __init__(
        self,
        *,
        plant: MultibodyPlant,
        name: str,
        frame: str,
        target,
        kp=400.0,
        kd=40.0,
        field: str | None = None,
    ):
        f = field or name
        self.name = name
        self.frame = resolve_frame(plant, f"{f}.frame", frame)
        R = np.asarray(target, dtype=float)
        if (
            R.shape != (3, 3)
            or not np.all(np.isfinite(R))
            or not np.allclose(R.T @ R, np.eye(3), atol=1e-6)
            or np.linalg.det(R) < 0
        ):
            raise ConfigError(f"{f}.target", R.tolist(), "a 3x3 rotation matrix")
        self.target = R
        self.kp = _positive_gains(f"{f}.kp", kp, 3)
        self.kd = _positive_gains(f"{f}.kd", kd, 3)
        self._world = plant.world_frame()
        self._origin = np.zeros(3)

    def jacobian(self, plant: MultibodyPlant, context: Context) -> np.ndarray:
        """J_ω, (3, nv): the angular-velocity Jacobian of the frame in world."""
        J = plant.CalcJacobianAngularVelocity(
            context, JacobianWrtVariable.kV, self.frame, self._world, self._world
        )
        return J

    def kinematics(self, plant: MultibodyPlant, context: Context) -> TaskKinematics:
        a = plant.CalcBiasSpatialAcceleration(
            context, JacobianWrtVariable.kV, self.frame, self._origin, self._world, self._world
        )
        X_WF = self.frame.CalcPoseInWorld(context)
        return TaskKinematics(
            X_WF.translation(),
            X_WF.rotation().matrix(),
            self.jacobian(plant, context),
            a.rotational(),
        )

    def quaternion(self, kin: TaskKinematics) -> tuple[float, np.ndarray]:
        """(η, ε_de) of the current error, see `quaternion_error`."""
        return quaternion_error(self.target, kin.R_WF)

    def error(self, kin: TaskKinematics) -> np.ndarray:
        """ε_de in world, (3,) — ≈ half the rotation angle times its axis."""
        return self.quaternion(kin)[1]

    def command(self, kin: TaskKinematics, xdot_bar: np.ndarray) -> np.ndarray:
        """ẍ_co of eq 25 without the observer term, (3,)."""
        return self.kp * self.error(kin) - self.kd * xdot_bar


class ForceTask:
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
        self.target = _vector(f"{f}.target", target, 3)
        self.kp = _positive_gains(f"{f}.kp", kp, self.dim)
        self.ki = np.atleast_1d(np.asarray(ki, dtype=float))
        if self.ki.size == 1:
            self.ki = np.full(self.dim, float(self.ki[0]))
        if self.ki.shape != (self.dim,) or not np.all(np.isfinite(self.ki)) or np.any(self.ki < 0):
            raise ConfigError(f"{f}.ki", ki, f"a number >= 0 or {self.dim} of them")
        self.kd = _positive_gains(f"{f}.kd", kd, self.dim)
        empty = kd_contact is None or np.size(kd_contact) == 0
        self.kd_contact = (
            self.kd if empty else _positive_gains(f"{f}.kd_contact", kd_contact, self.dim)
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

    def measured(self, force_W: np.ndarray) -> np.ndarray:
        """f_f on the controlled axes, (k,)."""
        return np.asarray(force_W)[self.rows]

    def force_error(self, force_W: np.ndarray) -> np.ndarray:
        """f̃ = f_d − f_f on the controlled axes [N], (k,)."""
        return self.target[self.rows] - self.measured(force_W)

    def in_contact(self, force_W: np.ndarray) -> bool:
        return bool(np.linalg.norm(self.measured(force_W)) > self.contact_threshold)

    def integrate(self, integral: np.ndarray, force_W: np.ndarray, h: float) -> np.ndarray:
        """∫f̃ after one step of h, with the anti-windup rules above."""
        if not self.in_contact(force_W):
            return integral
        error = self.force_error(force_W)
        if self.integral_band > 0 and np.linalg.norm(error) > self.integral_band:
            return integral
        new = integral + h * error
        return np.minimum(np.maximum(new, -self._bound), self._bound)

    def contact_weight(self, force_W: np.ndarray) -> float:
        """0 off contact, 1 from |f_f| = |f_d| on, a C¹ smoothstep between the contact threshold
        and |f_d|: how far K_fd has moved from `kd` to `kd_contact`."""
        f = float(np.linalg.norm(self.measured(force_W)))
        top = max(float(np.linalg.norm(self.target[self.rows])), 2.0 * self.contact_threshold)
        return float(singular_weights(f, top, self.contact_threshold))  # the same C¹ smoothstep

    def command(self, kin: TaskKinematics, xdot_bar: np.ndarray, force_W, integral) -> np.ndarray:
        """ẍ_cf of eq 23 without the observer term, (k,); K_fd blends from `kd` to `kd_contact`
        with `contact_weight`."""
        kd = self.kd + self.contact_weight(force_W) * (self.kd_contact - self.kd)
        return self.kp * self.force_error(force_W) + self.ki * integral - kd * xdot_bar
