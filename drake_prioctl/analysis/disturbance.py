"""What the controller's model misses: the generalized force behind the observer's residual.

The observer's residual r converges to d, the generalized force that the nominal model's
momentum balance cannot explain (eq 22 with the model in place of the robot). On the simulated
robot the simulator knows d exactly from the true motion:

    d = M_m(q) q̈ + C_m(q, q̇) q̇ + g_m(q) − τ + J_fᵀ f_f

(eq 1 with d = −τ_ext) with the model's dynamics (subscript m) along the true trajectory, τ the
torque the observer integrates and J_fᵀ f_f the measured contact it excludes. d holds the
pushes Σ JᵀF, and besides them the model errors (masses, payload, rotor inertia), the joint
friction, and what the delay and the sensors change. `split_residual_error` measures r against
the pushes alone and against d.
"""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant


def model_disturbance(
    model: MultibodyPlant,
    q: np.ndarray,
    v: np.ndarray,
    tau: np.ndarray,
    contact: np.ndarray,
    h: float,
) -> np.ndarray:
    """d per logged tick, (N, n), from the true states q, v (N, n) after each step, the torque
    `tau` applied over the step that ended at each of them and the measured `contact`.

    Drake's discrete step balances momentum with the dynamics at the state the step starts
    from: M(q_{j−1})(v_j − v_{j−1}) = h (τ + τ_g − C q̇)(x_{j−1}) + h (external terms). So
    d_j uses the model at x_{j−1}; d_0 = 0.
    """
    context = model.CreateDefaultContext()
    d = np.zeros_like(v)
    for j in range(1, len(v)):
        model.SetPositionsAndVelocities(context, np.concatenate([q[j - 1], v[j - 1]]))
        M = model.CalcMassMatrix(context)
        bias = model.CalcBiasTerm(context) - model.CalcGravityGeneralizedForces(context)
        d[j] = M @ (v[j] - v[j - 1]) / h + bias - tau[j] + contact[j]
    return d


def observer_lag(d: np.ndarray, gain, h: float) -> np.ndarray:
    """d through the observer's own first-order lag ṙ = K (d − r): what an exact observer of
    gain K would output, so that r minus it is the observer's error, not its designed lag."""
    K = np.asarray(gain, dtype=float) * h
    out = np.zeros_like(d)
    for j in range(1, len(d)):
        out[j] = out[j - 1] + K * (d[j] - out[j - 1])
    return out


def split_residual_error(
    r: np.ndarray, pushes: np.ndarray, d: np.ndarray, gain, h: float
) -> dict[str, float]:
    """The observer's error against the pushes alone and against everything the model misses.

    - vs pushes: |r − Σ JᵀF|, what a user reading r as "the push" sees;
    - vs all: |r − lag(d)|, r against d through the observer's lag (see `observer_lag`);
    - model part: |d − Σ JᵀF| through the same lag, the share of r that is model error,
      friction, delay and sensing rather than a push.
    """
    lagged = observer_lag(d, gain, h)
    vs_pushes = np.linalg.norm(r - pushes, axis=1)
    vs_all = np.linalg.norm(r - lagged, axis=1)
    # The push logged at a tick acts over the next step; d_j holds the one of the step before.
    applied = np.vstack([np.zeros_like(pushes[:1]), pushes[:-1]])
    model_part = np.linalg.norm(lagged - observer_lag(applied, gain, h), axis=1)
    return {
        "peak_error_vs_pushes": float(vs_pushes.max()),
        "rms_error_vs_pushes": float(np.sqrt(np.mean(vs_pushes**2))),
        "peak_error_vs_all": float(vs_all.max()),
        "rms_error_vs_all": float(np.sqrt(np.mean(vs_all**2))),
        "peak_model_part": float(model_part.max()),
        "rms_model_part": float(np.sqrt(np.mean(model_part**2))),
    }
