"""The metrics of a run, from its log: task errors in and out of the pushes, the null space's
yield, the observer's error, the limits and the safety layer's events (metrics.json)."""

import numpy as np

from drake_prioctl.analysis.conditioning import well_conditioned_errors
from drake_prioctl.analysis.disturbance import model_disturbance, split_residual_error
from drake_prioctl.builder import BuiltScenario
from drake_prioctl.controller.force_task import ForceTask
from drake_prioctl.controller.tasks import OrientationTask
from drake_prioctl.controller.watchdog import REASONS
from drake_prioctl.scenario_world import friction_arrays, per_joint
from drake_prioctl.scenarios import Scenario


def priority_residuals(hierarchy) -> tuple[float, float]:
    """The largest residual of eq 13 (J_aug,i−1 J̄_i^# = 0) and of eq 14 (J̄_i M⁻¹ J̄_jᵀ = 0, i≠j),
    each relative to the sizes of the factors, for one tick's hierarchy."""
    levels = hierarchy.levels
    Minv = hierarchy.M_inv
    eq13 = 0.0
    eq14 = 0.0
    for i in range(1, len(levels)):
        above = np.vstack([lv.Jbar for lv in levels[:i]])
        pinv = levels[i].Jbar_pinv
        scale = np.linalg.norm(above) * np.linalg.norm(pinv)
        eq13 = max(eq13, float(np.linalg.norm(above @ pinv) / scale))
        for j in range(i):
            a, b = levels[i].Jbar, levels[j].Jbar
            scale = np.linalg.norm(a) * np.linalg.norm(Minv) * np.linalg.norm(b)
            eq14 = max(eq14, float(np.linalg.norm(a @ Minv @ b.T) / scale))
    return eq13, eq14


def _push_mask(built: BuiltScenario, t: np.ndarray) -> np.ndarray:
    source = built.station.pushes
    return np.array([bool(source.active(ti)) for ti in t], dtype=bool)


def pushes_start(built: BuiltScenario) -> float:
    """When the first push starts (the end of the run when there is none) [s]."""
    pushes = built.station.pushes.pushes
    return min((p.start for p in pushes), default=built.scenario.duration)


def task_metrics(
    task,
    level: int,
    e: np.ndarray,
    t: np.ndarray,
    during: np.ndarray,
    first_push: float,
    tool_contact: dict | None = None,
) -> dict:
    """Per-task metrics: error norms, plus contact timing for force and η for orientation.

    A force task's `time_to_first_contact_s` is the tool's first true contact,
    `tool_contact["first_s"]` (None: it never touched), when the run watched the plant's contact
    results; `first_measured_contact_s` is the first tick at which the measured |f_f| passed
    the task's `contact_threshold`, what the controller sees. The two differ on a realistic
    sensor: noise, bias and the tool's m·a while the arm sets off can cross the threshold long
    before the tool touches (case1_real with sensor.seed=3: 0.013 s against 0.886 s)."""
    norm = np.linalg.norm(e, axis=1)
    units = task.units
    orientation = isinstance(task, OrientationTask)  # its error ε is sin(θ/2) along an axis
    axes = getattr(task, "axes", "xyz") if not orientation else "xyz"
    out = {
        "name": task.name,
        "level": level,
        "kind": getattr(task, "kind", type(task).__name__),
        "units": units,
        "axes": axes,
        "dim": int(task.dim),
    }
    if orientation:
        sin_half = np.clip(norm, 0.0, 1.0)  # |ε| = sin(θ/2), η = cos(θ/2) ≥ 0
        norm = 2.0 * np.arcsin(sin_half)
        out["min_eta"] = float(np.sqrt(1.0 - sin_half**2).min())
        out["peak_angle_deg"] = float(np.degrees(norm.max()))
        out["peak_angle_during_pushes_deg"] = (
            float(np.degrees(norm[during].max())) if during.any() else 0.0
        )
    out["final_error"] = float(norm[-1])
    out["peak_error"] = float(norm.max())
    out["peak_error_during_pushes"] = float(norm[during].max()) if during.any() else 0.0
    out["rms_error"] = float(np.sqrt(np.mean(norm**2)))
    if isinstance(task, ForceTask):
        f_d = np.linalg.norm(task.target[task.rows])
        measured = np.linalg.norm(task.target[task.rows] - e, axis=1)  # |f_f| on the axes
        touching = (measured > task.contact_threshold) & (t > 0.0)
        first = float(t[np.argmax(touching)]) if touching.any() else None
        out["first_measured_contact_s"] = first
        if tool_contact is not None:
            first = tool_contact["first_s"]
        out["time_to_first_contact_s"] = first
        settle = None
        if first is not None:
            window = (t >= first) & (t < first_push)
            outside = window & (norm > 0.1)
            if window.any() and not (norm[window][-1:] > 0.1).any():
                last = float(t[outside].max()) if outside.any() else first
                settle = last - first
        out["force_settling_time_s"] = settle  # to within 0.1 N, before the first push
        # The first impact: the largest |f_f| from first contact to the first push.
        peak = None
        if first is not None:
            window = (t >= first) & (t < first_push)
            peak = float(measured[window].max()) if window.any() else None
        out["first_contact_peak"] = peak
        out["first_contact_overshoot"] = float((peak - f_d) / f_d) if peak and f_d else None
        out["rms_error_during_pushes"] = (
            float(np.sqrt(np.mean(norm[during] ** 2))) if during.any() else 0.0
        )
        out["force_desired"] = float(f_d)
    return out


