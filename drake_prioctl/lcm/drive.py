"""The PrioritizedController behind Drake's LCM iiwa protocol (`drake-prioctl drive`).

`DriveDiagram`: LcmSubscriberSystem(lcmt_iiwa_status) → IiwaStatusReceiver → the controller →
GravityRule (τ − g_model(q)) → IiwaCommandSender(kTorqueOnly) → LcmPublisherSystem, every
1 ms; with a force task, the F/T sensor from lcmt_force_torque. `DriveLoop` runs it one tick
per status: the robot's FRI cycle is the clock, so the drive runs in real time when the robot
does and never ahead of it. Each new status is latched into the diagram before the tick, so
the controller's updates and the command of the tick see that status, as they see the plant's
new state in the simulated diagram.

The watchdog: a status older than `max_status_age`, a non-finite q or v, or a step of q larger
than `max_step` between statuses stop the drive at once: it sends nothing more. Nor does it start
when the robot stands farther than `max_start_offset` from the scenario's q_initial, from which
the tasks' targets come. The robot then
re-applies the last command until it is 50 ms old and holds where it is with its joint PD
(drake-iiwa-driver; the station does the same).
"""

import copy
import time

import numpy as np
from drake import lcmt_force_torque, lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.manipulation import IiwaCommandSender, IiwaControlMode, IiwaStatusReceiver
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.lcm import LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import Multiplexer

from drake_prioctl.analysis.metrics import priority_residuals
from drake_prioctl.controller.diagram import PrioritizedController
from drake_prioctl.errors import ConfigError, PrioctlError
from drake_prioctl.lcm.protocol import PERIOD, START_GUARD, Channels, drain
from drake_prioctl.lcm.station import check_period
from drake_prioctl.lcm.systems import ForceTorqueReceiver, GravityRule, StatusLatch
from drake_prioctl.lcm.timing import GcWatch, Log, realtime_figures, rss_mb
from drake_prioctl.models import TOOL_TIP_FRAME
from drake_prioctl.scenarios import Scenario, resolved


class NoStatus(PrioctlError):
    """No status came: nothing was sent."""


def drive_scenario(scenario: Scenario) -> Scenario:
    """The resolved scenario as the drive's controller runs it (a copy): one tick of command
    delay, the LCM hop, so that the rate limit centres on the command it sent last."""
    s = copy.deepcopy(resolved(scenario))
    check_period(s)
    s.sensing.command_delay_ticks = 1
    s.sensing.command_jitter_ticks = 0
    return s


