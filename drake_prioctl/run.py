"""Simulate a scenario, log it, and measure it: metrics.json and log.npz."""

import copy
import json
import logging
import signal
import threading
import time
from collections.abc import Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from drake_prioctl.analysis.conditioning import well_conditioned_errors
from drake_prioctl.analysis.disturbance import model_disturbance, split_residual_error
from drake_prioctl.builder import BuiltScenario, build_scenario, start_command_lines
from drake_prioctl.controller.watchdog import REASONS
from drake_prioctl.errors import ConfigError, SimulationDiverged, caused_by_interrupt
from drake_prioctl.scenario_world import friction_arrays, per_joint
from drake_prioctl.scenarios import Scenario, resolved


def one_line(error: BaseException, limit: int = 200) -> str:
    """The first line of an exception's message, shortened to `limit` characters."""
    text = str(error).strip().splitlines()
    line = text[0] if text else type(error).__name__
    line = line.split(". ")[0].rstrip(".")  # Drake's solver messages: the first sentence
    return line if len(line) <= limit else line[: limit - 1] + "…"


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


class _Recorder:
    """The simulator monitor: logs every tick and stops on a non-finite value.

    It evaluates the controller's ports right after a step; the next tick's discrete update sees
    the same context, so these evaluations are the ones the update then reuses from the cache —
    logging adds almost nothing, and the time of the first evaluation is one controller tick.
    """

    def __init__(
        self, built: BuiltScenario, audit_every: int = 10, progress=None, duration: float = 0.0
    ):
        self.built = built
        self.progress = progress
        self.duration = duration
        self.wall0 = time.perf_counter()
        self.diagram = built.diagram
        self.plant = built.plant
        controller = built.controller
        self.levels = [f"level_{i + 1}_task_error" for i in range(len(controller.tasks))]
        self.audit_every = audit_every
        self.rows = {
            "t": [],
            "q": [],
            "v": [],
            "r": [],
            "tau_true": [],
            "tau": [],
            "tau_demand": [],
            "limiting": [],
            "sigma": [],
            "safety": [],
            "tau_applied": [],
        }
        # The run logs the F/T sensor when the controller reads it (a baseline reads none).
        reads_ft = controller.HasInputPort("ft_generalized_force_measured")
        self.sensor = built.station.sensor if reads_ft else None
        # The true first contact of the tool (plant's contact results), watched until it comes:
        # the F/T reading crosses a force task's threshold on noise or the tool's own m·a too.
        self.first_tool_contact: float | None = None
        self._tool_body = None
        if self.sensor is not None:
            self.rows["force"] = []
            self.rows["contact"] = []
            self._tool_body = self.sensor.tool_body.index()
            self._tool_geometries = set(
                self.plant.GetCollisionGeometriesForBody(self.sensor.tool_body)
            )
        if controller.HasOutputPort("external_torque_estimated_tared"):
            self.rows["r_tared"] = []
        self.errors = [[] for _ in self.levels]
        self.tick_s: list[float] = []
        self.eq13 = 0.0
        self.eq14 = 0.0
        self.count = 0
        self.diverged: str | None = None
        self.stop_requested = False  # set by the Ctrl-C handler of simulate()

    def _bind(self, root_context) -> None:
        """Look up the ports and subsystem contexts once: the simulator keeps one root context
        for the whole run, so these references stay valid (about 20 µs a tick saved)."""
        controller, station = self.built.controller, self.built.station
        controller_ctx = controller.GetMyContextFromRoot(root_context)
        station_ctx = station.GetMyContextFromRoot(root_context)

        def port(name):
            """The controller's exported output `name` (None if it has none), and its context."""
            if not controller.HasOutputPort(name):
                return None
            return controller.GetOutputPort(name), controller_ctx

        def measured(name):
            return station.GetOutputPort(name), station_ctx

        self._root = root_context
        # A baseline has no limiter, observer or hierarchy: its command is its demand.
        self._torque = port("torque_commanded")
        self._demand = port("torque_desired") or self._torque
        self._limiting = port("limiting_estimated")
        self._sigma = port("relative_sigma_estimated")
        self._events = port("singularity_events_estimated")
        self._safety = port("safety_state_estimated")
        self._residual = port("external_torque_estimated")
        self._truth = measured("external_torque_true")
        self._force = measured("ft_measured") if self.sensor is not None else None
        if self.sensor is not None:
            self._contact = measured("ft_generalized_force_sensed")
        self._errors = [port(name) for name in self.levels]
        self._snapshot = port("hierarchy")
        self._plant_ctx = self.plant.GetMyContextFromRoot(root_context)
        self._applied = measured("torque_measured")
        self._tared = port("external_torque_estimated_tared")
        self._push_source = station.pushes
        self._zeros = np.zeros(self.plant.num_velocities())
        self._contact_results = measured("contact_results")

    def _tool_touches(self) -> bool:
        """Whether any contact of the plant (hydroelastic or point) involves the tool."""
        results = self._contact_results[0].Eval(self._contact_results[1])
        for i in range(results.num_hydroelastic_contacts()):
            surface = results.hydroelastic_contact_info(i).contact_surface()
            if {surface.id_M(), surface.id_N()} & self._tool_geometries:
                return True
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            if self._tool_body in (info.bodyA_index(), info.bodyB_index()):
                return True
        return False

    def __call__(self, root_context):
        if root_context is not getattr(self, "_root", None):
            self._bind(root_context)
        t = root_context.get_time()
        t0 = time.perf_counter()
        tau = self._torque[0].Eval(self._torque[1])
        self.tick_s.append(time.perf_counter() - t0)
        x = self.plant.GetPositionsAndVelocities(self._plant_ctx)
        if not (np.all(np.isfinite(tau)) and np.all(np.isfinite(x))):
            self.diverged = "non-finite torque or state"
            return EventStatus.Failed(self.diagram, self.diverged)
        r = self._residual[0].Eval(self._residual[1]) if self._residual else self._zeros
        # Σ JᵀF is zero between pushes: skip the port (and its Jacobians) then.
        active = self._push_source.active(t)
        tau_true = self._truth[0].Eval(self._truth[1]) if active else self._zeros
        rows = self.rows
        n = len(x) // 2
        rows["t"].append(t)
        rows["q"].append(x[:n])  # GetPositionsAndVelocities returns a fresh array
        rows["v"].append(x[n:])
        rows["r"].append(np.copy(r))
        rows["tau_true"].append(np.copy(tau_true))
        rows["tau"].append(np.copy(tau))
        rows["tau_demand"].append(np.copy(self._demand[0].Eval(self._demand[1])))
        if self._limiting is not None:
            rows["limiting"].append(np.copy(self._limiting[0].Eval(self._limiting[1])))
        if self._safety is not None:
            rows["safety"].append(np.copy(self._safety[0].Eval(self._safety[1])))
        if self._sigma is not None:
            rows["sigma"].append(np.copy(self._sigma[0].Eval(self._sigma[1])))
        rows["tau_applied"].append(np.copy(self._applied[0].Eval(self._applied[1])))
        if self._force is not None:
            rows["force"].append(np.copy(self._force[0].Eval(self._force[1])))
            rows["contact"].append(np.copy(self._contact[0].Eval(self._contact[1])))
        if self._tared is not None:
            rows["r_tared"].append(np.copy(self._tared[0].Eval(self._tared[1])))
        if self._tool_body is not None and self.first_tool_contact is None and self._tool_touches():
            self.first_tool_contact = t
        for k, (error_port, ctx) in enumerate(self._errors):
            self.errors[k].append(np.copy(error_port.Eval(ctx)))
        if self.progress is not None and self.count % 100 == 0:
            self.progress(t, self.duration, time.perf_counter() - self.wall0)
        if self._snapshot is not None and self.count % self.audit_every == 0:
            snapshot = self._snapshot[0].Eval(self._snapshot[1])
            e13, e14 = priority_residuals(snapshot.hierarchy)
            self.eq13, self.eq14 = max(self.eq13, e13), max(self.eq14, e14)
        self.count += 1
        if self.stop_requested:  # Ctrl-C: this tick is logged, the simulation ends after it
            return EventStatus.ReachedTermination(self.diagram, "interrupted (Ctrl-C)")
        return EventStatus.Succeeded()

    def tool_contact(self) -> dict | None:
        """{"first_s": the tool's first true contact, or None}; None without a tool sensor."""
        return None if self._tool_body is None else {"first_s": self.first_tool_contact}

    def singularity_events(self) -> list[dict] | None:
        """The SingularityMonitor's events at the last context seen (None: no monitor, or no
        tick yet)."""
        if getattr(self, "_events", None) is None:
            return None
        return list(self._events[0].Eval(self._events[1]))

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.asarray(v) for k, v in self.rows.items()}
        for k, e in enumerate(self.errors):
            out[f"error_level_{k + 1}"] = np.asarray(e)
        return out


