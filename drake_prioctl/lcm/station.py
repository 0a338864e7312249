"""The simulated robot behind Drake's LCM iiwa protocol, behaving as drake-iiwa-driver does in
torque-only mode (`drake-prioctl station`).

`LcmStation` is the `SimulatedRobot` Diagram with the driver in front of it: the command from
LCM (LcmSubscriberSystem → IiwaCommandReceiver), the gravity of the true plant added
(InverseDynamics), the expiry to a holding PD and the effort clip (TorqueOnlyDriver), and the
status back out (IiwaStatusSender → LcmPublisherSystem). `StationLoop` runs it one FRI cycle a
tick: it publishes the status of the arm as it is, then steps it under the newest command, so a
command answering one status acts from the next cycle on — one tick of delay, as FRI gives.
"""

import copy

import numpy as np
from drake import lcmt_force_torque, lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.manipulation import IiwaCommandReceiver, IiwaControlMode, IiwaStatusSender
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Diagram, DiagramBuilder, TriggerType
from pydrake.systems.lcm import LcmPublisherSystem, LcmSubscriberSystem

from drake_prioctl.errors import ConfigError, PrioctlError
from drake_prioctl.lcm.protocol import PERIOD, START_GUARD, VELOCITY_CUTOFF_HZ, Channels, drain
from drake_prioctl.lcm.systems import TorqueOnlyDriver
from drake_prioctl.lcm.timing import Log
from drake_prioctl.scenarios import Scenario, resolved
from drake_prioctl.world.station import SimulatedRobot


class StartGuardAbort(PrioctlError):
    """A command arrived within the driver's start guard: drake-iiwa-driver aborts."""


def check_period(s: Scenario) -> None:
    """The LCM path runs at the FRI period only."""
    if abs(s.time_step - PERIOD) > 1e-12:
        raise ConfigError(
            "time_step", s.time_step, "0.001 s: torque-only mode runs at the 1 ms FRI period"
        )
    if len(s.q_initial) != 7:
        raise ConfigError("robot", s.robot, "a 7-joint arm, as lcmt_iiwa_status carries")


def station_scenario(scenario: Scenario, velocity_cutoff_hz: float = VELOCITY_CUTOFF_HZ):
    """The resolved scenario as the station simulates it (a copy).

    The LCM hop is the command delay, so the scenario's own delay and jitter are dropped; the
    velocity is the driver's: the measured positions differentiated and low-passed at
    `velocity_cutoff_hz` (0: the simulator's true velocity).
    """
    s = copy.deepcopy(resolved(scenario))
    check_period(s)
    if not (np.isfinite(velocity_cutoff_hz) and velocity_cutoff_hz >= 0):
        raise ConfigError("--velocity-cutoff-hz", velocity_cutoff_hz, "a number >= 0 [Hz]")
    s.sensing.command_delay_ticks = 0
    s.sensing.command_jitter_ticks = 0
    if velocity_cutoff_hz > 0:
        s.sensing.velocity = "differentiated"
        s.sensing.velocity_cutoff_hz = float(velocity_cutoff_hz)
    return s


