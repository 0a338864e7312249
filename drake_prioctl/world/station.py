"""The simulated robot as one Diagram: what a controller would find at the other end of a cable.

`SimulatedRobot` holds the true robot (its `robot_errors` and friction), the scene, the pushes,
the sensing chain, the command delay and the F/T sensor, and exports the ports a real robot
provides. The functions below wire the same parts into any builder: `add_controller` uses them
to drive a user's own plant.
"""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, InputPort, OutputPort
from pydrake.systems.primitives import (
    DiscreteTimeDelay,
    Selector,
    SelectorParams,
    ZeroOrderHold,
)

from drake_prioctl.models import SENSOR_JOINT, TOOL_TIP_FRAME
from drake_prioctl.scenario_world import friction_arrays
from drake_prioctl.scenarios import Scenario
from drake_prioctl.world.friction import JointFriction
from drake_prioctl.world.ft_sensor import ForceTorqueSensor
from drake_prioctl.world.pushes import Push, PushSource
from drake_prioctl.world.scene import add_scene
from drake_prioctl.world.sensing import JitteredDelay, JointSensing


def state_split(*, num_positions: int, num_velocities: int) -> Selector:
    """A system that splits the state [q; v] into the two signals a robot reports,
    `position_measured` and `velocity_estimated`.

    Drake's Selector: its outputs depend on its input alone. A Demultiplexer's depend on every
    source of its context; fed from the plant's state they were invalidated within a step, and
    the controller's whole tick was computed twice.
    """
    params = SelectorParams()
    params.inputs = [_input_params("state", num_positions + num_velocities)]
    params.outputs = [
        _output_params("position_measured", [(0, k) for k in range(num_positions)]),
        _output_params(
            "velocity_estimated", [(0, num_positions + k) for k in range(num_velocities)]
        ),
    ]
    return Selector(params)


def _input_params(name: str, size: int) -> SelectorParams.InputPortParams:
    port = SelectorParams.InputPortParams()
    port.name, port.size = name, int(size)
    return port


def _output_params(name: str, selections) -> SelectorParams.OutputPortParams:
    """An output of a Selector: element k is input `selections[k][0]` at offset
    `selections[k][1]`."""
    port = SelectorParams.OutputPortParams()
    port.name = name
    chosen = []
    for index, offset in selections:
        s = SelectorParams.OutputSelection()
        s.input_port_index, s.input_offset = int(index), int(offset)
        chosen.append(s)
    port.selections = chosen
    return port


def sensing_is_ideal(s: Scenario) -> bool:
    """Whether the controller reads the plant's true state (the default sensing)."""
    c = s.sensing
    return c.encoder_resolution == 0 and c.encoder_noise_std == 0 and c.velocity == "true"


def add_sensing(
    builder: DiagramBuilder, plant: MultibodyPlant, s: Scenario, systems: dict
) -> OutputPort:
    """The state the controller reads: the plant's, or the "joint_sensing" measurement.

    With the ideal defaults of `s.sensing` it is the plant's state port. Otherwise a
    `JointSensing` system samples encoders and the velocity estimate once a tick; the
    controller reads that sample when the plant next steps, and the observer, which updates after
    that step, one tick later — so `observer_sample` holds its torque and contact inputs for one
    tick too, and the three refer to the same step.
    """
    if sensing_is_ideal(s):
        return plant.get_state_output_port()
    c = s.sensing
    sensing = builder.AddNamedSystem(
        "joint_sensing",
        JointSensing(
            num_positions=plant.num_positions(),
            resolution=c.encoder_resolution,
            noise_std=c.encoder_noise_std,
            differentiate=c.velocity == "differentiated",
            cutoff_hz=c.velocity_cutoff_hz,
            time_step=s.time_step,
            seed=c.seed,
        ),
    )
    builder.Connect(plant.get_state_output_port(), sensing.GetInputPort("state"))
    systems["joint_sensing"] = sensing
    return sensing.GetOutputPort("state_measured")


