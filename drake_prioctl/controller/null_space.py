"""`NullSpaceImpedance`: the compliant joint impedance of the last level (eq 26)."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

from drake_prioctl.controller.hierarchy_system import HierarchySnapshot
from drake_prioctl.controller.joint_limits import in_margins, limit_torque_of
from drake_prioctl.controller.level_inertia import protect_levels, uncovered
from drake_prioctl.controller.limiter import within
from drake_prioctl.errors import ConfigError


class NullSpaceImpedance(LeafSystem):
    """Joint impedance acting only in the null space of the task levels (eq 26).

    With eq 26's v̇_c and μ̄_l v = Z C q̇ − Λ̄_l J̄̇_l q̇ (docs/paper_readings.md), the null-space force is
    f_l = Λ̄_l (v̇_c − J̄̇_l q̇) = Z K q̃ − B v − Z C q̇, with v = J̄_l q̇ and q̃ = q_d − q, so the
    closed loop is eq 36: Λ̄_l v̇ + (μ̄_l + B) v − Z K q̃ = −Z τ_ext — Coriolis is cancelled in the
    task spaces and left in the null space, which stays passive and yields to pushes. The torque is
    J̄_lᵀ f_l. With `full_joint_space` (Section 5.4: tasks suspended) Z is the identity and the
    torque is the joint impedance K q̃ − B q̇ through all joints.

    .. pydrake_system::

        name: NullSpaceImpedance
        input_ports:
        - hierarchy
        output_ports:
        - generalized_force_commanded

    Args:
        q_desired: q_d, (nv,) [rad].
        stiffness: K_l,p per joint [Nm/rad], scalar or (nv,).
        damping: B_l [Nm s/rad], a positive scalar (B_l = b I on the null-space coordinates).
        full_joint_space: Section 5.4's fallback, Z = I.
        torque_limit, torque_share: as for `TaskLevelController`: the torque is scaled down to
            its share of the effort limits (None) left by gravity and Coriolis (None: no bound).
        joint_limits: (lower, upper, margin, stiffness, damping) of the joint-limit potential
            (systems/joint_limits.py, layer 1), or None: within `margin` [rad] of a position
            limit a repulsive spring (stiffness [Nm/rad] at the margin's depth) and damper
            [Nm s/rad] join K q̃ in the joint space and are projected with Z like it, so they
            steer the redundancy away from the limits without touching the tasks.
    """

    def __init__(
        self,
        *,
        q_desired,
        stiffness,
        damping: float,
        full_joint_space: bool = False,
        torque_limit=None,
        torque_share: float = 1.0,
        joint_limits=None,
    ):
        super().__init__()
        self._torque_limit = None if torque_limit is None else np.asarray(torque_limit, float)
        self._torque_share = float(torque_share)
        self._joint_limits = None
        if joint_limits is not None:
            lower, upper, margin, k, b = joint_limits
            self._joint_limits = (
                np.asarray(lower, float),
                np.asarray(upper, float),
                float(margin),
                float(k) * float(margin),
                float(b),
            )
        q_desired = np.asarray(q_desired, dtype=float).reshape(-1)
        n = q_desired.size
        if not np.all(np.isfinite(q_desired)):
            raise ConfigError("nullspace.q_desired", q_desired.tolist(), "finite joint angles")
        K = np.atleast_1d(np.asarray(stiffness, dtype=float))
        if K.size == 1:
            K = np.full(n, float(K[0]))
        if K.shape != (n,) or not np.all(np.isfinite(K)) or np.any(K <= 0):
            raise ConfigError(
                "nullspace.stiffness", stiffness, f"a positive number or {n} positive numbers"
            )
        if not (np.isfinite(damping) and damping > 0):
            raise ConfigError("nullspace.damping", damping, "a positive number [Nm s/rad]")
        self.q_desired = q_desired
        self.stiffness = K
        self.damping = float(damping)
        self._full = bool(full_joint_space)
        self._hierarchy_input = self.DeclareAbstractInputPort("hierarchy", AbstractValue.Make(None))
        self.DeclareVectorOutputPort(
            "generalized_force_commanded",
            n,
            self._calc_torque,
            prerequisites_of_calc={self.input_port_ticket(self._hierarchy_input.get_index())},
        )

    def torque(self, snapshot: HierarchySnapshot) -> np.ndarray:
        """J̄_lᵀ (Z (K q̃ + τ_jl) − B v − Z C q̇), (nv,); τ_jl the joint-limit potential (or 0)."""
        dyn = snapshot.dynamics
        q_tilde = self.q_desired - dyn.q
        if self._full:
            return self.stiffness * q_tilde - self.damping * dyn.v
        null = snapshot.hierarchy.levels[-1]
        Z = null.Jbar_pinv.T  # J̄_l^# = Zᵀ
        spring = self.stiffness * q_tilde
        repulsion = None
        if self._joint_limits is not None and in_margins(dyn.q, *self._joint_limits[:3]):
            repulsion = limit_torque_of(dyn.q, dyn.v, *self._joint_limits)
            spring = spring + repulsion
        f = Z @ (spring - dyn.Cv) - self.damping * (null.Jbar @ dyn.v)
        tau = null.Jbar.T @ f
        if snapshot.any_singular:
            held = -self.damping * dyn.v  # what holds the directions no level acts on (below)
            if repulsion is not None:
                held = held + repulsion
            # Directions a singular level gave up are in no level (`uncovered`): the joint
            # damping and the joint-limit potential hold them, instead of leaving them free.
            # Not the posture spring K q̃: toward a far q_d it pulls the arm out of the
            # stretch, against the level that takes the direction back as σ recovers, and the
            # tug-of-war swings the arm along it (singular_reach at 1.0 of the reach).
            tau = tau + uncovered(snapshot.hierarchy, held)
            # Strict priority over every task level, which the damped basis alone no longer keeps.
            tau = protect_levels(snapshot.hierarchy, tau, len(snapshot.hierarchy.levels) - 1)
        if self._torque_limit is None:
            return tau
        return within(tau, snapshot.headroom(self._torque_limit, self._torque_share))

    def _calc_torque(self, context: Context, output) -> None:
        output.SetFromVector(self.torque(self._hierarchy_input.Eval(context)))
