"""The task protocol (`Task`), and the task kinds of the paper: force (eq 23), position (eq 24)
and orientation (eq 25) tasks.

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
from drake_prioctl.errors import ConfigError

_AXES = "xyz"


def positive_gains(field: str, value, k: int) -> np.ndarray:
    """A gain given as a scalar or k values, all finite and > 0, as a (k,) array."""
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.size == 1:
        arr = np.full(k, float(arr[0]))
    if arr.shape != (k,):
        raise ConfigError(field, value, f"a positive number or a list of {k} positive numbers")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ConfigError(field, value, "positive finite values")
    return arr


def finite_vector(field: str, value, k: int) -> np.ndarray:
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


class TaskInputs:
    """What a task reads at one tick besides its kinematics.

    Attributes:
        desired: the vector on the task's `{name}_desired` input (its `desired_size` entries:
            for the tasks here [x_d, ẋ_d, ẍ_d] of eq 24 and their like); None: the task's own
            static target, as in a call from outside a diagram.
        force: the measured tool force f_f in world (3,), for tasks with `uses_force`.
        state: the task's discrete state (`state_size` entries), for tasks that keep one.
        carried: on a lower level, (velocity, acceleration) of the task that the desired motion
            of the levels above brings about, J Σ_{j<i} J̄_j^# ẋ̄_d,j and its like (`dim` each);
            the task's feed-forward subtracts them (its reference in the level's projected
            coordinates, eq 9). None on level 1 or when the levels above hold still.
        moving: False when `desired` is known to hold still (a fixed target's constant
            source): the task then skips its feed-forward terms, which are zero.
    """

    __slots__ = ("desired", "force", "state", "carried", "moving")

    def __init__(self, desired=None, force=None, state=None, carried=None, moving=True):
        self.desired = desired
        self.force = force
        self.state = state
        self.carried = carried
        self.moving = moving


def carried_off(velocity, acceleration, carried):
    """(ẋ_d, ẍ_d) less what the levels above carry (`TaskInputs.carried`)."""
    if carried is None:
        return velocity, acceleration
    return velocity - carried[0], acceleration - carried[1]


def feedforward_pd(task, kin, xdot_bar, inputs):
    """ẍ_c = ẍ_d + K_d (ẋ_d − ẋ̄) + K_p e (eqs 24, 25); K_p e − K_d ẋ̄ when the reference holds
    still (the paper's regulation, bit for bit)."""
    feedforward = task.velocity_feedforward(inputs)
    if feedforward is None:
        return task.kp * task.error(kin, inputs) - task.kd * xdot_bar
    v_d, a_d = feedforward
    return task.kp * task.error(kin, inputs) + task.kd * (v_d - xdot_bar) + a_d


class Task:
    """The protocol of a task, as the controller uses it; subclass it to write your own.

    A task is `dim` rows x of the operational space with a Jacobian J (ẋ = J q̇) and a command
    ẍ_c (the acceleration its level asks for, before the level's observer term). The level
    controller calls, each tick, `error` and `command` with the `TaskKinematics` that
    `kinematics` (or the shared `StackKinematics`) computed on the controller's plant context.

    Required: `name`, `dim`, `units` (of the error: "m", "rad", "N" or your own) and
    `kinematics`, `jacobian`, `error`, `command`. Optional, with these defaults:

    - `desired_size` > 0 gives the task a `{name}_desired` input (the task reference, like
      InverseDynamicsController's desired state) and `desired()` its value for a fixed target;
      its first `target_size` entries are the target, the rest its derivatives (zero: at rest);
    - `limits`: "position" or "orientation" bounds the task by the scenario's
      `limits.task_velocity`… of that kind, through `kp`/`kd` (see `saturated_command`);
    - `uses_force`: the task reads the measured tool force, and `measured(force)` is added to
      its level's force (the J̄_fᵀ f_f of eq 19);
    - `state_size` > 0: the level keeps that many numbers for the task, advanced by
      `integrate` once per tick (the force integral of eq 23);
    - `frame_query()`: (frame, point, "translational" | "angular", rows) when the task is rows of
      a frame's Jacobian, so that `StackKinematics` can share one Drake query between the tasks
      on one frame; None: the task computes its own kinematics.
    """

    name: str = ""
    dim: int = 0
    units: str = ""
    desired_size = 0
    target_size = 0
    limits: str | None = None
    uses_force = False
    state_size = 0
    feedforward = True

    def kinematics(self, plant: MultibodyPlant, context: Context) -> TaskKinematics:
        raise NotImplementedError

    def jacobian(self, plant: MultibodyPlant, context: Context) -> np.ndarray:
        raise NotImplementedError

    def error(self, kin: TaskKinematics, inputs: TaskInputs | None = None) -> np.ndarray:
        raise NotImplementedError

    def command(
        self, kin: TaskKinematics, xdot_bar: np.ndarray, inputs: TaskInputs | None = None
    ) -> np.ndarray:
        raise NotImplementedError

    def desired(self) -> np.ndarray:
        """The `{name}_desired` value that holds the task's own target."""
        return np.zeros(self.desired_size)

    def frame_query(self):
        return None

    def measured(self, force_W: np.ndarray) -> np.ndarray:
        return np.zeros(self.dim)

    def integrate(self, state: np.ndarray, inputs: TaskInputs, h: float) -> np.ndarray:
        return state

    def velocity_feedforward(self, inputs: TaskInputs | None):
        """(ẋ_d, ẍ_d) on the task's rows from its desired input, or None (no feed-forward)."""
        return None


class PositionTask(Task):
    """Drive point P of `frame` to `target` along the selected world axes (eq 24).

    ẍ_c = ẍ_d + K_pd (ẋ_d − ẋ̄) + K_pp x̃ with x̃ = x_d − x, ẋ̄ = J̄_i q̇ the projected task
    velocity of the level (eq 9); the observer term is the level's. Its desired input holds
    [x_d, ẋ_d, ẍ_d] in world (9 values); a fixed `target` is x_d with ẋ_d = ẍ_d = 0.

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
        feedforward: use ẋ_d and ẍ_d of the desired input (False: regulate to x_d only).
    """

    kind = "position"
    units = "m"
    limits = "position"
    desired_size = 9
    target_size = 3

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
        feedforward: bool = True,
    ):
        f = field or name
        self.feedforward = bool(feedforward)
        if (
            not axes
            or any(a not in _AXES for a in axes)
            or len(set(axes)) != len(axes)
            or ("".join(sorted(axes, key=_AXES.index)) != axes)
        ):
            raise ConfigError(f"{f}.axes", axes, 'a non-empty ordered subset of "xyz"')
        self.name = name
        self.frame = resolve_frame(plant, f"{f}.frame", frame)
        self.point = finite_vector(f"{f}.point", point, 3)
        self.axes = axes
        self.rows = np.array([_AXES.index(a) for a in axes])
        self._axes = axis_selection(self.rows)  # indexes like `rows`, cheaper
        self.target = finite_vector(f"{f}.target", target, 3)
        self.dim = len(axes)
        self.kp = positive_gains(f"{f}.kp", kp, self.dim)
        self.kd = positive_gains(f"{f}.kd", kd, self.dim)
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

    def frame_query(self):
        return (self.frame, self.point, "translational", self.rows)

    def desired(self) -> np.ndarray:
        return np.concatenate([self.target, np.zeros(6)])

    def error(self, kin: TaskKinematics, inputs: TaskInputs | None = None) -> np.ndarray:
        """x̃ = x_d − x on the controlled axes, [m], (k,)."""
        desired = None if inputs is None else inputs.desired
        target = self.target if desired is None else desired[:3]
        return (target - kin.p_WP)[self._axes]

    def velocity_feedforward(self, inputs: TaskInputs | None):
        if not self.feedforward or inputs is None or inputs.desired is None:
            return None
        if not inputs.moving and inputs.carried is None:  # at rest: eq 24 as regulation
            return None
        d = inputs.desired
        return carried_off(d[3:6][self._axes], d[6:9][self._axes], inputs.carried)

    def command(
        self, kin: TaskKinematics, xdot_bar: np.ndarray, inputs: TaskInputs | None = None
    ) -> np.ndarray:
        """ẍ_c of eq 24 without the observer term, (k,)."""
        return feedforward_pd(self, kin, xdot_bar, inputs)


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


