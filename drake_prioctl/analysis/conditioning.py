"""How exact a level stays along its well-conditioned directions (Remark 4).

Near a singularity the singularity handling takes a level's ill-conditioned directions out of
its task (`level_inertia.singular_weights`); the promise is that the other directions stay exact.
This measures that promise from a run's log, with the controller's own model: at each logged
configuration, level i's J̄_i M⁻¹ J̄_iᵀ (each task's rows unit-scaled as `prioritize(blocks=...)`
scales them) = U diag(λ) Uᵀ, the relative σ_k = √(λ_k / λ_max(J_i M⁻¹ J_iᵀ)), and the task
error projected on the eigenvectors with σ_k ≥ the hierarchy's `singular_start`.
"""

from typing import NamedTuple

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from drake_prioctl.controller.hierarchy import prioritize
from drake_prioctl.controller.level_inertia import task_scales


def healthy_projector(Linv: np.ndarray, raw: np.ndarray, threshold: float) -> np.ndarray:
    """U_h U_hᵀ (k, k): the projector on the eigenvectors of the (scaled) J̄ M⁻¹ J̄ᵀ `Linv`
    whose relative σ, √(λ / λ_max(`raw`)) with `raw` the (scaled) J M⁻¹ Jᵀ, is ≥ `threshold`."""
    lam, U = np.linalg.eigh(Linv)
    top = float(np.linalg.eigvalsh(raw).max())
    sigma = np.sqrt(np.clip(lam, 0.0, None) / top) if top > 0.0 else np.zeros_like(lam)
    U_h = U[:, sigma >= threshold]
    return U_h @ U_h.T


class WellConditioned(NamedTuple):
    """Per measured level index k: `errors[k]` (N, n_k), the task error along the level's
    well-conditioned directions, and `directions[k]` (N,), how many of its n_k directions were
    well-conditioned at each tick (0: the whole level was singular, and its error there says
    nothing)."""

    errors: dict[int, np.ndarray]
    directions: dict[int, np.ndarray]


def well_conditioned_errors(
    model: MultibodyPlant,
    levels,
    q: np.ndarray,
    errors,
    threshold: float,
    sigma_end: float,
    which=None,
) -> WellConditioned:
    """Per task level index k in `which` (default: all), the error along its well-conditioned
    directions at every logged tick, (N, n_k), and how many they are (`WellConditioned`). The
    error is S⁻¹ P S e, with S the unit scaling of its tasks' rows and P = `healthy_projector`
    at relative σ `threshold`; `threshold` and `sigma_end` are the hierarchy's `singular_start`
    and `singular_end`, so J̄_k is the controller's.

    `model` is the controller's plant, `levels` its task objects per level (TaskHierarchy.levels),
    `q` (N, nq) the logged configurations and `errors[k]` (N, n_k) level k's logged task error.
    """
    which = range(len(levels)) if which is None else sorted(which)
    out = {k: np.zeros_like(np.asarray(errors[k], dtype=float)) for k in which}
    directions = {k: np.zeros(len(q), dtype=int) for k in which}
    if not out:
        return WellConditioned(out, directions)
    context = model.CreateDefaultContext()
    blocks = [tuple(task.dim for task in level) for level in levels]
    deepest = max(which) + 1  # the levels below the last one measured do not change it
    for j, q_j in enumerate(q):
        model.SetPositions(context, q_j)
        M = model.CalcMassMatrix(context)
        jacobians = [
            np.vstack([task.jacobian(model, context) for task in level])
            for level in levels[:deepest]
        ]
        hierarchy = prioritize(
            M,
            jacobians,
            sigma_start=threshold,
            sigma_end=sigma_end,
            blocks=blocks[:deepest],
            check=False,
        )
        for k in which:
            level, J = hierarchy.levels[k], jacobians[k]
            raw = J @ np.linalg.solve(M, J.T)
            scale = task_scales(np.diag(raw), blocks[k])
            outer = np.outer(scale, scale)
            P = healthy_projector((level.Jbar_Minv @ level.Jbar.T) * outer, raw * outer, threshold)
            out[k][j] = (P @ (scale * errors[k][j])) / scale
            directions[k][j] = round(float(np.trace(P)))  # P is an orthogonal projector
    return WellConditioned(out, directions)