class DriveDiagram(Diagram):
    """The controller of a drive scenario between the status and command channels.

    Systems: "status_subscriber", "status_receiver", "controller" (PrioritizedController),
    "state_join", "gravity" (InverseDynamics of the controller's model, gravity
    compensation), "gravity_rule", "command_sender", "command_publisher"; with the F/T
    sensor "ft_subscriber" and "ft_receiver". Its outputs are the controller's, exported
    under the same names, with `torque_sent` (what goes out) and `position_measured`,
    `velocity_estimated`, `status_time` (the status it read).
    """

    def __init__(self, *, scenario: Scenario, lcm, channels: Channels):
        super().__init__()
        b = DiagramBuilder()
        controller = b.AddNamedSystem("controller", PrioritizedController(scenario=scenario))
        model = controller.model_plant
        n = model.num_velocities()
        sub = b.AddNamedSystem(
            "status_subscriber",
            LcmSubscriberSystem.Make(
                channels.status, lcmt_iiwa_status, lcm, use_cpp_serializer=True
            ),
        )
        receiver = b.AddNamedSystem("status_receiver", IiwaStatusReceiver(n))
        latch = b.AddNamedSystem("status_latch", StatusLatch(num_velocities=n))
        join = b.AddNamedSystem("state_join", Multiplexer([n, n]))
        gravity = b.AddNamedSystem(
            "gravity",
            InverseDynamics(model, InverseDynamics.InverseDynamicsMode.kGravityCompensation),
        )
        rule = b.AddNamedSystem("gravity_rule", GravityRule(num_velocities=n, time_step=PERIOD))
        sender = b.AddNamedSystem(
            "command_sender", IiwaCommandSender(n, IiwaControlMode.kTorqueOnly)
        )
        publisher = b.AddNamedSystem(
            "command_publisher",
            LcmPublisherSystem.Make(
                channels.command,
                lcmt_iiwa_command,
                lcm,
                publish_period=PERIOD,
                # Not at initialization: the first command goes out when the guard is over.
                publish_offset=PERIOD,
                use_cpp_serializer=True,
            ),
        )
        b.Connect(sub.get_output_port(), receiver.get_input_port())
        for name, source in zip(
            StatusLatch.NAMES,
            ("position_measured", "velocity_estimated", "torque_commanded", "time_measured"),
            strict=True,
        ):
            b.Connect(receiver.GetOutputPort(source), latch.GetInputPort(name))
        q, v = latch.GetOutputPort("position_measured"), latch.GetOutputPort("velocity_estimated")
        b.Connect(q, join.get_input_port(0))
        b.Connect(v, join.get_input_port(1))
        b.Connect(join.get_output_port(), gravity.get_input_port_estimated_state())
        b.Connect(controller.GetOutputPort("torque_commanded"), rule.GetInputPort("torque_desired"))
        b.Connect(
            gravity.get_output_port_generalized_force(), rule.GetInputPort("gravity_estimated")
        )
        b.Connect(latch.GetOutputPort("echo_measured"), rule.GetInputPort("echo_measured"))
        b.Connect(rule.GetOutputPort("torque_commanded"), sender.GetInputPort("torque"))
        # Each command carries the utime of the status it answers.
        b.Connect(latch.GetOutputPort("time_measured"), sender.GetInputPort("time"))
        b.Connect(sender.get_output_port(), publisher.get_input_port())
        inputs = {
            "position_measured": q,
            "velocity_estimated": v,
            "torque_applied": rule.GetOutputPort("torque_applied"),
        }
        self.ft_subscriber = None
        if controller.HasInputPort("ft_measured") or controller.HasInputPort(
            "ft_generalized_force_measured"
        ):
            ft_sub = b.AddNamedSystem(
                "ft_subscriber", LcmSubscriberSystem.Make(channels.ft, lcmt_force_torque, lcm)
            )
            ft = b.AddNamedSystem(
                "ft_receiver",
                ForceTorqueReceiver(
                    plant=model, tip_frame=TOOL_TIP_FRAME, message_type=lcmt_force_torque
                ),
            )
            b.Connect(ft_sub.get_output_port(), ft.GetInputPort("lcmt_force_torque"))
            b.Connect(q, ft.GetInputPort("position_measured"))
            inputs["ft_measured"] = ft.GetOutputPort("force_measured")
            inputs["ft_generalized_force_measured"] = ft.GetOutputPort(
                "contact_generalized_force_measured"
            )
            self.ft_subscriber = ft_sub
        for i in range(controller.num_input_ports()):
            name = controller.get_input_port(i).get_name()
            if name not in inputs:
                raise ConfigError("controller", name, "an input the LCM status provides")
            b.Connect(inputs[name], controller.get_input_port(i))
        for i in range(controller.num_output_ports()):
            port = controller.get_output_port(i)
            b.ExportOutput(port, port.get_name())
        b.ExportOutput(rule.GetOutputPort("torque_commanded"), "torque_sent")
        b.ExportOutput(rule.GetOutputPort("torque_applied"), "torque_applied")
        b.ExportOutput(q, "position_measured")
        b.ExportOutput(v, "velocity_estimated")
        b.ExportOutput(latch.GetOutputPort("time_measured"), "status_time")
        if self.ft_subscriber is not None:
            for name in ("ft_measured", "ft_generalized_force_measured"):
                b.ExportOutput(inputs[name], name)
        b.BuildInto(self)
        self.set_name("drive")
        self.controller = controller
        self.status_subscriber = sub
        self.status_latch = latch


#: Ticks between two audits of eqs 13–14: an audit costs tens of µs, more than a tick can spare,
#: so it is sampled (run.py samples every 10th tick of a simulation, which has no deadline).
AUDIT_EVERY = 250

