"""The diagram builder: a resolved scenario as the simulated robot and its controller, connected.

`build_scenario` joins a `SimulatedRobot` (world/station.py) and a `PrioritizedController`
(controller/diagram.py; or a baseline, baselines/diagram.py) port to port; `add_controller` wires
the controller onto a plant of the user's own diagram. Imports run one way: builder → world and
controller → scenarios (data), models → errors.
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, InputPort, OutputPort

from drake_prioctl.baselines.diagram import BaselineController, make_baseline
from drake_prioctl.controller.contact import ContactEstimator
from drake_prioctl.controller.diagram import PrioritizedController
from drake_prioctl.controller.setup import (
    check_joint_limits,
    check_reach,
    effort_limits,
    make_tasks,
    model_and_tasks,
)
from drake_prioctl.errors import ConfigError
from drake_prioctl.scenarios import Scenario, resolved
from drake_prioctl.world.station import (
    SimulatedRobot,
    add_joint_friction,
    add_pushes,
    add_robot_interface,
    add_scenario_scene,
    add_sensing,
    observer_sample,
    sensing_is_ideal,
)

# The controller's inputs a robot feeds, each from its output of the same name.
ROBOT_PORTS = (
    "position_measured",
    "velocity_estimated",
    "torque_applied",
    "torque_measured",
    "ft_measured",
    "ft_generalized_force_measured",
)


def make_controller(scenario: Scenario, model_plant: MultibodyPlant | None = None) -> Diagram:
    """The controller diagram of the resolved `scenario.controller`."""
    if scenario.controller == "prioritized":
        return PrioritizedController(scenario=scenario, model_plant=model_plant)
    return BaselineController(scenario=scenario, model_plant=model_plant)


def connect_controller(
    builder: DiagramBuilder,
    controller: Diagram,
    ports: dict[str, OutputPort],
    command_inputs: list[InputPort],
) -> None:
    """Connect every input of `controller` to the robot's output port of the same name
    (`ports`), and its `torque_commanded` to the robot's `command_inputs`."""
    for name in ROBOT_PORTS:
        if not controller.HasInputPort(name):
            continue
        if name not in ports:
            if name.startswith("ft_"):
                raise ConfigError(
                    "tool.enabled", False, "a tool with its sensor for the force tasks"
                )
            raise ConfigError("controller", name, "a robot that provides this input")
        builder.Connect(ports[name], controller.GetInputPort(name))
    for port in command_inputs:
        builder.Connect(controller.GetOutputPort("torque_commanded"), port)


def add_controller(
    builder: DiagramBuilder,
    plant: MultibodyPlant,
    scenario: Scenario,
    *,
    model_plant: MultibodyPlant | None = None,
    levels=None,
    desired_inputs=(),
) -> dict[str, object]:
    """Wire the prioritized controller–observer of `scenario` to `plant` (finalized, in
    `builder`): a PrioritizedController named "controller", and between it and `plant` the
    scenario's sensing, command delay and, when `plant` holds the tool, the F/T sensor
    (station.add_robot_interface).

    `plant` is the simulated robot; the controller computes with `model_plant`, a standalone
    plant of the nominal robot (by default `make_model_plant` of the scenario's robot and tool),
    never with `plant`: the simulated robot's `robot_errors` stay unknown to it. `levels` (task
    objects made on `model_plant`, tasks of one's own among them) replace the scenario's levels;
    the tasks named in `desired_inputs` take their reference from the controller's exported
    `<task>_desired` input (see PrioritizedController). Returns the
    systems by name: the PrioritizedController under "controller_diagram" (connect loggers to
    its exported ports) and, for reading their parameters, its parts ("observer", "level_1",
    …) and the interface's ("ft_sensor", "joint_sensing", …), the model under "model_plant".
    """
    s = resolved(scenario)
    controller = PrioritizedController(
        scenario=s, model_plant=model_plant, levels=levels, desired_inputs=desired_inputs
    )
    return _add_connected(builder, plant, s, controller)


def _add_connected(builder, plant, s: Scenario, controller: Diagram) -> dict[str, object]:
    """`controller` added to `builder` and connected to `plant` through the robot interface."""
    systems: dict[str, object] = {}
    ports, command_inputs = add_robot_interface(builder, plant, s, systems)
    builder.AddSystem(controller)
    connect_controller(builder, controller, ports, command_inputs)
    add_contact_estimator(builder, s, controller, ports, systems)
    return {**systems, **controller.systems, "controller_diagram": controller}


