"""Joint-limit avoidance (issue 7): the null-space potential and the guard above the tasks keep
the joints off their position limits, so the plant's joint-limit constraint never engages."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue

from drake_prioctl.controller.dynamics import ArmDynamics
from drake_prioctl.controller.joint_limits import JointLimitGuard, activation, limit_torque_of
from drake_prioctl.controller.safety import SafetySupervisor, limit_reaction
from drake_prioctl.run import simulate
from drake_prioctl.scenarios import load_scenario

LOWER, UPPER = np.array([-1.0, -2.0]), np.array([1.0, 2.0])


def test_activation_is_zero_outside_the_margin_and_one_at_the_limit():
    """push and active are 0 outside the margins, ±1 at the limits (pushing away), and C¹ where
    a margin begins (their slope there is zero): nothing jumps when a joint enters it."""
    margin = 0.2
    push, active = activation(np.array([0.0, 0.0]), LOWER, UPPER, margin)
    assert np.all(push == 0.0) and np.all(active == 0.0)
    push, active = activation(np.array([-1.0, 2.0]), LOWER, UPPER, margin)
    assert push.tolist() == [1.0, -1.0] and active.tolist() == [1.0, 1.0]
    edge = UPPER[0] - margin
    eps = 1e-6
    slope = (activation(np.array([edge + eps, 0.0]), LOWER, UPPER, margin)[1][0]) / eps
    assert slope < 1e-4


def test_limit_torque_pushes_away_and_damps_only_inside_the_margin():
    """The spring reaches `peak` at the limit, pointing away from it; the damper opposes the
    velocity there and is absent outside the margin."""
    peak, damping = np.array([10.0, 20.0]), np.array([3.0, 3.0])
    at_limits = limit_torque_of(
        np.array([1.0, -2.0]), np.zeros(2), LOWER, UPPER, 0.2, peak, damping
    )
    assert at_limits.tolist() == [-10.0, 20.0]
    moving = limit_torque_of(
        np.array([1.0, 0.0]), np.array([1.0, 1.0]), LOWER, UPPER, 0.2, peak, damping
    )
    assert moving[0] == pytest.approx(-13.0) and moving[1] == 0.0


def test_guard_system_reads_arm_dynamics_and_is_critically_damped():
    """JointLimitGuard alone (FixValue): zero torque away from the limits; at a limit the spring
    torque is the peak, and a joint moving into it gets the damping 2 √(k M_jj), with
    k = 2 peak / margin."""
    guard = JointLimitGuard(lower=LOWER, upper=UPPER, margin=0.2, peak=[10.0, 10.0])
    context = guard.CreateDefaultContext()
    M = np.diag([0.5, 2.0])

    def torque(q, v):
        dyn = ArmDynamics(q=np.array(q), v=np.array(v), M=M, Cv=np.zeros(2), tau_g=np.zeros(2))
        guard.get_input_port().FixValue(context, AbstractValue.Make(dyn))
        return guard.get_output_port().Eval(context)

    assert np.all(torque([0.0, 0.0], [1.0, 1.0]) == 0.0)
    k = 2 * 10.0 / 0.2
    assert torque([1.0, 0.0], [0.5, 0.0])[0] == pytest.approx(-10.0 - 2 * np.sqrt(k * 0.5) * 0.5)


def test_singular_reach_keeps_every_joint_off_its_limits_and_never_falls_back():
    """singular_reach as shipped (5 s, the push included): joint 5, which used to run into its
    limit at 4.27 s and fire the §5.4 fallback, stays outside the plant's limits by most of the
    guard's margin; no safety event; torques within the limits; level 1 ends within 1 mm."""
    metrics, log = simulate(load_scenario("singular_reach"), figures=False, replay=False)
    q = log["q"]
    limit = np.radians(np.array([170, 120, 170, 120, 170, 120, 170]))
    assert float(np.max(np.abs(q) - limit)) < -0.05  # > 2.9° from every limit
    assert metrics["safety"]["events"] == []
    assert metrics["limits"]["peak_applied_ratio"] <= 1.0
    assert metrics["limits"]["peak_demand_ratio"] <= 1.0
    assert np.linalg.norm(log["error_level_1"][-1]) < 1e-3


def test_singularity_events_come_from_the_monitor_port_and_match_the_logged_sigma():
    """metrics.json's singularity events are the SingularityMonitor's port at the end of the run;
    on singular_reach (1.5 s) they agree with the events read off the logged σ: same levels,
    starts and ends within a tick, and the minimum σ of the same samples up to that one-tick
    phase (the monitor updates before the plant steps, the log is taken after)."""
    metrics, log = simulate(
        load_scenario("singular_reach"), duration=1.5, figures=False, replay=False
    )
    events = metrics["singularity"]["events"]
    threshold = metrics["singularity"]["threshold"]
    t, sigma = log["t"], log["sigma"]
    expected = []
    for level in range(sigma.shape[1]):
        below = np.concatenate([[False], sigma[:, level] < threshold, [False]])
        edges = np.flatnonzero(np.diff(below.astype(int)))
        for a, b in zip(edges[::2], edges[1::2] - 1, strict=True):
            lows = [sigma[max(a + k, 0) : b + 1 + k, level].min() for k in (-1, 0, 1)]
            expected.append((level + 1, t[a], t[b], lows))
    assert events and len(events) == len(expected)
    for event, (level, start, end, low) in zip(
        events, sorted(expected, key=lambda e: (e[1], e[0])), strict=True
    ):
        assert event["level"] == level and abs(event["start"] - start) <= 1.5e-3
        assert abs(event["end"] - end) <= 1.5e-3
        assert any(event["min_sigma"] == pytest.approx(x) for x in low)


def test_limit_reaction_marks_only_a_joint_at_its_limit_pushed_away_from_it():
    """limit_reaction: a joint within the tolerance of a limit whose residual points away from
    that limit (the constraint's reaction) is marked; the same residual away from the limit, or
    pointing into the limit, is not."""
    lower, upper = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    q = np.array([-0.995, 0.995, 0.0])
    assert limit_reaction(q, np.array([5.0, -5.0, 5.0]), lower, upper, 0.01).tolist() == [
        True,
        True,
        False,
    ]
    assert not limit_reaction(q, np.array([-5.0, 5.0, -5.0]), lower, upper, 0.01).any()


def test_supervisor_does_not_engage_on_a_joint_limit_reaction():
    """SafetySupervisor alone (FixValue): a residual of 0.9 τ_max on a joint at its upper limit,
    pointing away from it, does not engage the fallback; the same residual on a joint away from
    its limits does."""
    n = 2
    sup = SafetySupervisor(
        num_velocities=n,
        effort=[10.0, 10.0],
        engage=0.25,
        release=0.1,
        dwell=0.5,
        blend=0.05,
        stiffness=[100.0, 100.0],
        damping=10.0,
        time_step=1e-3,
        position_limits=(np.array([-1.0, -1.0]), np.array([1.0, 1.0])),
    )
    ctx = sup.CreateDefaultContext()
    sup.GetInputPort("external_generalized_force_estimated").FixValue(ctx, [-9.0, 0.0])
    mode = []
    for q0 in (0.999, 0.0):
        sup.GetInputPort("state_estimated").FixValue(ctx, [q0, 0.0, 0.0, 0.0])
        state = sup.EvalUniquePeriodicDiscreteUpdate(ctx).value()
        mode.append(state[0])
    assert mode == [0.0, 1.0]
