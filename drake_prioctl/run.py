"""Simulate a scenario, log it, and measure it: metrics.json and log.npz."""

import copy
import json
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from drake_prioctl.builder import BuiltScenario, build_scenario
from drake_prioctl.disturbance import model_disturbance, split_residual_error
from drake_prioctl.errors import ConfigError, PrioctlError
from drake_prioctl.robot_errors import per_joint
from drake_prioctl.scenarios import Scenario, resolved


class SimulationDiverged(PrioctlError):
    """A non-finite torque or state appeared: the run stopped there."""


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
        sys = built.systems
        self.diagram = built.diagram
        self.plant = built.plant
        self.levels = [sys[k] for k in sorted(sys) if k.startswith("level_")]
        self.audit_every = audit_every
        self.rows = {
            "t": [],
            "q": [],
            "v": [],
            "r": [],
            "tau_true": [],
            "tau": [],
            "tau_applied": [],
        }
        self.sensor = sys.get("ft_sensor")
        if self.sensor is not None:
            self.rows["force"] = []
            self.rows["contact"] = []
        if "residual_tare" in sys:
            self.rows["r_tared"] = []
        self.errors = [[] for _ in self.levels]
        self.tick_s: list[float] = []
        self.eq13 = 0.0
        self.eq14 = 0.0
        self.count = 0
        self.diverged: str | None = None

    def _bind(self, root_context) -> None:
        """Look up the ports and subsystem contexts once: the simulator keeps one root context
        for the whole run, so these references stay valid (about 20 µs a tick saved)."""
        sys = self.built.systems

        def port(system, name=None):
            p = system.get_output_port() if name is None else system.GetOutputPort(name)
            return p, system.GetMyContextFromRoot(root_context)

        self._root = root_context
        self._torque = port(sys["torque_sum"])
        self._residual = port(sys["observer"])
        self._truth = port(sys["pushes"], "external_generalized_force")
        self._force = port(self.sensor, "force_measured") if self.sensor is not None else None
        if self.sensor is not None:
            self._contact = port(self.sensor, "contact_generalized_force_measured")
        self._errors = [port(level, "task_error") for level in self.levels]
        self._snapshot = port(sys["hierarchy"], "hierarchy")
        self._plant_ctx = self.plant.GetMyContextFromRoot(root_context)
        self._applied = (self.plant.get_net_actuation_output_port(), self._plant_ctx)
        self._tared = port(sys["residual_tare"]) if "residual_tare" in sys else None
        self._push_source = sys["pushes"]
        self._zeros = np.zeros(self.plant.num_velocities())

    def __call__(self, root_context):
        if root_context is not getattr(self, "_root", None):
            self._bind(root_context)
        t = root_context.get_time()
        t0 = time.perf_counter()
        tau = self._torque[0].Eval(self._torque[1])
        self.tick_s.append(time.perf_counter() - t0)
        x = self.plant.GetPositionsAndVelocities(self._plant_ctx)
        if not (np.all(np.isfinite(tau)) and np.all(np.isfinite(x))):
            self.diverged = f"non-finite torque or state at t = {t:.3f} s"
            return EventStatus.Failed(self.diagram, self.diverged)
        r = self._residual[0].Eval(self._residual[1])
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
        rows["tau_applied"].append(np.copy(self._applied[0].Eval(self._applied[1])))
        if self._force is not None:
            rows["force"].append(np.copy(self._force[0].Eval(self._force[1])))
            rows["contact"].append(np.copy(self._contact[0].Eval(self._contact[1])))
        if self._tared is not None:
            rows["r_tared"].append(np.copy(self._tared[0].Eval(self._tared[1])))
        for k, (error_port, ctx) in enumerate(self._errors):
            self.errors[k].append(np.copy(error_port.Eval(ctx)))
        if self.progress is not None and self.count % 100 == 0:
            self.progress(t, self.duration, time.perf_counter() - self.wall0)
        if self.count % self.audit_every == 0:
            snapshot = self._snapshot[0].Eval(self._snapshot[1])
            e13, e14 = priority_residuals(snapshot.hierarchy)
            self.eq13, self.eq14 = max(self.eq13, e13), max(self.eq14, e14)
        self.count += 1
        return EventStatus.Succeeded()

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.asarray(v) for k, v in self.rows.items()}
        for k, e in enumerate(self.errors):
            out[f"error_level_{k + 1}"] = np.asarray(e)
        return out


