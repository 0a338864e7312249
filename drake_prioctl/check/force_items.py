"""The force task's lines of the pre-flight check: eq 23 against the panel it presses (with
eq 40's stiffness from the hydroelastic modulus and the tip) and held (docs/check.md)."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from drake_prioctl.check import contact
from drake_prioctl.check.arm import Arm, Pose
from drake_prioctl.check.continuous import force_cubic
from drake_prioctl.check.report import Item, fmt, significant
from drake_prioctl.check.sampled import Sampling, boundary, force_loop, radius, spectrum
from drake_prioctl.controller.force_task import ForceTask


def pressed_box(arm: Arm, task):
    """The environment box nearest the force task's point at q_initial (the one it presses,
    as `builder.check_force_directions` finds it), or None."""
    arm.set_configuration(arm.scenario.q_initial)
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
            if not isinstance(task, ForceTask):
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
        f"eq 23, {box} k_e {fmt(k_e)} N/m, {mass:.1f} kg",
        continuous=f"K_fd K_fp = {routh.lhs / k_e:.3g} {'>' if routh.hurwitz else '<'} "
        f"K_fi = {ki:g}",
        radius=sp.radius,
        margin=sp.margin,
        damping=sp.damping,
        bound=f"K_fd > {fmt(ki / kp)}" if ki > 0 else "",
        omega=routh.modes.omega_max,
        limit=ki / kp if ki > 0 else None,
    )
    if not routh.hurwitz:  # Routh–Hurwitz, with no contact damping (its worst case)
        item.status, item.field = "FAIL", kd_field
        item.value = cfg.kd_contact or cfg.kd
        item.expected = (
            f"K_fd K_fp > K_fi in contact (eq 23 on a contact of stiffness k_e: s³ + K_fd s² + "
            f"k_e K_fp s + k_e K_fi is Hurwitz only then): K_fd above {fmt(ki / kp)} 1/s"
        )
        item.passing = [significant(1.5 * ki / kp)]
    elif not sp.stable:
        b = boundary(lambda g: radius(force_loop(g, ki, kd, samp, mass=mass, stiffness=k_e)), kp)
        item.status, item.field, item.value = "FAIL", f"{field}.kp", cfg.kp
        item.expected = (
            f"K_fp at most {fmt(b or 0.0)} [m/s^2/N] for a stable sampled force loop ({why}, "
            f"|z| = {sp.radius:.4g})"
        )
        item.passing = [significant(0.9 * b)] if b else None
    return item


def _held(section, name, field, cfg, kp, ki, kd, mass, samp, why):
    sp = spectrum(force_loop(kp, ki, kd, samp, mass=mass, stiffness=None))
    b = boundary(lambda g: radius(force_loop(g, ki, kd, samp, mass=mass, stiffness=None)), kp)
    item = Item(
        section,
        name,
        f"eq 23, held, {mass:.1f} kg",
        continuous="",
        radius=sp.radius,
        margin=sp.margin,
        damping=sp.damping,
        bound=f"K_fp < {fmt(b)}" if b else "any K_fp",
        limit=b,
    )
    if not sp.stable:
        item.status, item.field, item.value = "FAIL", f"{field}.kp", cfg.kp
        item.expected = (
            f"K_fp at most {fmt(b or 0.0)} [m/s^2/N]: held, the force follows the push within "
            f"the step and the per-tick gain {mass:.1f} kg x K_fp must stay below about 2 "
            f"({why}, |z| = {sp.radius:.4g})"
        )
        item.passing = [significant(0.9 * b)] if b else None
    return item