#: The ports logged each tick under these names (those the controller has).
LOGGED = {
    "tau": "torque_commanded",
    "tau_demand": "torque_desired",
    "r": "external_torque_estimated",
    "limiting": "limiting_estimated",
    "safety": "safety_state_estimated",
    "sigma": "relative_sigma_estimated",
    "tau_sent": "torque_sent",
    "tau_applied": "torque_applied",
    "q": "position_measured",
    "v": "velocity_estimated",
}


class DriveLoop:
    """One drive: the first status, the start guard, then one controller tick per status.

    `poll(wait_s)` handles what came on LCM and says whether a new status is there, and
    `tick()` acts on it: the first starts the guard, the one `START_GUARD` after it starts the
    controller (its first command is published then), and each later one is a tick. The run
    ends (`done`) when the controller has answered `duration` of statuses after the first
    command, or `tripped` holds why the watchdog stopped it.
    """

    def __init__(
        self,
        scenario: Scenario,
        lcm,
        *,
        channels: Channels | None = None,
        max_status_age: float = 0.010,
        max_step: float = 0.02,
        max_start_offset: float = 0.05,
    ):
        if not (np.isfinite(max_status_age) and max_status_age > 0):
            raise ConfigError("--max-status-age-ms", max_status_age * 1e3, "a positive age")
        if not (np.isfinite(max_step) and max_step > 0):
            raise ConfigError("--max-step", max_step, "a positive joint step [rad]")
        self.scenario = drive_scenario(scenario)
        self.lcm = lcm
        self.channels = channels or Channels()
        self.max_status_age = float(max_status_age)
        self.max_step = float(max_step)
        self.max_start_offset = float(max_start_offset)
        self.diagram = DriveDiagram(scenario=self.scenario, lcm=lcm, channels=self.channels)
        self.controller = self.diagram.controller
        self.simulator = Simulator(self.diagram)
        self._root = self.simulator.get_mutable_context()
        d = self.diagram
        self._status_ctx = d.status_subscriber.GetMyMutableContextFromRoot(self._root)
        self._ft_ctx = (
            d.ft_subscriber.GetMyMutableContextFromRoot(self._root) if d.ft_subscriber else None
        )
        self._ports = {k: d.GetOutputPort(p) for k, p in LOGGED.items() if d.HasOutputPort(p)}
        levels = [f"level_{i + 1}_task_error" for i in range(len(self.controller.tasks))]
        self._ports.update(
            {f"error_level_{i + 1}": d.GetOutputPort(p) for i, p in enumerate(levels)}
        )
        if d.ft_subscriber is not None:
            self._ports["force"] = d.GetOutputPort("ft_measured")
            self._ports["contact"] = d.GetOutputPort("ft_generalized_force_measured")
        self._hierarchy = d.GetOutputPort("hierarchy") if d.HasOutputPort("hierarchy") else None
        self._events = (
            d.GetOutputPort("singularity_events_estimated")
            if d.HasOutputPort("singularity_events_estimated")
            else None
        )
        self.audit = (0.0, 0.0)  # the largest eq 13 and eq 14 residuals seen
        # The newest status as received, before the step latches it for the controller.
        receiver = d.GetSubsystemByName("status_receiver")
        receiver_ctx = receiver.GetMyContextFromRoot(self._root)
        self._incoming = [
            (receiver.GetOutputPort(name), receiver_ctx)
            for name in ("time_measured", "position_measured", "velocity_estimated")
        ]
        self.ticks = int(round(self.scenario.duration / PERIOD)) + 2  # tick 0 … N + 1
        columns = {k: p.size() for k, p in self._ports.items()}
        columns.update(t=1, utime=1, tick_s=1, age_s=1, to_command_s=1)
        self.log = Log(self.ticks, columns)
        self.statuses = 0  # received
        self.skipped = 0  # statuses that came while the drive was busy, replaced by newer ones
        self.first_utime: int | None = None
        self.start_utime = 0  # the status the first command answered
        self.periods_skipped = 0  # FRI cycles whose status the drive never used
        self.cycle = 0  # the robot's cycles since the first command, by the status time
        self.state = "waiting"  # → "guard" → "running" → "done" | "tripped"
        self.tripped: dict | None = None
        self.j = 0
        self._count = 0
        self._received = 0.0  # perf_counter of the newest status's arrival
        self._previous = 0.0
        self._q_last: np.ndarray | None = None
        self._cpu = 0.0
        self.gc = GcWatch()
        self.rss = (0.0, 0.0)

    # --- LCM --------------------------------------------------------------------------------

    def poll(self, wait_s: float = 0.0) -> bool:
        """Handle incoming messages until a new status has come (True) or `wait_s` has passed.
        While running, a wait beyond the status age trips the watchdog (False)."""
        start = time.perf_counter()
        while True:
            drain(self.lcm)  # behind, it takes the newest status, not the oldest waiting
            count = self.diagram.status_subscriber.WaitForMessage(-1)
            if count > self._count:
                self.skipped += count - self._count - 1 if self.state == "running" else 0
                self._count = count
                self._previous, self._received = self._received, time.perf_counter()
                self.statuses += 1
                return True
            now = time.perf_counter()
            if self.state in ("guard", "running") and now - self._received > self.max_status_age:
                self._trip("status_age", (now - self._received) * 1e3, "ms")
                return False
            if now - start >= wait_s:
                return False
            self.lcm.HandleSubscriptions(1)

    def _latch(self) -> None:
        """The newest status (and F/T) into the context: the next step reads them."""
        self.diagram.status_subscriber.ExecuteForcedEvents(self._status_ctx)
        if self._ft_ctx is not None:
            self.diagram.ft_subscriber.ExecuteForcedEvents(self._ft_ctx)

    # --- ticks ------------------------------------------------------------------------------

    def tick(self) -> None:
        """Act on the new status `poll` reported (nothing, once the run has ended)."""
        if self.state in ("done", "tripped"):
            return
        self._latch()
        stamp, q, v = (port.Eval(ctx) for port, ctx in self._incoming)
        utime = int(round(stamp[0] * 1e6))
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            self._trip("non_finite", float("nan"), "")
            return
        if self._q_last is not None:
            step = float(np.max(np.abs(q - self._q_last)))
            if step > self.max_step:
                self._trip("position_jump", step, "rad")
                return
        self._q_last = np.copy(q)
        if self.state == "waiting":
            self.first_utime = utime
            # The controller starts from this status while the guard runs out, and computes a
            # tick it does not keep: its initialization and its first tick (0.2 and 0.15 s here:
            # first calls, caches) would otherwise make the first commands that late.
            self.simulator.Initialize()
            self.diagram.EvalUniquePeriodicDiscreteUpdate(self._root)
            self.diagram.GetOutputPort("torque_sent").Eval(self._root)
            self.gc.start()  # the set-up is over: one collection (0.1 s), then set-up frozen
            self.state = "guard"
            return
        if self.state == "guard":
            # Strictly after the guard: the driver counts it from its first publish, which is
            # no later than the first status seen here.
            if (utime - self.first_utime) * 1e-6 <= START_GUARD:
                return
            # The tasks' targets and the null space's q_d come from q_initial: started
            # elsewhere, the first command would pull the arm there at once.
            off = float(np.max(np.abs(q - np.asarray(self.scenario.q_initial))))
            if off > self.max_start_offset:
                self._trip("start_pose", off, "rad")
                return
            self.rss = (rss_mb(), 0.0)
            self._cpu = time.process_time()
            self.state = "running"
            self.start_utime = utime
            self.j = 1
            self.simulator.AdvanceTo(PERIOD)  # the first command, answering this status
            self._record(utime, time.perf_counter())
            return
        # One controller tick per status, each one period of the controller's clock. A drive
        # slower than the robot answers only the newest status: the cycles between go
        # unanswered (`periods_skipped`) and its ticks are then farther apart than the period
        # its controller assumes. (Running the missed periods' updates to catch up made each
        # tick longer than the last: measured, five ticks in 11 s.) The run ends by the robot's
        # clock, the status time, so that the drive ends with the station.
        cycle = int(round((utime - self.start_utime) * 1e-6 / PERIOD))
        if cycle <= self.cycle:  # not newer than the status of the last tick
            return
        self.periods_skipped += cycle - self.cycle - 1
        self.cycle = cycle
        self.j += 1
        self.simulator.AdvanceTo(self.j * PERIOD)  # publishes the command of this status
        self._record(utime, time.perf_counter())
        if self.cycle >= self.ticks - 1:
            self._finish("done")

    def _record(self, utime: int, published: float) -> None:
        log = self.log
        for name, port in self._ports.items():
            log.put(name, port.Eval(self._root))
        log.put("t", (self.cycle - 1) * PERIOD)  # the station time of the status it answers
        log.put("utime", utime)
        log.put("to_command_s", published - self._received)
        # How old the status before this one had got when this one came: the robot's clock
        # need not be this machine's, so the age is measured between arrivals, here.
        age = self._received - self._previous if self.j > 0 else 0.0
        log.put("age_s", age)
        log.put("tick_s", time.perf_counter() - self._received)
        log.next()
        if self._hierarchy is not None and self.j % AUDIT_EVERY == 0:
            e13, e14 = priority_residuals(self._hierarchy.Eval(self._root).hierarchy)
            self.audit = (max(self.audit[0], e13), max(self.audit[1], e14))

    def singularity_events(self) -> list[dict] | None:
        """The SingularityMonitor's events so far (None: no monitor)."""
        return None if self._events is None else list(self._events.Eval(self._root))

    def _trip(self, reason: str, value: float, unit: str) -> None:
        t = (self.cycle - 1) * PERIOD if self.state == "running" else None
        self.tripped = {
            "reason": reason,
            "value": value,
            "unit": unit,
            "t": t,
            "during": self.state,
        }
        self._finish("tripped")

    def _finish(self, state: str) -> None:
        if self.state == "running":
            self.rss = (self.rss[0], rss_mb())
            self._cpu = time.process_time() - self._cpu
        if self.state in ("guard", "running"):
            self.gc.stop()
        self.state = state

    def trip_line(self) -> str:
        """The watchdog's one line."""
        w = self.tripped
        what = {
            "status_age": f"no status for {w['value']:.1f} ms (more than "
            f"{self.max_status_age * 1e3:g} ms)",
            "non_finite": "a non-finite position or velocity in the status",
            "position_jump": f"a joint moved {w['value']:.4f} rad between two statuses (more than "
            f"{self.max_step:g} rad)",
            "start_pose": f"the robot is {w['value']:.3f} rad from the scenario's q_initial (more "
            f"than {self.max_start_offset:g} rad): move it there or set q_initial",
        }[w["reason"]]
        if w["during"] != "running":
            return f"watchdog before the first command: {what}; nothing was sent"
        return (
            f"watchdog at t = {w['t']:.3f} s: {what}; the drive sent nothing more — the robot "
            "re-applies the last command until it is 50 ms old, then holds where it is with its "
            "joint PD"
        )

    def result(self) -> tuple[dict[str, np.ndarray], dict]:
        """(the log, the realtime figures)."""
        log = self.log.result()
        ticks = slice(1, None)  # tick 0 is the start, not a status answered in the loop
        figures = realtime_figures(
            log["tick_s"][ticks],
            log["age_s"][ticks],
            log["to_command_s"][ticks],
            PERIOD,
            self.rss,
            self.log.nbytes / 1e6,
            self.gc,
        )
        figures["log_mb_written"] = self.log.nbytes * self.log.count / self.log.rows / 1e6
        # The process's own CPU per tick: against tick_us it tells the loop's cost from the
        # machine's load (a tick waits while other processes run).
        ticks = max(self.log.count - 1, 1)
        figures["cpu_us_per_tick"] = self._cpu / ticks * 1e6 if self.state != "running" else 0.0
        figures["statuses_received"] = self.statuses
        figures["statuses_skipped"] = self.skipped
        figures["periods_skipped"] = self.periods_skipped
        return log, figures