def add_contact_estimator(builder, s: Scenario, controller: Diagram, ports, systems) -> None:
    """With `contact_estimation.enabled`, a ContactEstimator named "contact_estimator" on the
    controller's residual and model and the measured positions (systems["contact_estimator"])."""
    if not s.contact_estimation.enabled:
        return
    if not controller.HasOutputPort("external_torque_estimated"):
        raise ConfigError(
            "contact_estimation.enabled", True, "the prioritized controller (it reads its observer)"
        )
    estimator = builder.AddNamedSystem(
        "contact_estimator",
        ContactEstimator(plant=controller.model_plant, robot=s.robot, config=s.contact_estimation),
    )
    builder.Connect(
        controller.GetOutputPort("external_torque_estimated"),
        estimator.GetInputPort("external_torque_estimated"),
    )
    builder.Connect(ports["position_measured"], estimator.GetInputPort("position_measured"))
    systems["contact_estimator"] = estimator


def add_selected_controller(
    builder: DiagramBuilder, plant: MultibodyPlant, scenario: Scenario
) -> dict[str, object]:
    """The scenario's `controller` wired onto `plant`: `add_controller` for "prioritized",
    else `add_baseline`."""
    s = resolved(scenario)
    return _add_connected(builder, plant, s, make_controller(s))


def add_baseline(
    builder: DiagramBuilder, plant: MultibodyPlant, scenario: Scenario
) -> dict[str, object]:
    """Wire the baseline `scenario.controller` to `plant` (the simulated robot), like
    `add_controller`, as a BaselineController."""
    s = resolved(scenario)
    return _add_connected(builder, plant, s, BaselineController(scenario=s))


@dataclasses.dataclass
class BuiltScenario:
    """A built diagram and handles to its parts."""

    scenario: Scenario  # the resolved copy
    diagram: Diagram
    plant: MultibodyPlant  # the simulated robot
    station: SimulatedRobot
    controller: Diagram  # a PrioritizedController or a BaselineController
    # The leaf systems of both by name, with the controller's model under "model_plant"; for
    # tests and scripts that inspect a part (runs and metrics read the exported ports).
    systems: dict[str, object]
    meshcat: object | None = None  # the Meshcat it draws in, if any


def build_scenario(scenario: Scenario, *, meshcat=None) -> BuiltScenario:
    """The simulated robot and the controller of `scenario` in one diagram, connected port to
    port; every error before simulating.

    With `meshcat` (a Meshcat, or a function that starts one, called only once the scenario
    has passed the checks that need no diagram), the diagram also draws the robot, the contact
    forces and the pushes there; it is `built.meshcat`.
    """
    s = resolved(scenario)
    builder = DiagramBuilder()
    station = builder.AddSystem(SimulatedRobot(scenario=s))
    # The checks that need the scene or the tasks come before the controller is built: it
    # compiles its kernels (seconds, on a cold cache), and bad input is told at once.
    check_initial_contact(station, s)
    model_plant, levels = model_and_tasks(s)
    check_force_directions(s, model_plant, levels)
    controller = builder.AddSystem(make_controller(s, model_plant))
    ports = {
        name: station.GetOutputPort(name) for name in ROBOT_PORTS if station.HasOutputPort(name)
    }
    connect_controller(builder, controller, ports, [station.GetInputPort("torque_commanded")])
    systems = {**station.systems, **controller.systems}
    add_contact_estimator(builder, s, controller, ports, systems)
    if meshcat is not None:
        from drake_prioctl.world.visualization import add_visualization

        meshcat = meshcat() if callable(meshcat) else meshcat
        estimator = systems.get("contact_estimator")
        estimate = estimator.GetOutputPort("contact_estimated") if estimator else None
        systems.update(add_visualization(builder, station, meshcat, estimate))
    diagram = builder.Build()
    diagram.set_name(s.name or "scenario")
    return BuiltScenario(s, diagram, station.plant, station, controller, systems, meshcat)


