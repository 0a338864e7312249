"""The stiffness of the tool tip's contact on a compliant panel, from the hydroelastic modulus
and the geometry (numpy only).

Drake's compliant box has the pressure field p = E d / H, d the depth below the nearest face and
H the box's smallest half size (its "elastic foundation" depth: half the thickness of a slab).
Against a rigid tip the normal force is the pressure integrated over the immersed surface of the
tip, F = ∫ p n dA. The depth d is linear, so by the divergence theorem that integral is the
pressure gradient times the immersed volume: F = (E/H) V(δ) at penetration δ, and the contact's
stiffness is the cross-section of the tip at the panel's surface, k_e = dF/dδ = (E/H) A(δ).
For a sphere of radius R, V = π δ² (R − δ/3) and A = π δ (2R − δ): at the target force f_d,
δ solves (E/H) V(δ) = |f_d| and k_e = (E/H) π δ (2R − δ) ≈ 2 √(π E R |f_d| / H).
"""

from __future__ import annotations

import math


def sphere_depth(force: float, modulus: float, half_thickness: float, radius: float) -> float:
    """δ [m] at which a rigid sphere of `radius` pressed into a compliant slab (pressure
    E d / H) carries `force` [N]; at most the sphere's radius (then the flat of a half-immersed
    sphere) or H (the field's depth)."""
    g = modulus / half_thickness  # [Pa/m], the pressure gradient
    top = min(radius, half_thickness)

    def carried(d: float) -> float:
        return g * math.pi * d * d * (radius - d / 3.0)

    if force <= 0.0:
        return 0.0
    if carried(top) <= force:
        return top
    lo, hi = 0.0, top
    for _ in range(100):  # carried() is increasing on [0, top]
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if carried(mid) < force else (lo, mid)
    return 0.5 * (lo + hi)


def sphere_stiffness(force: float, modulus: float, half_thickness: float, radius: float) -> float:
    """k_e = dF/dδ [N/m] of the sphere on the slab at the penetration that carries `force`."""
    d = sphere_depth(force, modulus, half_thickness, radius)
    d = max(d, 1e-9)
    return (modulus / half_thickness) * math.pi * d * (2.0 * radius - d)
