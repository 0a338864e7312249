"""The closed loops of the proof of Proposition 1 in continuous time (numpy only).

Per task, in the task's decoupled coordinates (eqs 33–36 with r̃ = 0, r̃ being the observer's
own first-order error, eq 37):

- position (eq 34): ë + K_pd ė + K_pp e = 0, Hurwitz iff K_pp, K_pd > 0;
- orientation (eq 35, linearized): ε ≈ θ/2 and ε̇ = −ω/2, so ε̈ + K_od ε̇ + (K_op/2) ε = 0;
- force (eq 33 with eq 40, f_f = k_e (x − x_0) + c_e ẋ): differentiating once,
  x⃛ + (K_fd + K_fp c_e) ẍ + (K_fp k_e + K_fi c_e) ẋ + K_fi k_e (x − x_d) = 0. Routh–Hurwitz:
  all coefficients positive and (K_fd + K_fp c_e)(K_fp k_e + K_fi c_e) > K_fi k_e. With no
  contact damping (the worst case: c_e only adds to the left side) that is K_fd K_fp > K_fi,
  whatever the stiffness;
- null space (eq 36, linearized at q_d): Λ̄_l v̇ + B v + Z K Zᵀ ξ = 0 with ξ̇ = v, Hurwitz when
  Λ̄_l, B and Z K Zᵀ are positive definite.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Modes:
    """The continuous closed loop's poles, summarized: natural frequencies [rad/s] and the
    smallest damping ratio, and whether every pole is in the open left half-plane."""

    hurwitz: bool
    omega_min: float
    omega_max: float
    damping: float


def _modes(roots: np.ndarray) -> Modes:
    roots = np.asarray(roots, dtype=complex)
    w = np.abs(roots)
    live = w > 1e-12
    zeta = -roots[live].real / w[live] if live.any() else np.array([1.0])
    hurwitz = bool(np.all(roots.real < 0.0))
    return Modes(hurwitz, float(w.min()), float(w.max()), float(zeta.min()))


def second_order(kp, kd) -> Modes:
    """Modes of ë + K_d ė + K_p e = 0, with (m, m) gain matrices per unit inertia (or
    scalars); a mass matrix is folded into them (Λ̄⁻¹ Z K Zᵀ, Λ̄⁻¹ B)."""
    kp, kd = np.atleast_2d(np.asarray(kp, float)), np.atleast_2d(np.asarray(kd, float))
    m = kp.shape[0]
    companion = np.block([[np.zeros((m, m)), np.eye(m)], [-kp, -kd]])
    return _modes(np.linalg.eigvals(companion))


@dataclasses.dataclass(frozen=True)
class Routh:
    """The force loop's Routh–Hurwitz condition a2 a1 > a0 of s³ + a2 s² + a1 s + a0."""

    lhs: float  # a2 a1
    rhs: float  # a0
    hurwitz: bool
    modes: Modes


def force_cubic(kp: float, ki: float, kd: float, stiffness: float, damping: float = 0.0) -> Routh:
    """The force loop of eq 23 against a contact of stiffness k_e and damping c_e (eq 40)."""
    a2 = kd + kp * damping
    a1 = kp * stiffness + ki * damping
    a0 = ki * stiffness
    if a0 == 0.0:  # no integral: the loop is s² + a2 s + a1 (differentiating added a root at 0)
        return Routh(a2 * a1, 0.0, a2 > 0 and a1 > 0, _modes(np.roots([1.0, a2, a1])))
    ok = a2 > 0 and a1 > 0 and a0 > 0 and a2 * a1 > a0
    return Routh(a2 * a1, a0, bool(ok), _modes(np.roots([1.0, a2, a1, a0])))


def routh_margin_gain(kp: float, ki: float) -> float:
    """The K_fd above which K_fd K_fp > K_fi holds (no contact damping)."""
    return ki / kp
