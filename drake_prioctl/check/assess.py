"""The pre-flight check of a scenario: its loops, sampled as they will run, and its set-up.

`check_scenario` reads the scenario and the controller's model plant only (no diagram, no
simulation) and returns a `Report`; `docs/check.md` says what each item computes and why.
"""

from __future__ import annotations

import time

import numpy as np

from drake_prioctl.check.arm import Arm
from drake_prioctl.check.continuous import second_order
from drake_prioctl.check.force_items import force_items
from drake_prioctl.check.impedance_items import nullspace_items
from drake_prioctl.check.report import Item, Report, fmt, per_axis, replaced, significant
from drake_prioctl.check.sampled import (
    Sampling,
    boundary,
    observer_pole,
    radius,
    second_order_loop,
    spectrum,
)
from drake_prioctl.check.setup_items import setup_items
from drake_prioctl.controller.force_task import ForceTask
from drake_prioctl.controller.tasks import OrientationTask
from drake_prioctl.filters import filter_pole
from drake_prioctl.scenarios import Scenario, resolved

#: The observer should be this much faster than the fastest task it compensates (a rule of
#: thumb for a disturbance estimate inside a loop: below it the estimate lags the task).
OBSERVER_SEPARATION = 3.0


def sampling_of(s: Scenario) -> Sampling:
    """How the scenario's loops are sampled: its period, its command delay (with the jitter at
    its worst), what the controller reads and the observer's discretisation."""
    c = s.sensing
    # What world.station.sensing_is_ideal decides (the check reads the data, not the world).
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
    parts.append(
        f"{delay} tick{'s' if delay != 1 else ''} of command delay" if delay else "no command delay"
    )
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


def second_order_item(section, name, what, field, gains, kp, kd, samp, why) -> list[Item]:
    """A position or orientation task's loop (kp already per unit error: K_op/2 for ε): its
    item, and a second one for kd when only a smaller kp and kd together are stable."""
    cont = second_order(kp, kd)
    sp = spectrum(second_order_loop(kp, kd, samp))
    item = Item(
        section,
        name,
        what,
        continuous=f"ω_n {fmt(cont.omega_max)} rad/s, ζ {cont.damping:.2f}",
        radius=sp.radius,
        margin=sp.margin,
        damping=sp.damping,
        omega=cont.omega_max,
    )
    scale = gains[0] / kp  # the field's kp per unit of the loop's (2 for an orientation)
    b_kp = boundary(lambda g: radius(second_order_loop(g, kd, samp)), kp)
    item.bound = f"kp < {fmt(b_kp * scale)}" if b_kp else "any kp"
    item.limit = b_kp * scale if b_kp else None
    if sp.stable and cont.hurwitz:
        return [item]
    item.status, item.field, item.value = "FAIL", f"{field}.kp", gains[1]
    outside = f"has a pole outside the unit circle (|z| = {sp.radius:.4g})"
    if b_kp is not None and b_kp < kp:
        item.expected = (
            f"at most {fmt(b_kp * scale)} [1/s^2]: beyond it the sampled loop ({why}, kd = "
            f"{kd:g}) {outside}"
        )
        item.passing = replaced(gains[1], gains[2], significant(0.9 * b_kp * scale))
        return [item]
    b_kd = boundary(lambda g: radius(second_order_loop(kp, g, samp)), kd)
    if b_kd is not None and b_kd < kd:
        item.field, item.value = f"{field}.kd", gains[3]
        item.expected = (
            f"at most {fmt(b_kd)} [1/s]: above it the sampled loop ({why}, kp = "
            f"{kp * scale:g}) {outside}"
        )
        item.passing = replaced(gains[3], gains[2], significant(0.9 * b_kd))
        item.bound = f"kd < {fmt(b_kd)}"
        return [item]
    # Neither alone: scale the loop's bandwidth, kp by c² and kd by c (the same ζ).
    c = boundary(lambda g: radius(second_order_loop(g * g * kp, g * kd, samp)), 1.0)
    if c is None:
        item.expected = f"gains with which the sampled loop ({why}) is stable: none found"
        return [item]
    c *= 0.9
    kp_ok, kd_ok = significant(c * c * kp * scale), significant(c * kd)
    item.bound = f"kp < {fmt(c * c * kp * scale / 0.81)} with kd < {fmt(c * kd / 0.9)}"
    item.expected = (
        f"at most {fmt(kp_ok)} [1/s^2] with kd at most {fmt(kd_ok)}: no kp alone or kd alone "
        f"makes the sampled loop ({why}) stable; at this ζ the bandwidth must come down"
    )
    item.passing = replaced(gains[1], gains[2], kp_ok)
    kd_item = Item(section, name, what, status="FAIL", field=f"{field}.kd", value=gains[3])
    kd_item.expected = f"at most {fmt(kd_ok)} [1/s] with kp at most {fmt(kp_ok)} (above)"
    kd_item.passing = replaced(gains[3], gains[2], kd_ok)
    kd_item.bound = item.bound
    return [item, kd_item]


def task_items(arm: Arm, samp: Sampling, why: str) -> list[Item]:
    """Every position and orientation task's loop (eqs 24–25, 34–35)."""
    items = []
    for i, (level, cfg_level) in enumerate(zip(arm.levels, arm.scenario.levels, strict=True)):
        for j, (task, cfg) in enumerate(zip(level, cfg_level.tasks, strict=True)):
            if isinstance(task, ForceTask):
                continue
            field = f"levels[{i}].tasks[{j}]"
            half = 0.5 if isinstance(task, OrientationTask) else 1.0  # ε ≈ θ/2 (eq 25)
            kp, kd = per_axis(cfg.kp, task.dim), per_axis(cfg.kd, task.dim)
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
            f"K_obs / fastest ω_n {fmt(fastest)}",
            continuous=f"{ratio:.1f}x",
            bound=f">= {OBSERVER_SEPARATION:g}x",
            status="ok" if ratio >= OBSERVER_SEPARATION or not s.observer.compensate else "warn",
        )
    )
    return items


def check_scenario(scenario: Scenario) -> Report:
    """The pre-flight check of `scenario` (resolved here): no diagram, no simulation."""
    start = time.perf_counter()
    s = resolved(scenario)
    arm = Arm(s)
    samp, why = sampling_of(s), describe(s)
    q_target, *residual = arm.target_configuration()
    poses = [arm.pose("q_initial", s.q_initial)]
    # Targets taken at q_initial to 0.1 mm (case1's tip_xy) leave it 1e-4 rad off: the same.
    if np.max(np.abs(q_target - poses[0].q)) > 1e-3:
        poses.append(arm.pose("the targets", q_target))
    items = task_items(arm, samp, why) + force_items(arm, poses, samp, why)
    order = {f"level {i + 1}": i for i in range(len(s.levels))}
    items.sort(key=lambda item: order[item.section])
    fastest = max((item.omega for item in items), default=0.0)
    items += observer_items(s, samp, fastest)
    items += nullspace_items(arm, poses, samp, why)
    items += setup_items(arm, poses, tuple(residual))
    return Report(s.name, why, items, time.perf_counter() - start)
