"""The pre-flight check of a scenario: its loops, sampled as they will run, and its set-up.

`check_scenario` reads the scenario and the controller's model plant only (no diagram, no
simulation) and returns a `Report`; `docs/check.md` says what each item computes and why.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from drake_prioctl.check import contact
from drake_prioctl.check.arm import Arm, Pose
from drake_prioctl.check.continuous import force_cubic, second_order
from drake_prioctl.check.report import Item, Report, significant
from drake_prioctl.check.sampled import (
    Sampling,
    boundary,
    force_loop,
    observer_pole,
    second_order_loop,
    spectrum,
)
from drake_prioctl.check.setup_items import setup_items
from drake_prioctl.errors import ConfigError
from drake_prioctl.filters import filter_pole
from drake_prioctl.scenario_world import friction_arrays
from drake_prioctl.scenarios import Scenario, resolved

#: The observer should be this much faster than the fastest task it compensates (a rule of
#: thumb for a disturbance estimate inside a loop: below it the estimate lags the task).
OBSERVER_SEPARATION = 3.0


def sampling_of(s: Scenario) -> Sampling:
    """How the scenario's loops are sampled: its period, its command delay (with the jitter at
    its worst), what the controller reads and the observer's discretisation."""
    c = s.sensing
    measured = not (c.encoder_resolution == 0 and c.encoder_noise_std == 0 and c.velocity == "true")
    h = s.time_step
    differentiated = c.velocity == "differentiated"
    return Sampling(
        h=h,
        delay=int(c.command_delay_ticks) + int(c.command_jitter_ticks),
        measured=measured,
        velocity_pole=filter_pole(c.velocity_cutoff_hz, h) if differentiated else 0.0,
        observer_gain=float(s.observer.gain),
        trapezoidal=s.observer.discretisation == "trapezoidal",
        compensate=bool(s.observer.compensate),
        force_pole=filter_pole(s.sensor.cutoff_hz, h),
        contact_pole=filter_pole(s.observer.contact_cutoff_hz, h),
        tool_mass=float(s.tool.mass) if s.tool.enabled else 0.0,
    )


def describe(s: Scenario) -> str:
    """The sampling in words, for the report's header and the refusal lines."""
    c = s.sensing
    delay = int(c.command_delay_ticks)
    parts = [f"h = {s.time_step * 1e3:g} ms"]
    parts.append(f"{delay} tick{'s' if delay != 1 else ''} of command delay")
    if c.command_jitter_ticks:
        parts[-1] += f" + {c.command_jitter_ticks} of jitter"
    if c.velocity == "differentiated":
        cutoff = f" filtered at {c.velocity_cutoff_hz:g} Hz" if c.velocity_cutoff_hz else ""
        parts.append(f"velocity differentiated{cutoff}")
    if s.sensor.cutoff_hz and s.tool.enabled:
        parts.append(f"F/T filtered at {s.sensor.cutoff_hz:g} Hz")
    parts.append(
        f"observer {s.observer.discretisation}" + ("" if s.observer.compensate else " off")
    )
    return ", ".join(parts)


def _fmt(x: float) -> str:
    return f"{x:.3g}"


def _gains(values, k: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(values, dtype=float).reshape(-1), (k,)).copy()


def _with(values, indices, new: float) -> list[float]:
    """`values` (as written: one value or one per axis) with the entries `indices` set to
    `new`; a single value stays a single value."""
    out = [float(v) for v in values]
    if len(out) == 1:
        return [new]
    for i in indices:
        out[i] = new
    return out


def _radius(A) -> float:
    return spectrum(A).radius