def observer_sample(
    builder: DiagramBuilder, s: Scenario, systems: dict, name: str, port: OutputPort
) -> OutputPort:
    """`port` as the observer must read it: held one tick ("name", a ZeroOrderHold) when the
    state it reads is the sampled measurement of `add_sensing`, else unchanged."""
    if sensing_is_ideal(s):
        return port
    hold = builder.AddNamedSystem(name, ZeroOrderHold(s.time_step, port.size()))
    builder.Connect(port, hold.get_input_port())
    systems[name] = hold
    return hold.get_output_port()


def tick_delay(ticks: int, n: int, h: float):
    """A C++ system whose output when the plant steps is its input of `ticks` ticks before.

    A ZeroOrderHold(h) delays by one tick as the plant's step sees it, and
    DiscreteTimeDelay(h, d) by d + 1 (its buffer holds the current sample too).
    """
    if ticks == 1:
        return ZeroOrderHold(h, n)
    return DiscreteTimeDelay(h, ticks - 1, n)


def add_actuation(
    builder: DiagramBuilder, plant: MultibodyPlant, s: Scenario, systems: dict
) -> tuple[list[InputPort], OutputPort]:
    """The motors' side of the torque command: (the input ports the command must reach, the
    torque the observer integrates).

    The command reaches the plant's actuation input directly, or `sensing.command_delay_ticks`
    k later ("command_delay": `tick_delay`, or a JitteredDelay with `command_jitter_ticks`).

    The observer integrates what a real controller knows: the command it sent for the step just
    taken, k ticks late (the nominal delay is known). That is the plant's net actuation
    whenever the plant applies the command as sent — with no jitter and no effort clamping. With
    jitter, it is "command_sent", a jitter-free copy of the delay line, so the jitter is a
    disturbance it does not know. (It cannot sample the command itself: in this event order a
    system's update sees the plant's next state, not the one the command was computed from.)
    The delay line samples the command in its update, which with the sampled measurement of
    `add_sensing` sees exactly the controller's inputs of the step; with ideal sensing the force
    integral and r of that sample are one tick older than the state. The returned torque is
    held by `observer_sample` ("observer_actuation_hold").
    """
    n = plant.num_velocities()
    c = s.sensing
    k = int(c.command_delay_ticks)
    inputs = [plant.get_actuation_input_port()]
    known = plant.get_net_actuation_output_port()
    if k > 0:
        sent = None
        if c.command_jitter_ticks > 0:
            delay = JitteredDelay(
                size=n,
                delay_ticks=k,
                jitter_ticks=c.command_jitter_ticks,
                time_step=s.time_step,
                seed=c.seed,
            )
            sent = builder.AddNamedSystem("command_sent", tick_delay(k, n, s.time_step))
            systems["command_sent"] = sent
            known = sent.get_output_port()
        else:
            delay = tick_delay(k, n, s.time_step)
        systems["command_delay"] = builder.AddNamedSystem("command_delay", delay)
        builder.Connect(delay.get_output_port(), plant.get_actuation_input_port())
        inputs = [delay.get_input_port()] + ([sent.get_input_port()] if sent else [])
    return inputs, observer_sample(builder, s, systems, "observer_actuation_hold", known)


def add_ft_sensor(
    builder: DiagramBuilder, plant: MultibodyPlant, s: Scenario, systems: dict
) -> ForceTorqueSensor | None:
    """The tool's F/T sensor ("ft_sensor") on `plant`, the simulated robot: it is hardware and
    reads the true reaction forces. None when the plant has no sensor joint (no tool)."""
    if not plant.HasJointNamed(SENSOR_JOINT):
        return None
    sensor = builder.AddNamedSystem(
        "ft_sensor",
        ForceTorqueSensor(
            plant=plant,
            joint=SENSOR_JOINT,
            tip_frame=TOOL_TIP_FRAME,
            time_step=s.time_step,
            noise_std=s.sensor.noise_std,
            cutoff_hz=s.sensor.cutoff_hz,
            seed=s.sensor.seed,
            bias=s.sensor.bias,
        ),
    )
    systems["ft_sensor"] = sensor
    builder.Connect(plant.get_state_output_port(), sensor.GetInputPort("state"))
    builder.Connect(plant.get_reaction_forces_output_port(), sensor.GetInputPort("reaction_forces"))
    return sensor