#: The systems that hold commands on their way to the motors (and the observer's copy of them).
COMMAND_LINES = ("command_delay", "command_sent", "observer_actuation_hold")


def start_command_lines(built: BuiltScenario, root_context) -> None:
    """Fill the station's command lines with the controller's first command, in `root_context`
    (the arm already at q_initial, the simulator initialized so that the sensing holds its
    first sample).

    Drake's delay lines start at zero: the plant would get no torque for the first k ticks and
    fall, and the controller's first reaction to that fall is the torque step that the rate
    limit then clips. A robot under its own gravity compensation before the controller starts
    holds itself; so does the simulated one, with the first command the controller sends.
    """
    lines = [built.systems[name] for name in COMMAND_LINES if name in built.systems]
    if not lines:
        return
    controller = built.controller
    first = controller.GetOutputPort("torque_commanded").Eval(
        controller.GetMyContextFromRoot(root_context)
    )
    for line in lines:
        context = line.GetMyMutableContextFromRoot(root_context)
        size = context.get_discrete_state(0).size()
        context.SetDiscreteState(0, np.tile(first, size // first.size))


def check_initial_contact(station: SimulatedRobot, s: Scenario) -> None:
    """Raise a ConfigError if an environment body intersects the robot or tool at q_initial."""
    if not s.environment:
        return
    plant, scene_graph = station.plant, station.scene_graph
    context = station.CreateDefaultContext()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), s.q_initial)
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    env = {box.name: i for i, box in enumerate(s.environment)}
    for pair in query.ComputePointPairPenetration():
        names = [
            plant.GetBodyFromFrameId(inspector.GetFrameId(g)).name() for g in (pair.id_A, pair.id_B)
        ]
        inside = [n for n in names if n in env]
        if len(inside) == 1 and pair.depth > 1e-4:
            other = names[1 - names.index(inside[0])]
            i = env[inside[0]]
            raise ConfigError(
                f"environment[{i}]",
                inside[0],
                f"a body clear of the robot at q_initial (it overlaps {other} by "
                f"{pair.depth * 1e3:.1f} mm)",
            )


def check_force_directions(s: Scenario, plant: MultibodyPlant, levels) -> None:
    """Raise a ConfigError if a force target points away from the surface it should press.

    The surface is the environment box nearest to the contact point at q_initial; pressing means
    the tool's force on it points from the tip into the box (f_d · d > 0, d toward the box).
    `plant` is the controller's model and `levels` its task objects (`model_and_tasks`).
    """
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, s.q_initial)
    for k, tasks in enumerate(levels):
        for j, task in enumerate(tasks):
            if not task.uses_force:
                continue
            p = task.frame.CalcPoseInWorld(context) @ task.point
            best = None
            for box in s.environment:
                X = RigidTransform(RollPitchYaw(box.rpy), np.asarray(box.position, dtype=float))
                local = X.inverse() @ p
                half = 0.5 * np.asarray(box.size)
                closest = X @ np.clip(local, -half, half)
                d = closest - p
                if best is None or np.linalg.norm(d) < np.linalg.norm(best[1]):
                    best = (box.name, d)
            field = f"levels[{k}].tasks[{j}].target"
            if best is None:
                raise ConfigError(field, list(task.target), "a surface to press: add a panel")
            name, d = best
            f_d = np.zeros(3)
            f_d[task.rows] = task.target[task.rows]
            if np.linalg.norm(d) > 1e-9 and f_d @ d <= 0:
                direction = d / np.linalg.norm(d)
                raise ConfigError(
                    field,
                    list(task.target),
                    f"a force pointing into {name!r} (from the tip toward it: "
                    f"{np.round(direction, 3).tolist()}); the target is the force the tool "
                    "exerts on the environment",
                )


__all__ = [
    "BuiltScenario",
    "ROBOT_PORTS",
    "add_baseline",
    "add_controller",
    "add_joint_friction",
    "add_pushes",
    "add_scenario_scene",
    "add_selected_controller",
    "add_sensing",
    "build_scenario",
    "check_force_directions",
    "check_initial_contact",
    "check_joint_limits",
    "check_reach",
    "connect_controller",
    "effort_limits",
    "make_baseline",
    "make_controller",
    "make_tasks",
    "observer_sample",
    "sensing_is_ideal",
    "start_command_lines",
]