def second_order_item(section, name, what, field, gains, kp, kd, samp, why) -> list[Item]:
    """A position or orientation task's loop (kp already per unit error: K_op/2 for ε): its
    item, and a second one for kd when only a smaller kp and kd together are stable."""
    cont = second_order(kp, kd)
    sp = spectrum(second_order_loop(kp, kd, samp))
    item = Item(
        section,
        name,
        what,
        continuous=f"ω_n {_fmt(cont.omega_max)} rad/s, ζ {cont.damping:.2f}",
        radius=sp.radius,
        margin=sp.margin,
        damping=sp.damping,
        omega=cont.omega_max,
    )
    scale = gains[0] / kp  # the field's kp per unit of the loop's (2 for an orientation)
    b_kp = boundary(lambda g: _radius(second_order_loop(g, kd, samp)), kp)
    item.bound = f"kp < {_fmt(b_kp * scale)}" if b_kp else "any kp"
    item.limit = b_kp * scale if b_kp else None
    if sp.stable and cont.hurwitz:
        return [item]
    item.status, item.field, item.value = "FAIL", f"{field}.kp", gains[1]
    outside = f"has a pole outside the unit circle (|z| = {sp.radius:.4g})"
    if b_kp is not None and b_kp < kp:
        item.expected = (
            f"at most {_fmt(b_kp * scale)} [1/s^2]: beyond it the sampled loop ({why}, kd = "
            f"{kd:g}) {outside}"
        )
        item.passing = _with(gains[1], gains[2], significant(0.9 * b_kp * scale))
        return [item]
    b_kd = boundary(lambda g: _radius(second_order_loop(kp, g, samp)), kd)
    if b_kd is not None and b_kd < kd:
        item.field, item.value = f"{field}.kd", gains[3]
        item.expected = (
            f"at most {_fmt(b_kd)} [1/s]: above it the sampled loop ({why}, kp = "
            f"{kp * scale:g}) {outside}"
        )
        item.passing = _with(gains[3], gains[2], significant(0.9 * b_kd))
        item.bound = f"kd < {_fmt(b_kd)}"
        return [item]
    # Neither alone: scale the loop's bandwidth, kp by c² and kd by c (the same ζ).
    c = boundary(lambda g: _radius(second_order_loop(g * g * kp, g * kd, samp)), 1.0)
    if c is None:
        item.expected = f"gains with which the sampled loop ({why}) is stable: none found"
        return [item]
    c *= 0.9
    kp_ok, kd_ok = significant(c * c * kp * scale), significant(c * kd)
    item.bound = f"kp < {_fmt(c * c * kp * scale / 0.81)} with kd < {_fmt(c * kd / 0.9)}"
    item.expected = (
        f"at most {_fmt(kp_ok)} [1/s^2] with kd at most {_fmt(kd_ok)}: no kp alone or kd alone "
        f"makes the sampled loop ({why}) stable; at this ζ the bandwidth must come down"
    )
    item.passing = _with(gains[1], gains[2], kp_ok)
    kd_item = Item(section, name, what, status="FAIL", field=f"{field}.kd", value=gains[3])
    kd_item.expected = f"at most {_fmt(kd_ok)} [1/s] with kp at most {_fmt(kp_ok)} (above)"
    kd_item.passing = _with(gains[3], gains[2], kd_ok)
    kd_item.bound = item.bound
    return [item, kd_item]


def task_items(arm: Arm, samp: Sampling, why: str) -> list[Item]:
    """Every position and orientation task's loop (eqs 24–25, 34–35)."""
    items = []
    for i, (level, cfg_level) in enumerate(zip(arm.levels, arm.scenario.levels, strict=True)):
        for j, (task, cfg) in enumerate(zip(level, cfg_level.tasks, strict=True)):
            if task.kind == "force":
                continue
            field = f"levels[{i}].tasks[{j}]"
            half = 0.5 if task.kind == "orientation" else 1.0  # ε ≈ θ/2 (eq 25)
            kp, kd = _gains(cfg.kp, task.dim), _gains(cfg.kd, task.dim)
            worst = None
            for pair in sorted({(a, b) for a, b in zip(kp, kd, strict=True)}):
                axes = [k for k in range(task.dim) if (kp[k], kd[k]) == pair]
                what = "eq 25, ε ≈ θ/2" if half < 1 else f"eq 24, {task.axes}"
                found = second_order_item(
                    f"level {i + 1}",
                    task.name,
                    what,
                    field,
                    (pair[0], cfg.kp, axes, cfg.kd),
                    half * pair[0],
                    pair[1],
                    samp,
                    why,
                )
                key = (found[0].status == "FAIL", found[0].radius)
                if worst is None or key > (worst[0].status == "FAIL", worst[0].radius):
                    worst = found
            items += worst
    return items


def pressed_box(arm: Arm, task):
    """The environment box nearest the force task's point at q_initial (the one it presses,
    as `builder.check_force_directions` finds it), or None."""
    arm._set(arm.scenario.q_initial)
    p = arm.point(task)
    best = None
    for box in arm.scenario.environment:
        X = RigidTransform(RollPitchYaw(box.rpy), np.asarray(box.position, dtype=float))
        half = 0.5 * np.asarray(box.size, dtype=float)
        d = np.linalg.norm(X @ np.clip(X.inverse() @ p, -half, half) - p)
        if best is None or d < best[0]:
            best = (d, box)
    return None if best is None else best[1]