def push_intervals(built: BuiltScenario) -> list[dict]:
    """The push intervals, overlapping pushes merged, labelled A, B, C, … as in the paper."""
    return merged_intervals(built.station.pushes.pushes)


def merged_intervals(pushes) -> list[dict]:
    """The intervals of `pushes` (each with a start and an end), overlapping ones merged,
    labelled A, B, C, …"""
    spans = sorted((p.start, p.end) for p in pushes)
    merged: list[list[float]] = []
    for start, end in spans:
        if merged and start <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], end)
        else:
            merged.append([start, end])
    return [{"label": chr(ord("A") + i), "start": a, "end": b} for i, (a, b) in enumerate(merged)]


def nullspace_metrics(s: Scenario, pushes, log: dict[str, np.ndarray]) -> dict:
    """The `nullspace` section of metrics.json: the joints' deflection from q_d, and each
    push's yield (`pushes`: the run's Push schedule)."""
    t = log["t"]
    q_d = np.asarray(s.nullspace.q_desired)
    dq = np.abs(log["q"] - q_d).max(axis=1)
    per_push = []
    starts = sorted({p.start for p in pushes})
    spans = merged_intervals(pushes)
    for i, p in enumerate(pushes):
        window = (t >= p.start) & (t <= p.end)
        later = [st for st in starts if st >= p.end]
        after_t = later[0] if later else t[-1]
        idx = int(np.searchsorted(t, after_t) - 1)
        # The yield: the joints' motion from just before the push's interval (overlapping
        # pushes merged) — with the tasks exact, what the null space gave way. |q − q_d| alone
        # also holds the tasks' own motion away from q_d (Case I's 4 cm descent: 0.07 rad).
        span = next(sp for sp in spans if sp["start"] <= p.start <= sp["end"])
        before = max(int(np.searchsorted(t, span["start"])) - 1, 0)
        moved = np.abs(log["q"] - log["q"][before]).max(axis=1)
        per_push.append(
            {
                "push": i,
                "body": p.body,
                "peak_deflection_rad": float(dq[window].max()) if window.any() else 0.0,
                "time_after_s": float(t[idx]),
                "deflection_after_rad": float(dq[idx]),
                "time_before_s": float(t[before]),
                "peak_yield_rad": float(moved[window].max()) if window.any() else 0.0,
                "yield_after_rad": float(moved[idx]),
            }
        )
    return {
        "units": "rad",
        "q_desired": [float(v) for v in q_d],
        "peak_joint_deflection": float(dq.max()),
        "final_joint_error": float(dq[-1]),
        "peak_push_yield": max((e["peak_yield_rad"] for e in per_push), default=0.0),
        "largest_yield_after": max((e["yield_after_rad"] for e in per_push), default=0.0),
        "per_push": per_push,
        "stick_band": stick_band(s),
    }


def stick_band(s: Scenario) -> float:
    """max_i τ_s,i / K_i [rad]: how far from q_d the joint friction can hold a joint at rest
    against the null-space stiffness (0 without friction)."""
    n = len(s.q_initial)
    _, coulomb, static = friction_arrays(s.robot_errors.friction, n)
    stiffness = per_joint("nullspace.stiffness", s.nullspace.stiffness, n, 1.0, 1e-12)
    return float(np.max(np.maximum(static, coulomb) / stiffness))


