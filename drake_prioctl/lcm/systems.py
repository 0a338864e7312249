"""The LeafSystems of the LCM path that Drake does not have: the robot side's torque-only driver,
the controller side's gravity rule, and the F/T message read into the controller's inputs.

Everything else on that path is Drake's own: LcmSubscriberSystem, LcmPublisherSystem,
IiwaStatusReceiver/Sender, IiwaCommandReceiver/Sender, InverseDynamics for g(q).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import Context, LeafSystem

from drake_prioctl.lcm.protocol import COMMAND_EXPIRE, hold_torque, torque_applied, torque_to_send

# TorqueOnlyDriver's state: [command utime seen last (s), when it arrived (s), mode, q_hold (n)].
WAITING, ACTIVE, HOLDING = 0.0, 1.0, 2.0


class TorqueOnlyDriver(LeafSystem):
    """drake-iiwa-driver in torque-only mode, between the LCM command and the simulated motors.

    Each tick it applies the newest command torque plus the robot's own gravity compensation
    (`gravity_estimated`, g(q) of the true plant), clipped to the effort limits. Until the
    first command, and whenever the newest one arrived more than `expire` ago, it holds the arm
    with the driver's joint PD instead: at the position where the command expired (before the
    first command: where it started), and it resumes as soon as a fresh command arrives, as the
    driver does. Time is the station's simulated time, one FRI cycle per tick.

    A command is new when its utime (`command_time`, IiwaCommandReceiver's `time` output: 0
    before any) differs from the last one seen; the drive stamps each command with the utime of
    the status it answers, so every command differs.

    .. pydrake_system::

        name: TorqueOnlyDriver
        input_ports:
        - torque_received
        - command_time
        - position_measured
        - velocity_estimated
        - gravity_estimated
        output_ports:
        - torque_commanded
        - actuation_commanded
        - mode_estimated

    `torque_commanded` is what the driver took as the command (the received torque or its PD):
    what the status echoes; `actuation_commanded` what reaches the motors; `mode_estimated` is
    0 waiting for the first command, 1 commanded, 2 holding after an expiry.
    """

    def __init__(self, *, effort: np.ndarray, expire: float = COMMAND_EXPIRE):
        super().__init__()
        n = len(effort)
        self._n = n
        self._effort = np.asarray(effort, dtype=float)
        self._expire = float(expire)
        self._torque = self.DeclareVectorInputPort("torque_received", n)
        self._time = self.DeclareVectorInputPort("command_time", 1)
        self._q = self.DeclareVectorInputPort("position_measured", n)
        self._v = self.DeclareVectorInputPort("velocity_estimated", n)
        self._gravity = self.DeclareVectorInputPort("gravity_estimated", n)
        self._state = self.DeclareDiscreteState(3 + n)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        # Per step, not periodic: the station's simulator steps once a tick and the bookkeeping
        # must see each command once.
        self.DeclarePerStepDiscreteUpdateEvent(self._update)
        self.DeclareVectorOutputPort("torque_commanded", n, self._calc_command)
        self.DeclareVectorOutputPort("actuation_commanded", n, self._calc_actuation)
        self.DeclareVectorOutputPort("mode_estimated", 1, self._calc_mode)

    def _decide(self, context: Context) -> tuple[float, float, float, np.ndarray]:
        """(utime seen, its arrival, mode, q_hold) at this context."""
        x = context.get_discrete_state(self._state).get_value()
        seen, arrival, mode, q_hold = x[0], x[1], x[2], x[3:]
        t = context.get_time()
        stamp = float(self._time.Eval(context)[0])
        if stamp > 0.0 and stamp != seen:
            seen, arrival = stamp, t
        if seen > 0.0 and t - arrival <= self._expire + 1e-9:
            return seen, arrival, ACTIVE, q_hold
        if mode == ACTIVE:  # it expires now: hold where the arm is
            return seen, arrival, HOLDING, self._q.Eval(context)
        if np.isnan(q_hold[0]):  # not stepped yet: hold where it starts
            q_hold = self._q.Eval(context)
        return seen, arrival, mode, q_hold

    def _command(self, context: Context) -> np.ndarray:
        _, _, mode, q_hold = self._decide(context)
        if mode == ACTIVE:
            return self._torque.Eval(context)
        return hold_torque(self._q.Eval(context), self._v.Eval(context), q_hold)

    def _calc_command(self, context: Context, output) -> None:
        output.SetFromVector(self._command(context))

    def _calc_actuation(self, context: Context, output) -> None:
        total = self._command(context) + self._gravity.Eval(context)
        output.SetFromVector(np.clip(total, -self._effort, self._effort))

    def _calc_mode(self, context: Context, output) -> None:
        output.SetFromVector([self._decide(context)[2]])

    def _initialize(self, context: Context, discrete_state) -> None:
        # The hold position is taken at the first step: at initialization the measured position
        # may not hold its first sample yet (the sensing initializes at the same time).
        x = np.concatenate([[0.0, -np.inf, WAITING], np.full(self._n, np.nan)])
        discrete_state.set_value(self._state, x)

    def _update(self, context: Context, discrete_state) -> None:
        seen, arrival, mode, q_hold = self._decide(context)
        discrete_state.set_value(self._state, np.concatenate([[seen, arrival, mode], q_hold]))


class StatusLatch(LeafSystem):
    """The newest status held for a whole tick: sampled at the start of each step (a per-step
    unrestricted update, before the controller's updates), and every output reads the held
    values alone.

    IiwaStatusReceiver's outputs depend on the context's time too, so between the controller's
    updates and the command (one period later in the simulator's step) the controller's whole
    tick would be computed a second time (measured: arm dynamics twice a tick); behind the
    latch it is computed once, as in the simulated diagram.

    .. pydrake_system::

        name: StatusLatch
        input_ports:
        - position_measured
        - velocity_estimated
        - echo_measured
        - time_measured
        output_ports:
        - position_measured
        - velocity_estimated
        - echo_measured
        - time_measured
    """

    NAMES = ("position_measured", "velocity_estimated", "echo_measured", "time_measured")

    def __init__(self, *, num_velocities: int):
        super().__init__()
        n = int(num_velocities)
        sizes = (n, n, n, 1)
        self._inputs = [
            self.DeclareVectorInputPort(k, m) for k, m in zip(self.NAMES, sizes, strict=True)
        ]
        self._held = self.DeclareDiscreteState(3 * n + 1)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._sample)
        self.DeclarePerStepUnrestrictedUpdateEvent(self._sample)
        start = np.cumsum((0,) + sizes)
        ticket = {self.discrete_state_ticket(self._held)}
        for k, name in enumerate(self.NAMES):
            a, b = int(start[k]), int(start[k + 1])
            self.DeclareVectorOutputPort(
                name,
                b - a,
                lambda c, o, a=a, b=b: o.SetFromVector(
                    c.get_discrete_state(self._held).value()[a:b]
                ),
                ticket,
            )

    def _sample(self, context: Context, state) -> None:
        values = np.concatenate([p.Eval(context) for p in self._inputs])
        state.get_mutable_discrete_state(self._held).SetFromVector(values)


class GravityRule(LeafSystem):
    """Gravity counted once, on the controller's side of a torque-only robot.

    `torque_commanded` = τ − g_model(q): the robot adds its own g(q). `torque_applied` = the
    status's echoed command + g_model of the step's start (the previous status's q, held in
    the state): the torque the observer integrates (protocol.py).

    .. pydrake_system::

        name: GravityRule
        input_ports:
        - torque_desired
        - gravity_estimated
        - echo_measured
        output_ports:
        - torque_commanded
        - torque_applied
    """

    def __init__(self, *, num_velocities: int, time_step: float):
        super().__init__()
        n = int(num_velocities)
        self._tau = self.DeclareVectorInputPort("torque_desired", n)
        self._gravity = self.DeclareVectorInputPort("gravity_estimated", n)
        self._echo = self.DeclareVectorInputPort("echo_measured", n)
        self._before = self.DeclareDiscreteState(n)  # g_model at the previous status
        self.DeclareInitializationDiscreteUpdateEvent(self._hold)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._hold)
        self.DeclareVectorOutputPort(
            "torque_commanded",
            n,
            lambda c, o: o.SetFromVector(torque_to_send(self._tau.Eval(c), self._gravity.Eval(c))),
            {self.input_port_ticket(p.get_index()) for p in (self._tau, self._gravity)},
        )
        self.DeclareVectorOutputPort(
            "torque_applied",
            n,
            lambda c, o: o.SetFromVector(
                torque_applied(self._echo.Eval(c), c.get_discrete_state(self._before).value())
            ),
            {
                self.input_port_ticket(self._echo.get_index()),
                self.discrete_state_ticket(self._before),
            },
        )

    def _hold(self, context: Context, discrete_state) -> None:
        discrete_state.set_value(self._before, self._gravity.Eval(context))


class ForceTorqueReceiver(LeafSystem):
    """The F/T sensor's lcmt_force_torque as the controller reads it: `force_measured` f_f
    and `contact_generalized_force_measured` J_fᵀ w with J_f the tip's spatial Jacobian of the
    controller's model at the measured q.

    The message holds the wrench w = [τ; f] the tool exerts on the environment, at the tip
    centre, in world, the tool's weight removed — what the station's sensor gives
    (world/ft_sensor.py). Zero before the first message.

    .. pydrake_system::

        name: ForceTorqueReceiver
        input_ports:
        - lcmt_force_torque
        - position_measured
        output_ports:
        - force_measured
        - contact_generalized_force_measured
    """

    def __init__(self, *, plant: MultibodyPlant, tip_frame: str, message_type):
        super().__init__()
        self._plant = plant
        self._ctx = plant.CreateDefaultContext()
        self._tip = plant.GetFrameByName(tip_frame)
        n = plant.num_velocities()
        self._message = self.DeclareAbstractInputPort(
            "lcmt_force_torque", AbstractValue.Make(message_type())
        )
        self._q = self.DeclareVectorInputPort("position_measured", plant.num_positions())
        inputs = {self.input_port_ticket(p.get_index()) for p in (self._message, self._q)}
        self.DeclareVectorOutputPort(
            "force_measured",
            3,
            lambda c, o: o.SetFromVector(self.wrench(c)[3:]),
            {self.input_port_ticket(self._message.get_index())},
        )
        self.DeclareVectorOutputPort(
            "contact_generalized_force_measured", n, self._calc_contact, inputs
        )

    def wrench(self, context: Context) -> np.ndarray:
        m = self._message.Eval(context)
        return np.array([m.tx, m.ty, m.tz, m.fx, m.fy, m.fz])

    def _calc_contact(self, context: Context, output) -> None:
        self._plant.SetPositions(self._ctx, self._q.Eval(context))
        J = self._plant.CalcJacobianSpatialVelocity(
            self._ctx,
            JacobianWrtVariable.kV,
            self._tip,
            np.zeros(3),
            self._plant.world_frame(),
            self._plant.world_frame(),
        )
        output.SetFromVector(J.T @ self.wrench(context))