def force_items(arm: Arm, poses: list[Pose], samp: Sampling, why: str) -> list[Item]:
    """Each force task's loop (eqs 23, 33, 40): against the compliant panel it presses, and
    held (stuck by friction, or on a rigid surface)."""
    s, items = arm.scenario, []
    for i, (level, cfg_level) in enumerate(zip(arm.levels, s.levels, strict=True)):
        for j, (task, cfg) in enumerate(zip(level, cfg_level.tasks, strict=True)):
            if task.kind != "force":
                continue
            field, section = f"levels[{i}].tasks[{j}]", f"level {i + 1}"
            kp, ki = float(task.kp[0]), float(task.ki[0])
            kd, kd_c = float(task.kd[0]), float(task.kd_contact[0])
            kd_field = f"{field}.kd_contact" if cfg.kd_contact else f"{field}.kd"
            force = float(np.linalg.norm(task.target[task.rows]))
            box = pressed_box(arm, task)
            k_e = None
            if box is not None and box.hydroelastic == "compliant" and s.tool.enabled:
                H = 0.5 * min(box.size)
                k_e = contact.sphere_stiffness(
                    force, box.hydroelastic_modulus, H, s.tool.tip_radius
                )
            masses = [arm.force_rows(p, i, task) for p in poses]
            m_c = min(float(c[0, 0]) for c, _ in masses)
            m_h = max(float(h[0, 0]) for _, h in masses)
            if k_e is not None:
                items.append(
                    _compliant(
                        section,
                        task.name,
                        field,
                        kd_field,
                        cfg,
                        kp,
                        ki,
                        kd_c,
                        k_e,
                        m_c,
                        samp,
                        why,
                        box.name,
                    )
                )
                if kd_c != kd:  # what the approach's damping would do in contact
                    approach = force_cubic(kp, ki, kd, k_e)
                    items.append(
                        Item(
                            section,
                            task.name,
                            f"eq 23, the approach's K_fd {kd:g}",
                            continuous=f"K_fd K_fp = {approach.lhs / k_e:.3g} "
                            f"{'>' if approach.hurwitz else '<'} K_fi = {ki:g}",
                            status="note",
                            bound="why kd_contact" if not approach.hurwitz else "",
                        )
                    )
            items.append(_held(section, task.name, field, cfg, kp, ki, kd_c, m_h, samp, why))
    return items


def _compliant(section, name, field, kd_field, cfg, kp, ki, kd, k_e, mass, samp, why, box):
    routh = force_cubic(kp, ki, kd, k_e)
    sp = spectrum(force_loop(kp, ki, kd, samp, mass=mass, stiffness=k_e))
    item = Item(
        section,
        name,
        f"eq 23, {box} k_e {_fmt(k_e)} N/m, {mass:.1f} kg",
        continuous=f"K_fd K_fp = {routh.lhs / k_e:.3g} {'>' if routh.hurwitz else '<'} "
        f"K_fi = {ki:g}",
        radius=sp.radius,
        margin=sp.margin,
        damping=sp.damping,
        bound=f"K_fd > {_fmt(ki / kp)}" if ki > 0 else "",
        omega=routh.modes.omega_max,
        limit=ki / kp if ki > 0 else None,
    )
    if not routh.hurwitz:  # Routh–Hurwitz, with no contact damping (its worst case)
        item.status, item.field = "FAIL", kd_field
        item.value = cfg.kd_contact or cfg.kd
        item.expected = (
            f"K_fd K_fp > K_fi in contact (eq 23 on a contact of stiffness k_e: s³ + K_fd s² + "
            f"k_e K_fp s + k_e K_fi is Hurwitz only then): K_fd above {_fmt(ki / kp)} 1/s"
        )
        item.passing = [significant(1.5 * ki / kp)]
    elif not sp.stable:
        b = boundary(lambda g: _radius(force_loop(g, ki, kd, samp, mass=mass, stiffness=k_e)), kp)
        item.status, item.field, item.value = "FAIL", f"{field}.kp", cfg.kp
        item.expected = (
            f"K_fp at most {_fmt(b or 0.0)} [m/s^2/N] for a stable sampled force loop ({why}, "
            f"|z| = {sp.radius:.4g})"
        )
        item.passing = [significant(0.9 * b)] if b else None
    return item


def _held(section, name, field, cfg, kp, ki, kd, mass, samp, why):
    sp = spectrum(force_loop(kp, ki, kd, samp, mass=mass, stiffness=None))
    b = boundary(lambda g: _radius(force_loop(g, ki, kd, samp, mass=mass, stiffness=None)), kp)
    item = Item(
        section,
        name,
        f"eq 23, held, {mass:.1f} kg",
        continuous="",
        radius=sp.radius,
        margin=sp.margin,
        damping=sp.damping,
        bound=f"K_fp < {_fmt(b)}" if b else "any K_fp",
        limit=b,
    )
    if not sp.stable:
        item.status, item.field, item.value = "FAIL", f"{field}.kp", cfg.kp
        item.expected = (
            f"K_fp at most {_fmt(b or 0.0)} [m/s^2/N]: held, the force follows the push within "
            f"the step and the per-tick gain {mass:.1f} kg x K_fp must stay below about 2 "
            f"({why}, |z| = {sp.radius:.4g})"
        )
        item.passing = [significant(0.9 * b)] if b else None
    return item


