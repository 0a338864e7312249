"""Joint-limit avoidance: the joints are kept away from their position limits, smoothly.

Two layers, both functions of (q, q̇) that switch on smoothly inside a margin of each limit:

1. A repulsive potential with damping *in the null space* (`NullSpaceImpedance` projects it
   with Z, eq 26), from `limits.joint_margin` of a limit: it steers the redundancy away from the
   limits and costs the tasks nothing (it lives in the range of J̄_lᵀ, eq 13), so it is the one
   that acts first and, in a redundant arm, mostly alone.
2. A joint-space guard *above every task* (added to the limiter's never-shed base, like gravity),
   inside the narrower `limits.guard_margin`: when the tasks themselves drive a joint toward its
   limit — the null space cannot stop that — this torque has the highest priority and stops the
   joint before Drake's joint-limit constraint engages. It is the smoothly activated
   highest-priority joint-limit task in its simplest form: a spring-damper on that joint only,
   whose torque is part of the commanded actuation. So the observer, which reads the applied
   actuation, never sees it as an external torque, and the §5.4 supervisor is not triggered by
   a joint limit; the task that wanted to go through the limit is what gives way (its error is
   the measure of that, in metrics.json's task errors).

Why not the joint-limit constraint of the plant, or a hard joint-limit level in the hierarchy:
the plant's constraint torque is invisible to the controller and lands in the observer's
residual (where it set off the §5.4 fallback again and again); an extra level whose rows appear
and disappear changes the dimensions of eqs 6–15 from tick to tick and makes the torque jump
when it switches, while the guard's torque is C¹ in q by construction (see `activation`).

The per-tick math is in pure numpy (`activation`, `limit_torque_of`); `JointLimitGuard` is the
LeafSystem of layer 2.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from drake_prioctl.errors import ConfigError
from drake_prioctl.fast import safety_kernel


def activation(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, margin: float):
    """(push, active), (nv,) each, of the joints inside `margin` [rad] of a limit.

    With x = 1 − d/margin ∈ [0, 1] the depth into the margin (d the distance to the limit),
    push = x_lower² − x_upper² (+1 at the lower limit, −1 at the upper, 0 outside the margins)
    and active = x_lower² + x_upper². Both are C¹ in q: zero with zero slope where a margin
    begins, so nothing jumps when a joint enters it.
    """
    x_lo = np.clip(1.0 - (q - lower) / margin, 0.0, 1.0)
    x_hi = np.clip(1.0 - (upper - q) / margin, 0.0, 1.0)
    lo2, hi2 = x_lo * x_lo, x_hi * x_hi
    return lo2 - hi2, lo2 + hi2


def in_margins(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, margin: float) -> bool:
    """Whether some joint is inside `margin` of a limit. When not, `activation` is exactly zero
    (1 − d/margin ≤ 0 for d ≥ margin, clipped to 0), so its callers may skip it: the per-tick
    fast path far from the limits."""
    return bool(((q - lower) < margin).any() or ((upper - q) < margin).any())


def limit_torque_of(
    q: np.ndarray,
    v: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    margin: float,
    peak: np.ndarray,
    damping: np.ndarray,
) -> np.ndarray:
    """τ = peak · push − damping · active · q̇ [Nm], (nv,): a repulsive spring that reaches
    `peak` (nv,) at the limit, with a damper that grows with it (passive; zero outside the
    margins). With `peak` = k · margin the spring's stiffness at the limit is 2 k."""
    push, active = activation(q, lower, upper, margin)
    return peak * push - damping * active * v


class JointLimitGuard(LeafSystem):
    """The highest-priority joint-limit layer: a spring-damper on each joint inside
    `margin` of its limits (layer 2 of the module docstring).

    The spring reaches `peak` = fraction · τ_max at the limit (its stiffness there is
    2 peak / margin); the damping of joint j is 2 √(k_j M_jj) (critical for the joint alone,
    with M from `arm_dynamics`), weighted by the same activation, so a joint arriving fast is
    stopped within the margin instead of bouncing.

    .. pydrake_system::

        name: JointLimitGuard
        input_ports:
        - arm_dynamics
        output_ports:
        - generalized_force_commanded

    Args:
        lower, upper: the position limits [rad], (nv,).
        margin: the guard's margin [rad] (> 0).
        peak: the spring's torque at the limit [Nm], (nv,).
    """

    def __init__(self, *, lower, upper, margin: float, peak):
        super().__init__()
        self._lower = np.asarray(lower, dtype=float).copy()
        self._upper = np.asarray(upper, dtype=float).copy()
        n = self._lower.size
        self._peak = np.broadcast_to(np.asarray(peak, dtype=float), (n,)).copy()
        self._margin = float(margin)
        if not (np.isfinite(self._margin) and self._margin > 0.0):
            raise ConfigError("limits.guard_margin", margin, "a positive angle [rad]")
        self._stiffness = 2.0 * self._peak / self._margin  # at the limit [Nm/rad]
        self.margin = self._margin
        self._in_margins = safety_kernel.in_margins if safety_kernel.available() else in_margins
        self._dynamics = self.DeclareAbstractInputPort("arm_dynamics", AbstractValue.Make(None))
        self.DeclareVectorOutputPort(
            "generalized_force_commanded",
            n,
            self._calc_torque,
            prerequisites_of_calc={self.input_port_ticket(self._dynamics.get_index())},
        )

    def torque(self, dynamics) -> np.ndarray:
        """The guard's torque at the state of `dynamics` (an ArmDynamics), (nv,)."""
        if not self._in_margins(dynamics.q, self._lower, self._upper, self._margin):
            return np.zeros(self._lower.size)  # what limit_torque_of gives outside the margins
        damping = 2.0 * np.sqrt(self._stiffness * np.diag(dynamics.M))
        return limit_torque_of(
            dynamics.q, dynamics.v, self._lower, self._upper, self._margin, self._peak, damping
        )

    def _calc_torque(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self.torque(self._dynamics.Eval(context)))