class OrientationTask(Task):
    """Hold the attitude of `frame` at `target` (eq 25): ẍ_co = ω̇_d + K_od (ω_d − ω̄_e) + K_op ε_de.

    Its desired input holds [R_WD row by row (9), ω_d (3), ω̇_d (3)] in world; a fixed `target`
    is R_WD with ω_d = ω̇_d = 0.

    Args:
        plant: finalized MultibodyPlant holding `frame`.
        name: label used in logs and metrics.
        frame: name of the frame whose attitude is controlled (e.g. "flange").
        target: desired rotation of the frame in world, a 3×3 rotation matrix.
        kp: stiffness per world axis [1/s^2] (acts on ε, ≈ half the angle).
        kd: damping per world axis [1/s].
        field: where the task came from, used to name the bad field in errors (default `name`).
        feedforward: use ω_d and ω̇_d of the desired input (False: regulate to R_WD only).
    """

    kind = "orientation"
    units = "rad"
    dim = 3
    limits = "orientation"
    desired_size = 15
    target_size = 9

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
        feedforward: bool = True,
    ):
        f = field or name
        self.feedforward = bool(feedforward)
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
        self.kp = positive_gains(f"{f}.kp", kp, 3)
        self.kd = positive_gains(f"{f}.kd", kd, 3)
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

    def frame_query(self):
        return (self.frame, self._origin, "angular", np.arange(3))

    def desired(self) -> np.ndarray:
        return np.concatenate([self.target.reshape(-1), np.zeros(6)])

    def quaternion(self, kin: TaskKinematics, inputs: TaskInputs | None = None):
        """(η, ε_de) of the current error, see `quaternion_error`."""
        desired = None if inputs is None else inputs.desired
        R_WD = self.target if desired is None else desired[:9].reshape(3, 3)
        return quaternion_error(R_WD, kin.R_WF)

    def error(self, kin: TaskKinematics, inputs: TaskInputs | None = None) -> np.ndarray:
        """ε_de in world, (3,) — ≈ half the rotation angle times its axis."""
        return self.quaternion(kin, inputs)[1]

    def velocity_feedforward(self, inputs: TaskInputs | None):
        if not self.feedforward or inputs is None or inputs.desired is None:
            return None
        if not inputs.moving and inputs.carried is None:  # at rest: eq 25 as regulation
            return None
        d = inputs.desired
        return carried_off(d[9:12], d[12:15], inputs.carried)

    def command(
        self, kin: TaskKinematics, xdot_bar: np.ndarray, inputs: TaskInputs | None = None
    ) -> np.ndarray:
        """ẍ_co of eq 25 without the observer term, (3,)."""
        return feedforward_pd(self, kin, xdot_bar, inputs)