def _push_mask(built: BuiltScenario, t: np.ndarray) -> np.ndarray:
    source = built.systems["pushes"]
    return np.array([bool(source.active(ti)) for ti in t], dtype=bool)


def pushes_start(built: BuiltScenario) -> float:
    """When the first push starts (the end of the run when there is none) [s]."""
    pushes = built.systems["pushes"].pushes
    return min((p.start for p in pushes), default=built.scenario.duration)


def _task_metrics(
    task, level: int, e: np.ndarray, t: np.ndarray, during: np.ndarray, first_push: float
) -> dict:
    """Per-task metrics: error norms, plus contact timing for force and η for orientation."""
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
    out["peak_error"] = float(norm.max())
    out["peak_error_during_pushes"] = float(norm[during].max()) if during.any() else 0.0
    out["rms_error"] = float(np.sqrt(np.mean(norm**2)))
    if task.kind == "force":
        f_d = np.linalg.norm(task.target[task.rows])
        measured = np.linalg.norm(task.target[task.rows] - e, axis=1)  # |f_f| on the axes
        touching = (measured > task.contact_threshold) & (t > 0.0)
        first = float(t[np.argmax(touching)]) if touching.any() else None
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
    spans = sorted((p.start, p.end) for p in built.systems["pushes"].pushes)
    merged: list[list[float]] = []
    for start, end in spans:
        if merged and start <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], end)
        else:
            merged.append([start, end])
    return [{"label": chr(ord("A") + i), "start": a, "end": b} for i, (a, b) in enumerate(merged)]


def stick_band(s: Scenario) -> float:
    """max_i τ_s,i / K_i [rad]: how far from q_d the joint friction can hold a joint at rest
    against the null-space stiffness (0 without friction)."""
    f = s.robot_errors.friction
    n = len(s.q_initial)
    coulomb = per_joint("robot_errors.friction.coulomb", f.coulomb, n, 0.0)
    static = per_joint("robot_errors.friction.static", f.static or list(coulomb), n, 0.0)
    stiffness = per_joint("nullspace.stiffness", s.nullspace.stiffness, n, 1.0, 1e-12)
    return float(np.max(np.maximum(static, coulomb) / stiffness))


