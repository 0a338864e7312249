"""Task references as inputs (eq 24 with ẋ_d, ẍ_d): a fixed target is a constant source, a
scenario's waypoints a trajectory, and a user's own signal an exported `<task>_desired` input."""

import numpy as np
import pytest
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource

from drake_prioctl.builder import build_scenario
from drake_prioctl.controller.diagram import PrioritizedController
from drake_prioctl.errors import ConfigError
from drake_prioctl.overrides import apply_overrides, parse_assignment
from drake_prioctl.scenarios import load_scenario, resolved
from drake_prioctl.testing import make_scenario, simulate


def test_a_fixed_target_is_a_constant_source_and_waypoints_a_trajectory():
    fixed = build_scenario(load_scenario("case3")).controller.systems
    source = fixed["ee_xyz_desired"]
    assert isinstance(source, ConstantVectorSource)
    target = fixed["level_1"].tasks[0].target
    value = source.get_output_port().Eval(source.CreateDefaultContext())
    np.testing.assert_array_equal(value, np.r_[target, np.zeros(6)])
    moving = build_scenario(load_scenario("moving_target")).controller.systems
    assert isinstance(moving["ee_xyz_desired"], TrajectorySource)


def test_an_exported_reference_equal_to_the_target_gives_the_same_torque():
    """`desired_inputs` exports `<task>_desired`; fed the fixed target, the controller commands
    exactly what it commands with its own constant source."""
    s = resolved(load_scenario("case3"))
    own = PrioritizedController(scenario=s)
    fed = PrioritizedController(scenario=s, desired_inputs=["ee_xyz"])
    assert fed.HasInputPort("ee_xyz_desired") and not own.HasInputPort("ee_xyz_desired")
    torques = []
    for controller in (own, fed):
        ctx = controller.CreateDefaultContext()
        q = np.asarray(s.q_initial) + 0.05
        controller.GetInputPort("position_measured").FixValue(ctx, q)
        controller.GetInputPort("velocity_estimated").FixValue(ctx, np.full(7, 0.1))
        controller.GetInputPort("torque_applied").FixValue(ctx, np.zeros(7))
        if controller is fed:
            target = fed.tasks[0][0].target
            controller.GetInputPort("ee_xyz_desired").FixValue(ctx, np.r_[target, np.zeros(6)])
        torques.append(controller.GetOutputPort("torque_unlimited").Eval(ctx))
    np.testing.assert_array_equal(torques[0], torques[1])


def test_desired_inputs_must_name_a_task():
    with pytest.raises(ConfigError, match="desired_inputs"):
        PrioritizedController(scenario=resolved(load_scenario("case3")), desired_inputs=["nope"])


@pytest.mark.parametrize(
    "assignment, field",
    [
        ("levels[1].tasks[0].waypoint_times=[0.5]", "waypoint_times"),
        ("levels[0].tasks[0].waypoint_times=[0.5, 1.5, 1.0, 3.5, 4.5]", "waypoint_times"),
        ("levels[0].tasks[0].waypoints[2]=[0.1, 0.2]", "waypoints[2]"),
        ("levels[0].tasks[0].waypoints[3]=[3.0, 0.0, 0.4]", "waypoints[3]"),
    ],
)
def test_bad_waypoints_are_one_line_errors(assignment, field):
    scenario = apply_overrides(load_scenario("moving_target"), [parse_assignment(assignment)])
    with pytest.raises(ConfigError) as caught:
        build_scenario(scenario)
    assert field in str(caught.value) and "\n" not in str(caught.value)


@pytest.mark.slow
def test_the_feedforward_tracks_the_moving_targets():
    """The flange's square and the wrist that follows it: with the feed-forward (and a lower
    level's reference less what level 1's motion carries) both levels stay within 0.5 mm, and
    at least 10x closer than regulating to the moving points alone."""
    peaks = {}
    for feedforward in ("true", "false"):
        scenario = make_scenario(
            "moving_target",
            [
                f"levels[0].tasks[0].feedforward={feedforward}",
                f"levels[1].tasks[0].feedforward={feedforward}",
            ],
        )
        result = simulate(scenario, 3.0)
        peaks[feedforward] = [task["peak_error"] for task in result.metrics["tasks"]]
    assert max(peaks["true"]) < 5e-4, peaks
    for on, off in zip(peaks["true"], peaks["false"], strict=True):
        assert on * 10 < off, peaks