class LcmStation(Diagram):
    """The simulated robot of a station scenario behind the LCM iiwa channels.

    Systems: "robot" (SimulatedRobot), "command_subscriber", "command_receiver", "gravity"
    (InverseDynamics of the true plant, gravity compensation), "driver" (TorqueOnlyDriver),
    "status_sender", "status_publisher" (published when the loop forces it).

    .. pydrake_system::

        name: LcmStation
        input_ports:
        - status_time
        output_ports:
        - torque_echoed
        - driver_mode
    """

    def __init__(self, *, scenario: Scenario, lcm, channels: Channels):
        super().__init__()
        s = scenario
        b = DiagramBuilder()
        robot = b.AddNamedSystem("robot", SimulatedRobot(scenario=s))
        plant = robot.plant
        n = plant.num_velocities()
        sub = b.AddNamedSystem(
            "command_subscriber",
            LcmSubscriberSystem.Make(
                channels.command, lcmt_iiwa_command, lcm, use_cpp_serializer=True
            ),
        )
        receiver = b.AddNamedSystem(
            "command_receiver", IiwaCommandReceiver(n, IiwaControlMode.kTorqueOnly)
        )
        gravity = b.AddNamedSystem(
            "gravity",
            InverseDynamics(plant, InverseDynamics.InverseDynamicsMode.kGravityCompensation),
        )
        driver = b.AddNamedSystem("driver", TorqueOnlyDriver(effort=plant.GetEffortUpperLimits()))
        status = b.AddNamedSystem("status_sender", IiwaStatusSender(n))
        publisher = b.AddNamedSystem(
            "status_publisher",
            LcmPublisherSystem.Make(
                channels.status,
                lcmt_iiwa_status,
                lcm,
                use_cpp_serializer=True,
                publish_triggers={TriggerType.kForced},
            ),
        )
        q, v = robot.GetOutputPort("position_measured"), robot.GetOutputPort("velocity_estimated")
        b.Connect(sub.get_output_port(), receiver.GetInputPort("lcmt_iiwa_command"))
        b.Connect(q, receiver.GetInputPort("position_measured"))
        b.Connect(robot.GetOutputPort("state_true"), gravity.get_input_port_estimated_state())
        b.Connect(receiver.GetOutputPort("torque"), driver.GetInputPort("torque_received"))
        b.Connect(receiver.GetOutputPort("time"), driver.GetInputPort("command_time"))
        b.Connect(q, driver.GetInputPort("position_measured"))
        b.Connect(v, driver.GetInputPort("velocity_estimated"))
        b.Connect(
            gravity.get_output_port_generalized_force(), driver.GetInputPort("gravity_estimated")
        )
        b.Connect(
            driver.GetOutputPort("actuation_commanded"), robot.GetInputPort("torque_commanded")
        )
        # The driver loops the measured position back as the position command (kuka_driver.cc).
        b.Connect(q, status.GetInputPort("position_commanded"))
        b.Connect(q, status.GetInputPort("position_measured"))
        b.Connect(v, status.GetInputPort("velocity_estimated"))
        b.Connect(driver.GetOutputPort("torque_commanded"), status.GetInputPort("torque_commanded"))
        b.Connect(robot.GetOutputPort("torque_measured"), status.GetInputPort("torque_measured"))
        b.Connect(
            robot.GetOutputPort("external_torque_true"), status.GetInputPort("torque_external")
        )
        b.ExportInput(status.GetInputPort("time_measured"), "status_time")
        b.Connect(status.get_output_port(), publisher.get_input_port())
        b.ExportOutput(driver.GetOutputPort("torque_commanded"), "torque_echoed")
        b.ExportOutput(driver.GetOutputPort("mode_estimated"), "driver_mode")
        b.BuildInto(self)
        self.set_name("lcm_station")
        self.robot, self.plant = robot, plant
        self.subscriber, self.publisher, self.driver = sub, publisher, driver


#: What the station records per status it sends (the ground truth, for its report).
STATION_COLUMNS = {"t": 1, "utime": 1, "q": 7, "v": 7, "tau_true": 7, "tau": 7, "echo": 7}