def _push_mask(built: BuiltScenario, t: np.ndarray) -> np.ndarray:
    source = built.station.pushes
    return np.array([bool(source.active(ti)) for ti in t], dtype=bool)


def pushes_start(built: BuiltScenario) -> float:
    """When the first push starts (the end of the run when there is none) [s]."""
    pushes = built.station.pushes.pushes
    return min((p.start for p in pushes), default=built.scenario.duration)


def _task_metrics(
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
    axes = "xyz" if task.kind == "orientation" else task.axes
    out = {
        "name": task.name,
        "level": level,
        "kind": task.kind,
        "units": units,
        "axes": axes,
        "dim": int(task.dim),
    }
    if task.kind == "orientation":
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
    if task.kind == "force":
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
    or None} when the run watched for it (None: it did not; see `_task_metrics`)."""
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
                _task_metrics(task, k + 1, e, t, during, pushes_start(built), tool_contact)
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


def prepare_output(out_dir: str | Path | None) -> Path | None:
    """Create `out_dir` and check it is writable — before any simulation."""
    if out_dir is None:
        return None
    path = Path(out_dir)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise ConfigError("--out", str(out_dir), f"a writable folder ({e.strerror})") from e
    return path


def simulate(
    scenario: Scenario,
    *,
    out_dir: str | Path | None = None,
    compensate: bool | None = None,
    duration: float | None = None,
    controller: str | None = None,
    figures: bool = True,
    replay: bool = True,
    live: bool = False,
    progress=None,
    overrides: Sequence[str] = (),
) -> tuple[dict, dict[str, np.ndarray]]:
    """Run `scenario`; return (metrics, log) and write metrics.json, log.npz and scenario.yaml
    (the resolved scenario as run) to `out_dir`.

    `compensate`, `duration` and `controller` override the scenario's observer.compensate,
    duration and controller. With
    `out_dir` and `figures`, the paper-style PNGs of figures.py are written there too; with
    `out_dir` and `replay`, the run is recorded in Meshcat and saved as replay.html. `live` runs
    at real time in the Meshcat page. Meshcat is started only for these, quietly, after the
    checks that need no diagram; with `live` its URL is printed once every check has passed.
    `progress`, if given, is called with (simulated time, duration, wall seconds) about ten
    times a simulated second.
    `overrides` (the `--set` assignments that made `scenario`) are recorded in metrics.json.

    On Ctrl-C the run ends after the step under way (a second Ctrl-C ends it at once); the
    outputs of the part simulated so far are written, with "interrupted": true in metrics.json,
    and KeyboardInterrupt is raised.
    """
    s = copy.deepcopy(scenario)
    if compensate is not None:
        s.observer.compensate = bool(compensate)
    if duration is not None:
        s.duration = float(duration)
    if controller is not None:
        s.controller = controller
    s = resolved(s)
    out = prepare_output(out_dir)
    record = out is not None and replay
    meshcat = _start_meshcat if (record or live) else None
    built = build_scenario(s, meshcat=meshcat)
    meshcat = built.meshcat
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    plant_ctx = built.plant.GetMyMutableContextFromRoot(context)
    built.plant.SetPositions(plant_ctx, s.q_initial)
    built.plant.SetVelocities(plant_ctx, np.zeros(built.plant.num_velocities()))
    recorder = _Recorder(built, progress=progress, duration=s.duration)
    simulator.set_monitor(recorder)
    if live:
        simulator.set_target_realtime_rate(1.0)
    if record:
        meshcat.StartRecording(frames_per_second=32.0)
    wall0 = time.perf_counter()
    interrupted = False
    failure = None
    try:
        # A diverging state overflows numpy inside the systems: the monitor and the except
        # below report it, in one line, instead of the warnings.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            with _ctrl_c_ends_after_the_step(recorder):
                if live:  # announced once every check has passed, with Ctrl-C handled
                    print(f"Meshcat: {meshcat.web_url()}", flush=True)
                simulator.Initialize()  # the sensing's first sample, which the command reads
                start_command_lines(built, context)
                simulator.AdvanceTo(s.duration)
        interrupted = recorder.stop_requested
    except (RuntimeError, ValueError, ArithmeticError, np.linalg.LinAlgError) as e:
        # Drake's solver failures (e.g. "The Hessian of the momentum cost ... is NaN") arrive as
        # RuntimeError; the monitor's own stop carries its reason.
        t_fail = simulator.get_context().get_time()
        failure = (t_fail, recorder.diverged or one_line(e), e)
    except (KeyboardInterrupt, SystemError) as e:
        # A second Ctrl-C, or one outside the main thread's handler; inside a compiled kernel
        # numba wraps it in a SystemError.
        if not caused_by_interrupt(e):
            raise
        interrupted = True
    wall = time.perf_counter() - wall0
    if record:
        meshcat.StopRecording()
        meshcat.PublishRecording()
        (out / "replay.html").write_text(meshcat.StaticHtml())
    log = recorder.arrays()
    if not log["t"].size:
        if interrupted:  # interrupted before the first tick: nothing to measure
            raise KeyboardInterrupt
        if failure is not None:
            raise SimulationDiverged(failure[0], failure[1], None, log) from failure[2]
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged log may hold huge values
        metrics = compute_metrics(
            built,
            log,
            wall,
            recorder.tick_s,
            (recorder.eq13, recorder.eq14),
            recorder.singularity_events(),
            recorder.tool_contact(),
        )
    metrics["interrupted"] = interrupted
    metrics["overrides"] = list(overrides)
    if failure is not None:
        metrics["diverged"] = {"t": failure[0], "reason": failure[1]}
    if out is not None:
        metrics["scenario_file"] = "scenario.yaml"
        (out / "scenario.yaml").write_text(yaml_dump_typed(s))
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        np.savez_compressed(out / "log.npz", **log)
        if figures and log["t"].size >= 2:
            from drake_prioctl.analysis.figures import write_figures

            write_figures(metrics, log, out)
    if interrupted:
        raise KeyboardInterrupt
    if failure is not None:
        raise SimulationDiverged(failure[0], failure[1], metrics, log) from failure[2]
    return metrics, log


@contextmanager
def _ctrl_c_ends_after_the_step(recorder: _Recorder):
    """While simulating, the first Ctrl-C asks the monitor to end the run after the current
    step, so that no KeyboardInterrupt is raised inside Drake or inside a compiled kernel
    (where numba turns it into a SystemError); a second Ctrl-C interrupts at once.

    The handler is installed only in the main thread (signal handlers cannot be set elsewhere:
    a run on a worker thread keeps Python's default), only over a handler Python can put back,
    which it restores after, and not where SIGINT is ignored.
    """
    current = (
        signal.getsignal(signal.SIGINT)
        if threading.current_thread() is threading.main_thread()
        else None
    )
    # None: another thread, or a handler set outside Python, which could not be put back;
    # SIG_IGN: the process ignores Ctrl-C, and so does the run.
    if current is None or current is signal.SIG_IGN:
        yield
        return

    def request_stop(signum, frame):
        recorder.stop_requested = True
        signal.signal(signal.SIGINT, signal.default_int_handler)

    previous = signal.signal(signal.SIGINT, request_stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _start_meshcat():
    """The process's Meshcat, cleared and aimed at the arm. Drake's "listening" message is
    silenced: the replay alone needs no page open, and a live run prints its URL once the
    scenario has passed every check."""
    from drake_prioctl.world.visualization import shared_meshcat

    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)
    try:
        meshcat = shared_meshcat()
    finally:
        drake_log.setLevel(level)
    meshcat.Delete()
    meshcat.DeleteRecording()
    # A view of the whole arm and its work space, from the front right, a little above.
    meshcat.SetCameraPose(camera_in_world=[0.75, -1.05, 0.75], target_in_world=[-0.1, 0.0, 0.4])
    return meshcat
