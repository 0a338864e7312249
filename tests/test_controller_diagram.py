"""The controller and the simulated robot as Diagrams: the controller alone on a plain plant,
and the exported port names, which are API."""

import pytest
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Demultiplexer

from drake_prioctl.builder import build_scenario
from drake_prioctl.controller.diagram import PrioritizedController
from drake_prioctl.models import add_robot
from drake_prioctl.overrides import for_robot
from drake_prioctl.scenarios import load_scenario, resolved
from drake_prioctl.testing import assert_tasks_hold, simulate


def _input_names(system) -> list[str]:
    return [system.get_input_port(i).get_name() for i in range(system.num_input_ports())]


def _output_names(system) -> list[str]:
    return [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]


def test_controller_alone_holds_case3_targets_on_a_plain_iiwa_plant():
    """PrioritizedController needs no station: on a bare iiwa MultibodyPlant (no scene graph,
    no sensing chain), fed the plant's state and its applied torque, it holds Case III's
    position targets to within 1e-6 m for a second (testing.simulate runs the Diagram)."""
    s = resolved(for_robot(load_scenario("case3"), "iiwa14"))
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(s.time_step))
    add_robot(plant, "iiwa14")
    plant.Finalize()
    controller = builder.AddSystem(PrioritizedController(scenario=s))
    n = plant.num_velocities()
    split = builder.AddSystem(Demultiplexer([plant.num_positions(), n]))
    builder.Connect(plant.get_state_output_port(), split.get_input_port())
    builder.Connect(split.get_output_port(0), controller.GetInputPort("position_measured"))
    builder.Connect(split.get_output_port(1), controller.GetInputPort("velocity_estimated"))
    for name in ("torque_applied", "torque_measured"):
        if controller.HasInputPort(name):
            builder.Connect(plant.get_net_actuation_output_port(), controller.GetInputPort(name))
    builder.Connect(controller.GetOutputPort("torque_commanded"), plant.get_actuation_input_port())
    diagram = builder.Build()
    result = simulate(diagram, 1.0, plant=plant, controller=controller)
    assert result.t[-1] == pytest.approx(1.0)
    assert_tasks_hold(result, 1e-6, during="run")


def test_exported_port_names():
    """The port names of both diagrams are API: a robot feeds the controller's inputs from its
    outputs of the same names, and runs read the diagnostics by name."""
    built = build_scenario(load_scenario("case1"))  # a force task: the F/T ports too
    assert _input_names(built.station) == ["torque_commanded"]
    assert _output_names(built.station) == [
        "position_measured",
        "velocity_estimated",
        "torque_applied",
        "torque_measured",
        "ft_measured",
        "ft_generalized_force_measured",
        "ft_generalized_force_sensed",
        "state_true",
        "external_torque_true",
        "contact_results",
        "query_object",
    ]
    assert _input_names(built.controller) == [
        "position_measured",
        "velocity_estimated",
        "torque_applied",
        "ft_generalized_force_measured",
        "ft_measured",
        "torque_measured",
    ]
    assert _output_names(built.controller) == [
        "torque_commanded",
        "torque_desired",
        "torque_unlimited",
        "external_torque_estimated",
        "level_1_task_error",
        "level_2_task_error",
        "hierarchy",
        "limiting_estimated",
        "safety_state_estimated",
        "relative_sigma_estimated",
        "singularity_events_estimated",
    ]


def test_delayed_command_needs_no_measured_torque():
    """With a command delay line the limiter's rate box is centred on its own output, inside
    the controller: `torque_measured` is then no input (the realistic twin, no tool)."""
    built = build_scenario(load_scenario("case3_real"))
    assert _input_names(built.controller) == [
        "position_measured",
        "velocity_estimated",
        "torque_applied",
    ]


def test_baseline_controller_has_the_same_ports():
    """A baseline behind the same port names: state in, torque out, each level's task error."""
    s = load_scenario("case3")
    s.controller = "osc"
    built = build_scenario(s)
    assert _input_names(built.controller) == ["position_measured", "velocity_estimated"]
    assert _output_names(built.controller) == [
        "level_1_task_error",
        "level_2_task_error",
        "torque_commanded",
    ]