class StationLoop:
    """One station run: a status per tick, the arm stepped under the newest command.

    Before the first command the arm is held where it starts and not simulated (the pre-roll,
    as a robot waits for its controller); the scenario's clock — pushes, duration — starts at
    the first command. A command within `START_GUARD` of the first status aborts, as the driver
    does. `tick(utime)` does one cycle with `utime` [µs] as the status time; the caller paces it
    (wall clock, or in step with a drive).
    """

    def __init__(self, scenario: Scenario, lcm, *, channels=None, velocity_cutoff_hz=40.0):
        self.scenario = station_scenario(scenario, velocity_cutoff_hz)
        self.lcm = lcm
        self.channels = channels or Channels()
        self.station = LcmStation(scenario=self.scenario, lcm=lcm, channels=self.channels)
        self.simulator = Simulator(self.station)
        root = self.simulator.get_mutable_context()
        plant = self.station.plant
        plant_ctx = plant.GetMyMutableContextFromRoot(root)
        plant.SetPositions(plant_ctx, self.scenario.q_initial)
        plant.SetVelocities(plant_ctx, np.zeros(plant.num_velocities()))
        self.simulator.Initialize()
        self._root = root
        self._robot = self.station.robot
        self._robot_ctx = self._robot.GetMyContextFromRoot(root)
        self._sub_ctx = self.station.subscriber.GetMyMutableContextFromRoot(root)
        self._pub_ctx = self.station.publisher.GetMyContextFromRoot(root)
        self._time_port = self.station.GetInputPort("status_time")
        self._sensor = self._robot.sensor
        self._sensor_ctx = self._sensor.GetMyContextFromRoot(root) if self._sensor else None
        self._ft = lcmt_force_torque()
        self.steps = int(round(self.scenario.duration / PERIOD))
        columns = dict(STATION_COLUMNS)
        if self._sensor is not None:
            columns.update(force=3, contact=7, wrench=6)
        self.log = Log(self.steps + 1, columns)
        self.k = 0  # steps taken since the first command
        self.commands = 0  # commands received
        self.statuses = 0
        self.first_status_utime: int | None = None
        self.started = False
        self.done = False
        self.mode_changes: list[dict] = []
        self._mode = 0.0
        self.overruns = 0  # ticks the real-time loop started late (set by the runner)
        self.first_tool_contact: float | None = None
        self._tool_geometries = (
            set(self.station.plant.GetCollisionGeometriesForBody(self._sensor.tool_body))
            if self._sensor
            else set()
        )

    def command_count(self) -> int:
        return self.station.subscriber.WaitForMessage(-1)

    def tick(self, utime: int) -> None:
        """One cycle: handle the commands that came, send the status of the arm as it is, then
        step it one period under the newest command (once started)."""
        drain(self.lcm)
        count = self.command_count()
        fresh = count > self.commands
        self.commands = count
        if self.first_status_utime is None:
            self.first_status_utime = utime
        elif fresh and not self.started:
            after = (utime - self.first_status_utime) * 1e-6
            if after < START_GUARD:
                raise StartGuardAbort(
                    f"a command arrived {after * 1e3:.0f} ms after the first status, within "
                    f"the driver's {START_GUARD * 1e3:.0f} ms start guard: drake-iiwa-driver "
                    "aborts (is a controller of an earlier run still sending?)"
                )
            self.started = True
        self._time_port.FixValue(self._root, [utime * 1e-6])
        self._publish(utime)
        self.statuses += 1
        if not self.started:
            return
        self._record(utime)
        if self.k >= self.steps:
            self.done = True
            return
        if fresh:  # the newest command into the context: the step below applies it
            self.station.subscriber.ExecuteForcedEvents(self._sub_ctx)
        self.simulator.AdvanceTo((self.k + 1) * PERIOD)
        self.k += 1
        mode = float(self.station.GetOutputPort("driver_mode").Eval(self._root)[0])
        if mode != self._mode:
            self.mode_changes.append({"t": self.k * PERIOD, "mode": _MODES[mode]})
            self._mode = mode

    def wait_for_command(self, timeout_s: float) -> bool:
        """Lockstep: block until a command newer than the last handled arrives (True), or
        `timeout_s` passes (False)."""
        deadline = _now() + timeout_s
        while self.command_count() <= self.commands:
            left = deadline - _now()
            if left <= 0:
                return False
            self.lcm.HandleSubscriptions(max(1, min(int(left * 1e3), 10)))
        return True

    def _publish(self, utime: int) -> None:
        # The F/T first: a drive that has the status has the wrench of the same tick.
        if self._sensor is not None:
            w = self._sensor.GetOutputPort("wrench_measured").Eval(self._sensor_ctx)
            ft = self._ft
            ft.timestamp = utime
            ft.tx, ft.ty, ft.tz, ft.fx, ft.fy, ft.fz = (float(x) for x in w)
            self.lcm.Publish(self.channels.ft, ft.encode())
        self.station.publisher.ForcedPublish(self._pub_ctx)

    def _record(self, utime: int) -> None:
        log, robot, ctx = self.log, self._robot, self._robot_ctx
        x = robot.GetOutputPort("state_true").Eval(ctx)
        t = self.k * PERIOD
        log.put("t", t)
        log.put("utime", utime)
        log.put("q", x[:7])
        log.put("v", x[7:])
        if robot.pushes.active(t):  # Σ JᵀF is zero between pushes: skip its Jacobians
            log.put("tau_true", robot.GetOutputPort("external_torque_true").Eval(ctx))
        log.put("tau", robot.GetOutputPort("torque_measured").Eval(ctx))
        log.put("echo", self.station.GetOutputPort("torque_echoed").Eval(self._root))
        if self._sensor is not None:
            log.put("force", robot.GetOutputPort("ft_measured").Eval(ctx))
            log.put("contact", robot.GetOutputPort("ft_generalized_force_sensed").Eval(ctx))
            log.put("wrench", self._sensor.GetOutputPort("wrench_measured").Eval(self._sensor_ctx))
            if self.first_tool_contact is None and self._tool_touches():
                self.first_tool_contact = t
        log.next()

    def _tool_touches(self) -> bool:
        """Whether a hydroelastic or point contact of the plant involves the tool."""
        results = self._robot.GetOutputPort("contact_results").Eval(self._robot_ctx)
        for i in range(results.num_hydroelastic_contacts()):
            surface = results.hydroelastic_contact_info(i).contact_surface()
            if {surface.id_M(), surface.id_N()} & self._tool_geometries:
                return True
        tool = self._sensor.tool_body.index()
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            if tool in (info.bodyA_index(), info.bodyB_index()):
                return True
        return False

    def tool_contact(self) -> dict | None:
        """{"first_s": the tool's first true contact or None}; None without a tool."""
        return None if self._sensor is None else {"first_s": self.first_tool_contact}


_MODES = {0.0: "waiting", 1.0: "commanded", 2.0: "holding"}


def _now() -> float:
    import time

    return time.monotonic()
