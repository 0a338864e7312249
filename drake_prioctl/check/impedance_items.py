"""The null space's lines of the pre-flight check: eq 36 sampled, the sampled spring's
passivity (Colgate and Brown 1994) and the §5.4 fallback's joint impedance (docs/check.md)."""

from __future__ import annotations

import numpy as np

from drake_prioctl.check.arm import Arm, Pose
from drake_prioctl.check.continuous import second_order
from drake_prioctl.check.report import Item, fmt, per_axis, significant
from drake_prioctl.check.sampled import Sampling, boundary, radius, second_order_loop, spectrum
from drake_prioctl.errors import ConfigError
from drake_prioctl.scenario_world import friction_arrays


def _positive(field: str, value, n: int, scalar: bool = False) -> np.ndarray:
    """`value` as n positive finite numbers (one is repeated), or a ConfigError naming it."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        what = "a positive number" if scalar else f"a positive number or {n} positive numbers"
        raise ConfigError(field, value, what)
    return arr


def nullspace_items(arm: Arm, poses: list[Pose], samp: Sampling, why: str) -> list[Item]:
    """Eq 36 at each pose, the sampled spring's passivity (Colgate and Brown 1994) and the
    §5.4 fallback's joint impedance."""
    s, n = arm.scenario, arm.plant.num_velocities()
    K = _positive("nullspace.stiffness", s.nullspace.stiffness, n)
    b = float(_positive("nullspace.damping", s.nullspace.damping, 1, scalar=True)[0])
    no_observer = Sampling(**{**samp.__dict__, "compensate": False})
    worst = None
    for pose in poses:
        level = pose.hierarchy.levels[-1]
        Z, Lam = level.Jbar_pinv.T, level.Lambda
        Kp, Kd = (
            np.linalg.solve(Lam, Z @ np.diag(K) @ Z.T),
            np.linalg.solve(Lam, b * np.eye(len(Z))),
        )
        item = _impedance(
            "null space",
            f"eq 36, {len(Z)} DOF, {pose.label}",
            "nullspace",
            Kp,
            Kd,
            s.nullspace.stiffness,
            b,
            no_observer,
            why,
        )
        if worst is None or item.radius > worst.radius:
            worst = item
    items = [worst]
    viscous = friction_arrays(s.robot_errors.friction, n)[0]
    need = 0.5 * K * s.time_step + (b if s.sensing.velocity == "differentiated" else 0.0)
    short = viscous < need
    items.append(
        Item(
            "null space",
            "passivity",
            "Colgate–Brown 1994",
            continuous=f"b > {fmt(float(need.max()))} N m s/rad",
            bound=f"joints: {fmt(float(viscous.min()))}",
            status="warn" if short.any() else "ok",
        )
    )
    if s.safety.enabled:
        Ks = per_axis(s.safety.stiffness, n)  # >= 0, as `resolved` checked
        if np.any(Ks <= 0) or s.safety.damping <= 0:  # a pure damper or spring: marginal
            items.append(
                Item("null space", "fallback", "§5.4 fallback", status="note", bound="K or B 0")
            )
            return items
        worst = None
        for pose in poses:
            Kp = np.linalg.solve(pose.M, np.diag(Ks))
            Kd = np.linalg.solve(pose.M, s.safety.damping * np.eye(n))
            item = _impedance(
                "null space",
                f"§5.4 fallback, {pose.label}",
                "safety",
                Kp,
                Kd,
                s.safety.stiffness,
                s.safety.damping,
                no_observer,
                why,
            )
            if worst is None or item.radius > worst.radius:
                worst = item
        items.append(worst)
    return items


def _impedance(section, what, prefix, Kp, Kd, stiffness, damping, samp, why) -> Item:
    cont = second_order(Kp, Kd)
    sp = spectrum(second_order_loop(Kp, Kd, samp, observer=False))
    top = max(float(v) for v in stiffness)
    g = boundary(
        lambda x: radius(second_order_loop(x * Kp, Kd, samp, observer=False)),
        1.0,
        floor=1e-9 / top,  # down to 1e-9 Nm/rad: a typing error of 1e300 still finds its bound
    )
    item = Item(
        section,
        "fallback" if prefix == "safety" else "impedance",
        what,
        continuous=f"ω_n {fmt(cont.omega_min)}–{fmt(cont.omega_max)} rad/s, ζ {cont.damping:.2f}",
        radius=sp.radius,
        margin=sp.margin,
        damping=sp.damping,
        bound=f"stiffness < {fmt(g * top)}" if g else "any stiffness",
        limit=g * top if g else None,
    )
    if sp.stable and cont.hurwitz:
        return item
    item.status = "FAIL"
    if g is not None and g < 1.0:
        item.field, item.value = f"{prefix}.stiffness", stiffness
        item.expected = (
            f"at most {fmt(g * top)} [Nm/rad] for a stable sampled joint impedance ({why}, "
            f"|z| = {sp.radius:.4g})"
        )
        item.passing = [significant(0.9 * g * float(v)) for v in stiffness]
        return item
    gd = boundary(
        lambda x: radius(second_order_loop(Kp, x * Kd, samp, observer=False)),
        1.0,
        floor=1e-9 / max(damping, 1e-300),
    )
    item.field, item.value = f"{prefix}.damping", damping
    item.expected = f"a damping with which the sampled joint impedance ({why}) is stable"
    if gd is not None:
        item.expected = f"at most {fmt(gd * damping)} [Nm s/rad]: above it the sampled joint "
        item.expected += f"impedance ({why}) has a pole outside the unit circle"
        item.passing = significant(0.9 * gd * damping)
    return item