def compute_metrics(
    built: BuiltScenario,
    log: dict[str, np.ndarray],
    wall_s: float,
    tick_s: list[float],
    audit: tuple[float, float],
    singularity_events: list[dict] | None = None,
    tool_contact: dict | None = None,
) -> dict:
    """The metrics of a run (see README): tasks, observer, null space, priority audit, speed.

    `singularity_events` are the SingularityMonitor's (its output port at the end of the run;
    None: no monitor). `tool_contact` is {"first_s": the time of the tool's first true contact,
    or None} when the run watched for it (None: it did not; see `task_metrics`)."""
    s = built.scenario
    t = log["t"]
    if t.size == 0:  # failed before the first tick was logged
        return {"scenario": s.name, "robot": s.robot, "duration_s": 0.0, "wall_s": wall_s}
    during = _push_mask(built, t)
    metrics: dict = {
        "scenario": s.name,
        "robot": s.robot,
        "controller": s.controller,
        "observer": bool(s.observer.compensate) and s.controller == "prioritized",
        "observer_gain": s.observer.gain,
        "observer_discretisation": s.observer.discretisation,
        "duration_s": float(t[-1]),
        "wall_s": wall_s,
        "real_time_factor": float(t[-1]) / wall_s if wall_s > 0 else 0.0,
        "controller_tick_us_median": float(np.median(tick_s) * 1e6) if tick_s else 0.0,
        "tasks": [],
    }
    for k, tasks in enumerate(built.controller.tasks):
        err = log[f"error_level_{k + 1}"]
        start = 0
        for task in tasks:
            e = err[:, start : start + task.dim]
            start += task.dim
            metrics["tasks"].append(
                task_metrics(task, k + 1, e, t, during, pushes_start(built), tool_contact)
            )
    metrics["intervals"] = push_intervals(built)
    firsts = [
        t["time_to_first_contact_s"]
        for t in metrics["tasks"]
        if t["kind"] == "force" and t["time_to_first_contact_s"] is not None
    ]
    if firsts:  # interval "I" of Fig 5: the approach to the surface
        metrics["intervals"].insert(0, {"label": "I", "start": 0.0, "end": min(firsts)})
    metrics["observer_estimate"] = None  # a baseline runs no observer
    if built.controller.observer is not None:
        est = np.linalg.norm(log["r"] - log["tau_true"], axis=1)
        metrics["observer_estimate"] = {
            "units": "Nm",
            "peak_error": float(est.max()),
            "rms_error": float(np.sqrt(np.mean(est**2))),
            "peak_true": float(np.linalg.norm(log["tau_true"], axis=1).max()),
        }
        contact = log.get("contact", np.zeros_like(log["v"]))
        d = model_disturbance(
            built.controller.model_plant,
            log["q"],
            log["v"],
            log["tau_applied"],
            contact,
            s.time_step,
        )
        metrics["observer_estimate"].update(
            split_residual_error(log["r"], log["tau_true"], d, s.observer.gain, s.time_step)
        )
        if "r_tared" in log:  # the tared estimate against the pushes, after the tare window
            after = t >= s.observer.tare_duration
            tared = np.linalg.norm(log["r_tared"] - log["tau_true"], axis=1)[after]
            metrics["observer_estimate"]["peak_error_vs_pushes_tared"] = float(tared.max())
            metrics["observer_estimate"]["rms_error_vs_pushes_tared"] = float(
                np.sqrt(np.mean(tared**2))
            )
    metrics["nullspace"] = nullspace_metrics(s, built.station.pushes.pushes, log)
    metrics["priority_audit"] = (
        {"eq13_max_residual": audit[0], "eq14_max_residual": audit[1]}
        if built.controller.hierarchy is not None
        else None  # a baseline has no hierarchy of eqs 6–15 to audit
    )
    metrics.update(safety_metrics(built, log, singularity_events))
    return metrics


def effort_of(built: BuiltScenario) -> np.ndarray:
    """The torque limits the run used [Nm], (nv,)."""
    limiter = built.controller.limiter
    return limiter.effort if limiter is not None else built.plant.GetEffortUpperLimits()