def compute_metrics(
    built: BuiltScenario,
    log: dict[str, np.ndarray],
    wall_s: float,
    tick_s: list[float],
    audit: tuple[float, float],
) -> dict:
    """The metrics of a run (see README): tasks, observer, null space, priority audit, speed."""
    s = built.scenario
    t = log["t"]
    during = _push_mask(built, t)
    metrics: dict = {
        "scenario": s.name,
        "robot": s.robot,
        "observer": bool(s.observer.compensate),
        "observer_gain": s.observer.gain,
        "observer_discretisation": s.observer.discretisation,
        "duration_s": float(t[-1]) if t.size else 0.0,
        "wall_s": wall_s,
        "real_time_factor": (float(t[-1]) / wall_s) if wall_s > 0 and t.size else 0.0,
        "controller_tick_us_median": float(np.median(tick_s) * 1e6) if tick_s else 0.0,
        "tasks": [],
    }
    for k, level in enumerate(built.systems[f"level_{i + 1}"] for i in range(len(s.levels))):
        err = log[f"error_level_{k + 1}"]
        start = 0
        for task in level.tasks:
            e = err[:, start : start + task.dim]
            start += task.dim
            metrics["tasks"].append(_task_metrics(task, k + 1, e, t, during, pushes_start(built)))
    metrics["intervals"] = push_intervals(built)
    firsts = [
        t["time_to_first_contact_s"]
        for t in metrics["tasks"]
        if t["kind"] == "force" and t["time_to_first_contact_s"] is not None
    ]
    if firsts:  # interval "I" of Fig 5: the approach to the surface
        metrics["intervals"].insert(0, {"label": "I", "start": 0.0, "end": min(firsts)})
    est = np.linalg.norm(log["r"] - log["tau_true"], axis=1)
    metrics["observer_estimate"] = {
        "units": "Nm",
        "peak_error": float(est.max()),
        "rms_error": float(np.sqrt(np.mean(est**2))),
        "peak_true": float(np.linalg.norm(log["tau_true"], axis=1).max()),
    }
    if t.size:
        contact = log.get("contact", np.zeros_like(log["v"]))
        d = model_disturbance(
            built.systems["model_plant"],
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
    q_d = np.asarray(s.nullspace.q_desired)
    dq = np.abs(log["q"] - q_d).max(axis=1)
    per_push = []
    pushes = built.systems["pushes"].pushes
    starts = sorted({p.start for p in pushes})
    for i, p in enumerate(pushes):
        window = (t >= p.start) & (t <= p.end)
        later = [st for st in starts if st >= p.end]
        after_t = later[0] if later else t[-1]
        idx = int(np.searchsorted(t, after_t) - 1)
        per_push.append(
            {
                "push": i,
                "body": p.body,
                "peak_deflection_rad": float(dq[window].max()) if window.any() else 0.0,
                "time_after_s": float(t[idx]),
                "deflection_after_rad": float(dq[idx]),
            }
        )
    metrics["nullspace"] = {
        "units": "rad",
        "peak_joint_deflection": float(dq.max()),
        "final_joint_error": float(dq[-1]),
        "per_push": per_push,
        "stick_band": stick_band(s),
    }
    metrics["priority_audit"] = {"eq13_max_residual": audit[0], "eq14_max_residual": audit[1]}
    return metrics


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
    figures: bool = True,
    replay: bool = True,
    live: bool = False,
    progress=None,
) -> tuple[dict, dict[str, np.ndarray]]:
    """Run `scenario`; return (metrics, log) and write metrics.json and log.npz to `out_dir`.

    `compensate` and `duration` override the scenario's observer.compensate and duration. With
    `out_dir` and `figures`, the paper-style PNGs of figures.py are written there too; with
    `out_dir` and `replay`, the run is recorded in Meshcat and saved as replay.html. `live` runs
    at real time in the Meshcat page (its URL is printed). `progress`, if given, is called with
    (simulated time, duration, wall seconds) about ten times a simulated second.
    """
    s = copy.deepcopy(scenario)
    if compensate is not None:
        s.observer.compensate = bool(compensate)
    if duration is not None:
        s.duration = float(duration)
    s = resolved(s)
    out = prepare_output(out_dir)
    meshcat = None
    if (out is not None and replay) or live:
        from drake_prioctl.visualization import shared_meshcat

        meshcat = shared_meshcat()
        meshcat.Delete()
        meshcat.DeleteRecording()
        # A view of the whole arm and its work space, from the front right, a little above.
        meshcat.SetCameraPose(camera_in_world=[0.75, -1.05, 0.75], target_in_world=[-0.1, 0.0, 0.4])
        if live:
            print(f"Meshcat: {meshcat.web_url()}")
    built = build_scenario(s, meshcat=meshcat)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    plant_ctx = built.plant.GetMyMutableContextFromRoot(context)
    built.plant.SetPositions(plant_ctx, s.q_initial)
    built.plant.SetVelocities(plant_ctx, np.zeros(built.plant.num_velocities()))
    recorder = _Recorder(built, progress=progress, duration=s.duration)
    simulator.set_monitor(recorder)
    if live:
        simulator.set_target_realtime_rate(1.0)
    if meshcat is not None and out is not None and replay:
        meshcat.StartRecording(frames_per_second=32.0)
    simulator.Initialize()
    wall0 = time.perf_counter()
    try:
        simulator.AdvanceTo(s.duration)
    except RuntimeError as e:
        if recorder.diverged:
            raise SimulationDiverged(recorder.diverged) from e
        raise
    wall = time.perf_counter() - wall0
    if meshcat is not None and out is not None and replay:
        meshcat.StopRecording()
        meshcat.PublishRecording()
        (out / "replay.html").write_text(meshcat.StaticHtml())
    log = recorder.arrays()
    metrics = compute_metrics(built, log, wall, recorder.tick_s, (recorder.eq13, recorder.eq14))
    if out is not None:
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        np.savez_compressed(out / "log.npz", **log)
        if figures:
            from drake_prioctl.figures import write_figures

            write_figures(metrics, log, out)
    return metrics, log