def add_robot_interface(
    builder: DiagramBuilder, plant: MultibodyPlant, s: Scenario, systems: dict
) -> tuple[dict[str, OutputPort], list[InputPort]]:
    """Everything between `plant` (the simulated robot) and a controller, as a real robot
    presents it: (the output ports named as `SimulatedRobot` exports them, the input ports the
    torque command must reach).

    The contact torque the observer reads is held like its torque (`observer_sample`), so that
    both refer to the step of the state it reads.
    """
    state = add_sensing(builder, plant, s, systems)
    split = builder.AddNamedSystem(
        "state_split",
        state_split(num_positions=plant.num_positions(), num_velocities=plant.num_velocities()),
    )
    builder.Connect(state, split.get_input_port())
    ports: dict[str, OutputPort] = {
        "position_measured": split.get_output_port(0),
        "velocity_estimated": split.get_output_port(1),
    }
    command_inputs, applied = add_actuation(builder, plant, s, systems)
    ports["torque_applied"] = applied
    ports["torque_measured"] = plant.get_net_actuation_output_port()
    sensor = add_ft_sensor(builder, plant, s, systems)
    if sensor is not None:
        contact = sensor.GetOutputPort("contact_generalized_force_measured")
        ports["ft_measured"] = sensor.GetOutputPort("force_measured")
        ports["ft_generalized_force_measured"] = observer_sample(
            builder, s, systems, "observer_contact_hold", contact
        )
        ports["ft_generalized_force_sensed"] = contact
    return ports, command_inputs


def add_joint_friction(
    builder: DiagramBuilder, plant: MultibodyPlant, s: Scenario, systems: dict
) -> None:
    """The simulated robot's Coulomb–Stribeck joint friction ("joint_friction"), when set.

    It drives the plant's applied generalized force input. The viscous part is already in the
    plant as joint damping (scene.add_true_robot).
    """
    f = s.robot_errors.friction
    n = plant.num_velocities()
    _, coulomb, static = friction_arrays(f, n)
    if not np.any(coulomb) and not np.any(static):
        return
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, s.q_initial)
    friction = builder.AddNamedSystem(
        "joint_friction",
        JointFriction(
            num_velocities=n,
            coulomb=coulomb,
            static=static,
            stribeck_velocity=f.stribeck_velocity,
            smoothing_velocity=f.smoothing_velocity,
            time_step=s.time_step,
            inertia=np.diag(plant.CalcMassMatrix(context)),
        ),
    )
    builder.Connect(plant.get_state_output_port(), friction.GetInputPort("state"))
    builder.Connect(
        friction.GetOutputPort("generalized_force"),
        plant.get_applied_generalized_force_input_port(),
    )
    systems["joint_friction"] = friction


def add_pushes(builder: DiagramBuilder, plant: MultibodyPlant, scenario: Scenario) -> PushSource:
    """The scenario's pushes as a PushSource named "pushes", driving the plant's applied spatial
    forces (the scenario is read as given: pass a resolved one)."""
    return add_push_source(builder, plant, scenario.pushes)