def intervals_of(flags: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) tick index of every run of True in `flags`."""
    edges = np.diff(np.r_[0, flags.astype(int), 0])
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True))


def well_conditioned_metrics(
    built: BuiltScenario,
    log: dict[str, np.ndarray],
    events: list[dict],
    tolerance: float = 1e-3,
) -> list[dict]:
    """Per task of every task level with a singularity event: its error along the level's
    well-conditioned directions (`conditioning.well_conditioned_errors`, with the controller's
    model at the logged configurations and the level's logged task error).

    Each entry has `peak_after_approach` (the largest from `approach_end_s`, the first push's
    start — or the end of the run without pushes), `peak_during_pushes`, `final`, and
    `settled_s`, the time from which it stays within `tolerance` (None: it ends beyond it),
    and how many of the level's `level_directions` were well-conditioned at the end and at
    the least (`well_conditioned_directions_final`, `_min`; 0: the error there is empty).
    Issue 7's promise is that these stay within 1 mm (`tolerance`) while a level is singular.
    """
    singular = sorted({int(e["level"]) - 1 for e in events})
    if not singular or built.controller.hierarchy is None:
        return []
    s = built.scenario
    t = log["t"]
    levels = built.controller.hierarchy.levels
    measured = well_conditioned_errors(
        built.controller.model_plant,
        levels,
        log["q"],
        {k: log[f"error_level_{k + 1}"] for k in singular},
        s.hierarchy.singular_start,
        s.hierarchy.singular_end,
        which=singular,
    )
    during = _push_mask(built, t)
    approach_end = pushes_start(built)
    after = t >= approach_end
    out = []
    for k in singular:
        start = 0
        for task in levels[k]:
            norm = np.linalg.norm(measured.errors[k][:, start : start + task.dim], axis=1)
            start += task.dim
            beyond = np.flatnonzero(norm > tolerance)
            if beyond.size == 0:
                settled = float(t[0])
            elif beyond[-1] + 1 < t.size:
                settled = float(t[beyond[-1] + 1])
            else:
                settled = None
            out.append(
                {
                    "level": k + 1,
                    "task": task.name,
                    "units": task.units,
                    "approach_end_s": float(approach_end),
                    "peak_after_approach": float(norm[after].max()) if after.any() else None,
                    "peak_during_pushes": float(norm[during].max()) if during.any() else 0.0,
                    "final": float(norm[-1]),
                    "tolerance": tolerance,
                    "settled_s": settled,
                    "level_directions": int(sum(task.dim for task in levels[k])),
                    "well_conditioned_directions_final": int(measured.directions[k][-1]),
                    "well_conditioned_directions_min": int(measured.directions[k].min()),
                }
            )
    return out


def engagement_event(state: np.ndarray) -> dict:
    """The event of one engagement from the supervisor's `safety_state_estimated` row [mode,
    β, time, joint, value, reason]: the residual's fallback ("engage"), the approach from a
    singular start, or a latched loop fault of the watchdog, with its reason."""
    mode, joint = state[0], int(state[3])
    if mode > 2.5:  # LOOP_FAULT
        reason = REASONS[float(state[5])]
        event = {"t": float(state[2]), "kind": "loop_fault", "reason": reason}
        if reason == "joint_velocity":
            event["joint"] = joint + 1
        event["value"] = float(state[4])
        return event
    start = mode > 1.5  # the approach from a singular start (SafetySupervisor)
    return {
        "t": float(state[2]),
        "kind": "singular_start" if start else "engage",
        "joint": None if start else joint + 1,
        "value": float(state[4]),
    }


def safety_metrics(
    built: BuiltScenario, log: dict[str, np.ndarray], singularity_events: list[dict] | None = None
) -> dict:
    """The `limits`, `singularity` and `safety` sections of metrics.json (see the README).

    The singularity events are the SingularityMonitor's port (None: no monitor, no events).
    Called by `compute_metrics` after its empty-log return, so the log has ticks."""
    s = built.scenario
    t = log["t"]
    effort = effort_of(built)
    out: dict = {}
    demand, applied = log["tau_demand"], log["tau"]
    limiting = log["limiting"]
    limited = (
        np.any(limiting[:, :-1] < 1.0, axis=1) | (limiting[:, -1] > 0.0)
        if limiting.size
        else np.zeros(t.size, dtype=bool)
    )
    # Per controller tick: a run recorded for Meshcat is also logged at its publish times,
    # between ticks, where a change of one tick over a shorter interval is not a faster rate.
    h = s.time_step
    on_tick = np.abs(t / h - np.round(t / h)) < 1e-6
    tt, held = t[on_tick], applied[on_tick]
    rate = np.abs(np.diff(held, axis=0)) / (np.diff(tt)[:, None] * 1e3) if tt.size > 1 else []
    out["limits"] = {
        "effort_Nm": [float(x) for x in effort],
        "peak_demand_ratio": float(np.max(np.abs(demand) / effort)),
        "peak_applied_ratio": float(np.max(np.abs(applied) / effort)),
        "peak_rate_Nm_per_ms": float(np.max(rate)) if len(rate) else 0.0,
        "saturated_fraction": float(np.mean(limited)),
    }
    sigma = log["sigma"]
    events = list(singularity_events or [])
    out["singularity"] = {
        "threshold": s.hierarchy.singular_start,
        "events": sorted(events, key=lambda e: e["start"]),
        "min_relative_sigma": [float(x) for x in sigma.min(axis=0)] if sigma.size else [],
        "well_conditioned_error": well_conditioned_metrics(built, log, events),
    }
    state = log["safety"]
    safety_events, fallback_s = [], 0.0
    if state.size:
        mode = state[:, 0] > 0.5
        fallback_s = float(np.count_nonzero(mode) * h)
        ratio = np.abs(log["r"]) / effort
        for a, b in intervals_of(mode):
            safety_events.append(engagement_event(state[a]))
            if b + 1 < t.size:
                j = int(np.argmax(ratio[b + 1]))
                safety_events.append(
                    {
                        "t": float(t[b + 1]),
                        "kind": "release",
                        "joint": j + 1,
                        "value": float(log["r"][b + 1, j]),
                    }
                )
    out["safety"] = {"events": safety_events, "fallback_s": fallback_s}
    return out
