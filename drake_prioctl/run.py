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

from drake_prioctl.analysis.contact_metrics import contact_metrics
from drake_prioctl.analysis.metrics import compute_metrics, priority_residuals
from drake_prioctl.builder import BuiltScenario, build_scenario, start_command_lines
from drake_prioctl.check import refuse_unchecked
from drake_prioctl.errors import ConfigError, SimulationDiverged, caused_by_interrupt
from drake_prioctl.scenarios import Scenario, resolved


def one_line(error: BaseException, limit: int = 200) -> str:
    """The first line of an exception's message, shortened to `limit` characters."""
    text = str(error).strip().splitlines()
    line = text[0] if text else type(error).__name__
    line = line.split(". ")[0].rstrip(".")  # Drake's solver messages: the first sentence
    return line if len(line) <= limit else line[: limit - 1] + "…"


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
        # The contact estimate each tick; its candidate points at each estimator update in contact.
        self.estimator = built.systems.get("contact_estimator")
        self.candidates: list[tuple[float, np.ndarray]] = []
        if self.estimator is not None:
            self.rows["contact_estimate"] = []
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
        if self.estimator is not None:
            self._log_contact(root_context, t)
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

    def _log_contact(self, root_context, t: float) -> None:
        estimator = self.estimator
        ctx = estimator.GetMyContextFromRoot(root_context)
        estimate = estimator.GetOutputPort("contact_estimated").Eval(ctx)
        self.rows["contact_estimate"].append(np.copy(estimate))
        if estimate[0] > 0.5 and (not self.candidates or t - self.candidates[-1][0] >= 0.01):
            points = estimator.GetOutputPort("contact_candidates_estimated").Eval(ctx)
            self.candidates.append((t, np.copy(points)))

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
    unchecked: bool = False,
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
    The prioritized controller's scenario must first pass the pre-flight check
    (`drake_prioctl.check`, CheckFailed otherwise); `unchecked` skips it, for experiments.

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
    if not unchecked and s.controller == "prioritized":
        refuse_unchecked(s)  # unstable or unsafe loops are refused before anything is built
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
    if recorder.estimator is not None:
        metrics["contact_estimation"] = contact_metrics(built, log, recorder.candidates)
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