def add_push_source(builder: DiagramBuilder, plant: MultibodyPlant, configs) -> PushSource:
    """`configs` (PushConfigs, checked) as a PushSource named "pushes" on `plant`: its spatial
    forces drive the plant, and it reads the plant's state for its ground truth."""
    pushes = builder.AddNamedSystem(
        "pushes",
        PushSource(
            plant=plant,
            pushes=[
                Push(p.body, tuple(p.point), tuple(p.force), p.start, p.end, p.ramp)
                for p in configs
            ],
        ),
    )
    builder.Connect(
        pushes.GetOutputPort("spatial_forces"), plant.get_applied_spatial_force_input_port()
    )
    builder.Connect(plant.get_state_output_port(), pushes.GetInputPort("state"))
    return pushes


def add_scenario_scene(builder: DiagramBuilder, s: Scenario):
    """The simulated scene of the resolved scenario `s` — its robot with its robot_errors, tool
    and environment: (plant, scene_graph). Every diagram that must simulate the same robot as
    `build_scenario` (the bench's C++ reference) builds it here."""
    plant, scene_graph, _ = add_scene(
        builder,
        robot=s.robot,
        time_step=s.time_step,
        environment=s.environment,
        tool=s.tool,
        robot_errors=s.robot_errors,
    )
    return plant, scene_graph


class SimulatedRobot(Diagram):
    """The simulated robot of a resolved scenario, with the ports a real robot provides.

    The true robot (its `robot_errors` and friction) in its scene, the pushes, the sensing chain
    of `sensing` (encoders, velocity estimate, command delay and jitter) and, with a tool, the
    F/T sensor. The observer-side holds of `observer_sample` are here too: they are what the
    real controller receives one tick late.

    .. pydrake_system::

        name: SimulatedRobot
        input_ports:
        - torque_commanded
        output_ports:
        - position_measured
        - velocity_estimated
        - torque_applied
        - torque_measured
        - ft_measured (with a tool)
        - ft_generalized_force_measured (with a tool)
        - ft_generalized_force_sensed (with a tool)
        - state_true
        - external_torque_true
        - contact_results
        - query_object

    `torque_applied` is the torque the observer integrates (the command known to have reached
    the motors over the step the measured state closes); `torque_measured` the plant's net
    actuation, unheld. `ft_generalized_force_measured` is J_fᵀ f_f as the observer reads it,
    `ft_generalized_force_sensed` the sensor's own, unheld. `external_torque_true` is Σ JᵀF
    of the pushes, the ground truth of the residual.

    Attributes: `plant`, `scene_graph`, `pushes` (the PushSource), `sensor` (the
    ForceTorqueSensor, or None) and `systems`, its parts by name.
    """

    def __init__(self, *, scenario: Scenario):
        super().__init__()
        s = scenario
        builder = DiagramBuilder()
        plant, scene_graph = add_scenario_scene(builder, s)
        systems: dict[str, object] = {"scene_graph": scene_graph}
        ports, command_inputs = add_robot_interface(builder, plant, s, systems)
        add_joint_friction(builder, plant, s, systems)
        pushes = add_pushes(builder, plant, s)
        systems["pushes"] = pushes
        builder.ExportInput(command_inputs[0], "torque_commanded")
        for port in command_inputs[1:]:
            builder.ConnectInput("torque_commanded", port)
        for name, port in ports.items():
            builder.ExportOutput(port, name)
        builder.ExportOutput(plant.get_state_output_port(), "state_true")
        builder.ExportOutput(
            pushes.GetOutputPort("external_generalized_force"), "external_torque_true"
        )
        builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
        builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
        builder.BuildInto(self)
        self.set_name("robot")
        self.plant = plant
        self.scene_graph = scene_graph
        self.pushes = pushes
        self.sensor = systems.get("ft_sensor")
        self.systems = systems


__all__ = [
    "SimulatedRobot",
    "add_actuation",
    "add_ft_sensor",
    "add_joint_friction",
    "add_pushes",
    "add_robot_interface",
    "add_scenario_scene",
    "add_sensing",
    "observer_sample",
    "sensing_is_ideal",
    "state_split",
    "tick_delay",
]
