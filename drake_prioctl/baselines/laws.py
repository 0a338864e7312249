"""The baselines' torque laws as pure functions of arrays (numpy only, no Drake).

Shared notation: M (nv, nv) the mass matrix, h = C q̇ + g (nv,) in eq 1's sign (Drake's
C q̇ − τ_g), and per task level i its Jacobian J_i (k_i, nv), bias J̇_i q̇ (k_i,) and command
acceleration ẍ_c,i (k_i,) = K_p x̃ − K_d J_i q̇ (no observer term). The posture torque
τ_0 = K_n q̃ − D_n q̇ is the joint impedance toward q_d with the scenario's null-space gains.
"""

import numpy as np


def task_inertia(M_inv: np.ndarray, J: np.ndarray) -> np.ndarray:
    """Λ = (J M⁻¹ Jᵀ)⁻¹, the task-space inertia (k, k)."""
    return np.linalg.inv(J @ M_inv @ J.T)


def posture_torque(q_tilde, v, stiffness, damping) -> np.ndarray:
    """τ_0 = K_n q̃ − D_n q̇, (nv,): K_n per joint [Nm/rad], D_n [Nm s/rad]."""
    return stiffness * q_tilde - damping * v


def osc_torque(M, h, jacobians, biases, commands, tau_posture) -> np.ndarray:
    """Khatib 1987: level 1 is the operational-space task, everything else acts through N₁ᵀ.

    τ = J₁ᵀ Λ₁ (ẍ_c,1 − J̇₁q̇) + N₁ᵀ [Σ_{i≥2} J_iᵀ Λ_i (ẍ_c,i − J̇_i q̇) + τ_0] + h,
    N₁ᵀ = I − J₁ᵀ J₁^#ᵀ with the dynamically consistent inverse J₁^# = M⁻¹J₁ᵀΛ₁. The lower
    levels and the posture never disturb level 1, but they are not decoupled from each other:
    the second task and the posture compete in N₁.
    """
    M_inv = np.linalg.inv(M)
    J1 = jacobians[0]
    L1 = task_inertia(M_inv, J1)
    tau = J1.T @ (L1 @ (commands[0] - biases[0]))
    tau_0 = np.array(tau_posture, dtype=float)
    for J, b, a in zip(jacobians[1:], biases[1:], commands[1:], strict=True):
        tau_0 += J.T @ (task_inertia(M_inv, J) @ (a - b))
    J1_sharp = M_inv @ J1.T @ L1
    N1_T = np.eye(M.shape[0]) - J1.T @ J1_sharp.T
    return tau + N1_T @ tau_0 + h


def osc_strict_torque(M, h, jacobians, biases, commands, tau_posture) -> np.ndarray:
    """Strict priorities (Sentis–Khatib): J_i|prev = J_i N_prev, the posture in N of all levels.

    For i = 1, 2, …: J_c = J_i N (N = I at the start), Λ_c = (J_c M⁻¹ J_cᵀ)⁻¹,
    F_i = Λ_c (ẍ_c,i − J̇_i q̇ − J_i M⁻¹ τ_tasks), τ_tasks += J_cᵀ F_i, N ← N − J_c^# J_c with
    J_c^# = M⁻¹ J_cᵀ Λ_c (so N = N₁ N₂|₁ …). τ = τ_tasks + Nᵀ τ_0 + h. Level i never disturbs
    levels above it (J_j M⁻¹ J_cᵀ = 0, j < i), and the posture disturbs none.
    """
    M_inv = np.linalg.inv(M)
    n = M.shape[0]
    N = np.eye(n)
    tau_tasks = np.zeros(n)
    for J, b, a in zip(jacobians, biases, commands, strict=True):
        Jc = J @ N
        Lc = task_inertia(M_inv, Jc)
        F = Lc @ (a - b - J @ (M_inv @ tau_tasks))
        tau_tasks += Jc.T @ F
        N = N - (M_inv @ Jc.T @ Lc) @ Jc
    return tau_tasks + N.T @ tau_posture + h


def gains_times_inertia(Lambda0: np.ndarray, gains) -> np.ndarray:
    """S Λ₀ S with S = diag(√gains): K_p Λ₀ for equal gains, symmetric for any (k, k)."""
    S = np.diag(np.sqrt(np.asarray(gains, dtype=float)))
    return S @ Lambda0 @ S


def impedance_torque(J, error, v, K, D, tau_posture, h) -> np.ndarray:
    """Franka-style Cartesian impedance (franka_ros' cartesian_impedance_example_controller).

    τ = Jᵀ(K x̃ − D J q̇) + (I − Jᵀ J^+ᵀ) τ_0 + h, J^+ᵀ the Moore–Penrose pseudoinverse of Jᵀ:
    no inertia shaping, and a null-space projector that is not dynamically consistent.
    """
    tau_task = J.T @ (K @ error - D @ (J @ v))
    null_T = np.eye(J.shape[1]) - J.T @ np.linalg.pinv(J.T)
    return tau_task + null_T @ tau_posture + h


__all__ = [
    "gains_times_inertia",
    "impedance_torque",
    "osc_strict_torque",
    "osc_torque",
    "posture_torque",
    "task_inertia",
]