def observer_items(s: Scenario, samp: Sampling, fastest: float) -> list[Item]:
    """The observer's own discretisation (eq 21, Appendix A) and its speed against the tasks."""
    K, h = float(s.observer.gain), s.time_step
    z = observer_pole(K, h, samp.trapezoidal)
    what = "eq 21, trapezoidal (App. A)" if samp.trapezoidal else "eq 21, momentum balance"
    item = Item(
        "observer",
        "residual r",
        what,
        continuous=f"K_obs {K:g} 1/s",
        radius=abs(z),
        margin=1.0 - abs(z),
        damping=1.0 if z > 0 else 0.0,
        bound=f"K_obs h = {K * h:.3g} < 1",
    )
    if not K * h < 1.0:
        item.status, item.field, item.value = "FAIL", "observer.gain", K
        item.expected = (
            f"K_obs below 1/time_step = {1.0 / h:g} 1/s (K_obs h < 1, which MomentumObserver "
            "requires: the momentum balance's forward Euler alternates beyond it)"
        )
        item.passing = significant(min(150.0, 0.5 / h))
    items = [item]
    ratio = K / fastest if fastest > 0 else float("inf")
    items.append(
        Item(
            "observer",
            "bandwidth",
            f"K_obs / fastest ω_n {_fmt(fastest)}",
            continuous=f"{ratio:.1f}x",
            bound=f">= {OBSERVER_SEPARATION:g}x",
            status="ok" if ratio >= OBSERVER_SEPARATION or not s.observer.compensate else "warn",
        )
    )
    return items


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
            continuous=f"b > {_fmt(float(need.max()))} N m s/rad",
            bound=f"joints: {_fmt(float(viscous.min()))}",
            status="warn" if short.any() else "ok",
        )
    )
    if s.safety.enabled:
        Ks = _gains(s.safety.stiffness, n)  # >= 0, as `resolved` checked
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
        lambda x: _radius(second_order_loop(x * Kp, Kd, samp, observer=False)),
        1.0,
        floor=1e-9 / top,  # down to 1e-9 Nm/rad: a typing error of 1e300 still finds its bound
    )
    item = Item(
        section,
        "fallback" if prefix == "safety" else "impedance",
        what,
        continuous=f"ω_n {_fmt(cont.omega_min)}–{_fmt(cont.omega_max)} rad/s, ζ {cont.damping:.2f}",
        radius=sp.radius,
        margin=sp.margin,
        damping=sp.damping,
        bound=f"stiffness < {_fmt(g * top)}" if g else "any stiffness",
        limit=g * top if g else None,
    )
    if sp.stable and cont.hurwitz:
        return item
    item.status = "FAIL"
    if g is not None and g < 1.0:
        item.field, item.value = f"{prefix}.stiffness", stiffness
        item.expected = (
            f"at most {_fmt(g * top)} [Nm/rad] for a stable sampled joint impedance ({why}, "
            f"|z| = {sp.radius:.4g})"
        )
        item.passing = [significant(0.9 * g * float(v)) for v in stiffness]
        return item
    gd = boundary(
        lambda x: _radius(second_order_loop(Kp, x * Kd, samp, observer=False)),
        1.0,
        floor=1e-9 / max(damping, 1e-300),
    )
    item.field, item.value = f"{prefix}.damping", damping
    item.expected = f"a damping with which the sampled joint impedance ({why}) is stable"
    if gd is not None:
        item.expected = f"at most {_fmt(gd * damping)} [Nm s/rad]: above it the sampled joint "
        item.expected += f"impedance ({why}) has a pole outside the unit circle"
        item.passing = significant(0.9 * gd * damping)
    return item


def check_scenario(scenario: Scenario) -> Report:
    """The pre-flight check of `scenario` (resolved here): no diagram, no simulation."""
    start = time.perf_counter()
    s = resolved(scenario)
    arm = Arm(s)
    samp, why = sampling_of(s), describe(s)
    q_target, *residual = arm.target_configuration()
    poses = [arm.pose("q_initial", s.q_initial)]
    if np.max(np.abs(q_target - poses[0].q)) > 1e-4:  # the IK's own rounding: the same pose
        poses.append(arm.pose("the targets", q_target))
    items = task_items(arm, samp, why) + force_items(arm, poses, samp, why)
    order = {f"level {i + 1}": i for i in range(len(s.levels))}
    items.sort(key=lambda item: order[item.section])
    fastest = max((item.omega for item in items), default=0.0)
    items += observer_items(s, samp, fastest)
    items += nullspace_items(arm, poses, samp, why)
    items += setup_items(arm, poses, tuple(residual))
    return Report(s.name, why, items, time.perf_counter() - start)
