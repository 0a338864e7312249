"""The per-tick fast paths (issue 9) give exactly what the general rules give.

Far from the joint limits, with the tasks running and nothing engaging, with no singular level,
between pushes and at a push's full strength, the systems skip work; each test compares the
fast path with the general function it skips, bit for bit, on seeded random inputs that fall
on both sides of each threshold.
"""

import numpy as np
import pytest
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import MultibodyPlant

from drake_prioctl.controller.dynamics import ArmDynamics
from drake_prioctl.controller.joint_limits import (
    JointLimitGuard,
    activation,
    in_margins,
    limit_torque_of,
)
from drake_prioctl.controller.limiter import TorqueLimiter, limit_torque
from drake_prioctl.controller.safety import SafetySupervisor, supervise
from drake_prioctl.fast import safety_kernel
from drake_prioctl.models import PAPER_Q, add_robot
from drake_prioctl.world.pushes import Push, PushSource

EFFORT = np.array([176.0, 176.0, 100.0, 100.0, 100.0, 38.0, 38.0])
LOWER, UPPER = -np.full(7, 2.0), np.full(7, 2.0)


def test_outside_the_margins_activation_is_exactly_zero_and_the_guard_agrees():
    """Wherever `in_margins` is False, `activation` is exactly zero; the guard's torque (which
    skips the computation there) equals `limit_torque_of` bit for bit, in and out of the
    margins."""
    rng = np.random.default_rng(0)
    margin = 0.3
    guard = JointLimitGuard(lower=LOWER, upper=UPPER, margin=margin, peak=20.0)
    M = np.diag(np.linspace(1.0, 2.0, 7))
    seen = set()
    for _ in range(400):
        q = rng.uniform(-2.0, 2.0, 7) * rng.choice([0.5, 1.0])
        q[rng.integers(7)] = rng.choice([LOWER[0] + margin, UPPER[0] - margin, 0.0])  # edges
        v = rng.standard_normal(7)
        inside = in_margins(q, LOWER, UPPER, margin)
        if safety_kernel.available():  # the compiled test the guard's port takes
            assert safety_kernel.in_margins(q, LOWER, UPPER, margin) == inside
        seen.add(inside)
        if not inside:
            push, active = activation(q, LOWER, UPPER, margin)
            assert not push.any() and not active.any()
        damping = 2.0 * np.sqrt(guard._stiffness * np.diag(M))
        expected = limit_torque_of(q, v, LOWER, UPPER, margin, guard._peak, damping)
        dyn = ArmDynamics(q=q, v=v, M=M, Cv=np.zeros(7), tau_g=np.zeros(7))
        np.testing.assert_array_equal(guard.torque(dyn), expected)
    assert seen == {True, False}


def test_limiter_box_with_every_joint_rate_limited_is_the_general_box():
    """With a rate limit on every joint the box skips np.where; the bounds are the same."""
    dut = TorqueLimiter(num_velocities=7, num_terms=1, effort=EFFORT, rate=1e3, time_step=1e-3)
    mixed = TorqueLimiter(
        num_velocities=7, num_terms=1, effort=EFFORT, rate=[1e3] * 6 + [0.0], time_step=1e-3
    )
    rng = np.random.default_rng(1)
    for _ in range(50):
        previous = np.r_[rng.uniform(-200, 200, 7), 1.0]
        lo, hi = dut.box(previous)
        np.testing.assert_array_equal(lo, np.maximum(-EFFORT, previous[:7] - 1.0))
        np.testing.assert_array_equal(hi, np.minimum(EFFORT, previous[:7] + 1.0))
        lo, hi = mixed.box(previous)  # the general path: joint 7 has no rate limit
        assert lo[6] == -EFFORT[6] and hi[6] == EFFORT[6]


def test_supervisor_update_equals_supervise_on_both_sides_of_engage():
    """The supervisor's update, which skips `supervise` while the tasks run and no joint passes
    `engage`, leaves the same state as `supervise` for residuals below and above it."""
    args = dict(engage=0.25, release=0.1, dwell=0.5, blend=0.002)
    dut = SafetySupervisor(
        num_velocities=7,
        effort=EFFORT,
        stiffness=np.full(7, 100.0),
        damping=10.0,
        time_step=1e-3,
        position_limits=(LOWER, UPPER),
        **args,
    )
    rng = np.random.default_rng(2)
    ctx = dut.CreateDefaultContext()
    for level in (0.1, 0.24, 0.25, 0.26, 0.5):
        q = rng.uniform(-1.0, 1.0, 7)
        r = EFFORT * level * rng.choice([-1.0, 1.0], 7) * rng.uniform(0.9, 1.0, 7)
        dut.GetInputPort("state_estimated").FixValue(ctx, np.r_[q, np.zeros(7)])
        dut.GetInputPort("external_generalized_force_estimated").FixValue(ctx, r)
        memory = ctx.get_discrete_state_vector().value().copy()
        got = dut.EvalUniquePeriodicDiscreteUpdate(ctx).value()
        expected = supervise(memory, q, np.abs(r) / EFFORT, r, 0.0, 1e-3, **args)
        np.testing.assert_array_equal(got, expected)


def _plant():
    plant = MultibodyPlant(1e-3)
    add_robot(plant, "lwr4plus")
    plant.Finalize()
    return plant


@pytest.mark.parametrize("t", [0.5, 1.05, 1.5, 1.95, 2.5])
def test_push_source_prebuilt_forces_equal_freshly_built_ones(t):
    """Between pushes, on a ramp and at full strength, `spatial_forces` holds the forces
    s · F of the active pushes (the full-strength ones prebuilt at construction) and
    `external_generalized_force` is Σ Jᵀ s F (zero between pushes)."""
    plant = _plant()
    pushes = [
        Push("lwr_4_link", (0.0, 0.0, 0.1), (0.0, 10.0, 5.0), 1.0, 2.0, 0.2),
        Push("lwr_6_link", (0.0, 0.05, 0.0), (3.0, 0.0, -4.0), 1.2, 1.8, 0.1),
    ]
    source = PushSource(plant=plant, pushes=pushes)
    ctx = source.CreateDefaultContext()
    source.GetInputPort("state").FixValue(ctx, np.r_[PAPER_Q, np.zeros(7)])
    ctx.SetTime(t)
    forces = source.GetOutputPort("spatial_forces").Eval(ctx)
    active = [(p, p.scale(t)) for p in pushes if p.scale(t) > 0.0]
    assert len(forces) == len(active)
    for f, (p, s) in zip(forces, active, strict=True):
        assert f.body_index == plant.GetBodyByName(p.body).index()
        np.testing.assert_array_equal(f.p_BoBq_B, p.point)
        expected = SpatialForce(tau=np.zeros(3), f=s * np.asarray(p.force))
        np.testing.assert_array_equal(f.F_Bq_W.get_coeffs(), expected.get_coeffs())
    tau = source.GetOutputPort("external_generalized_force").Eval(ctx)
    if not active:
        assert not tau.any()
    else:
        assert np.abs(tau).max() > 0.1


def test_singularity_monitor_update_equals_track_singular():
    """The monitor's update, which skips `track_singular` while no level is or was below the
    threshold, leaves the same discrete state as `track_singular` through a sequence that
    opens and closes an event."""
    from types import SimpleNamespace

    from pydrake.common.value import AbstractValue

    from drake_prioctl.controller.singularity import SingularityMonitor, track_singular

    dut = SingularityMonitor(num_levels=2, threshold=0.05, time_step=1e-3)
    ctx = dut.CreateDefaultContext()
    for t, sigmas in enumerate([(0.5, 0.3), (0.5, 0.04), (0.5, 0.02), (0.6, 0.3), (0.5, 0.3)]):
        levels = [SimpleNamespace(sigma=s) for s in sigmas]
        snapshot = SimpleNamespace(hierarchy=SimpleNamespace(levels=levels))
        dut.GetInputPort("hierarchy").FixValue(ctx, AbstractValue.Make(snapshot))
        ctx.SetTime(t * 1e-3)
        memory = ctx.get_discrete_state_vector().value().copy()
        state = ctx.Clone().get_mutable_state()
        dut.CalcForcedUnrestrictedUpdate(ctx, state)
        got = state.get_discrete_state().get_vector().value()
        np.testing.assert_array_equal(got, track_singular(memory, np.array(sigmas), t * 1e-3, 0.05))
        ctx.SetDiscreteState(got)


@pytest.mark.parametrize("rate", [1e3, [1e3] * 6 + [0.0]])
def test_limiter_kernel_equals_limit_torque_inside_and_outside_the_box(rate):
    """The limiter's outputs — through the compiled in-box test when the demand is inside the
    box, through `limit_torque` when not — equal `limit_torque` and the demand bit for bit,
    before and after the first tick, with the tasks' weight 1 and below it."""
    m = 3
    dut = TorqueLimiter(num_velocities=7, num_terms=m, effort=EFFORT, rate=rate, time_step=1e-3)
    assert dut._compiled == safety_kernel.prepare_limiter(m)
    ctx = dut.CreateDefaultContext()
    rng = np.random.default_rng(3)
    seen = set()
    for k in range(120):
        scale = rng.choice([0.05, 0.3, 1.0])
        base = rng.uniform(-1, 1, 7) * EFFORT * scale
        terms = [rng.uniform(-1, 1, 7) * EFFORT * scale for _ in range(m)]
        weight = rng.choice([1.0, 0.4])
        previous = np.r_[base + rng.uniform(-2, 2, 7), float(k % 2), 0.0]
        dut.GetInputPort("base_generalized_force_commanded").FixValue(ctx, base)
        for j, term in enumerate(terms):
            dut.GetInputPort(f"term_{j + 1}_generalized_force_commanded").FixValue(ctx, term)
        dut.GetInputPort("task_weight_commanded").FixValue(ctx, [weight])
        ctx.SetDiscreteState(previous)
        weighted = terms if weight == 1.0 else [weight * t for t in terms]
        lo, hi = dut.box(previous)
        applied, scales, clipped = limit_torque(base, weighted, lo, hi, EFFORT)
        seen.add(bool(clipped or (scales < 1.0).any()))
        np.testing.assert_array_equal(
            dut.GetOutputPort("generalized_force_commanded").Eval(ctx), applied
        )
        np.testing.assert_array_equal(
            dut.GetOutputPort("generalized_force_desired").Eval(ctx), base + sum(weighted)
        )
        np.testing.assert_array_equal(
            dut.GetOutputPort("limiting_estimated").Eval(ctx), np.r_[scales, float(clipped)]
        )
    assert seen == {True, False}


def test_limiter_kernel_rejects_a_nan_demand():
    """A NaN in the demand is not inside the box: the kernel hands it to `limit_torque`."""
    if not safety_kernel.prepare_limiter(1):
        pytest.skip("the compiled kernels are off")
    z = np.zeros(7)
    base = z.copy()
    base[3] = np.nan
    previous = np.zeros(8)
    assert safety_kernel.demand_within_box(base, (z,), 1.0, previous, EFFORT, z).size == 0
    assert safety_kernel.demand_within_box(z, (z,), 1.0, previous, EFFORT, z).size == 2 * 7 + 2


def test_singularity_events_read_back_exactly_from_the_monitor_state():
    """The ended events, kept in the monitor's state as JSON text, come out of
    `singularity_events_estimated` as exactly the dicts `closed_events` made (every float bit
    for bit), with the open event ending at the context's time."""
    from types import SimpleNamespace

    from pydrake.common.value import AbstractValue

    from drake_prioctl.controller.singularity import (
        SingularityMonitor,
        closed_events,
        track_singular,
    )

    dut = SingularityMonitor(num_levels=2, threshold=0.05, time_step=1e-3)
    ctx = dut.CreateDefaultContext()
    rng = np.random.default_rng(4)
    expected = []
    for k in range(40):
        sigmas = rng.choice([0.01, 0.3], 2) * rng.uniform(0.5, 1.5, 2)
        levels = [SimpleNamespace(sigma=s) for s in sigmas]
        snapshot = SimpleNamespace(hierarchy=SimpleNamespace(levels=levels))
        dut.GetInputPort("hierarchy").FixValue(ctx, AbstractValue.Make(snapshot))
        t = k * 1.1e-3 / 3.0
        ctx.SetTime(t)
        memory = ctx.get_discrete_state_vector().value().copy()
        expected += closed_events(memory, track_singular(memory, sigmas, t, 0.05), t)
        state = ctx.Clone().get_mutable_state()
        dut.CalcForcedUnrestrictedUpdate(ctx, state)
        ctx.SetDiscreteState(state.get_discrete_state().get_vector().value())
        ctx.SetAbstractState(0, state.get_abstract_state().get_value(0).get_value())
    memory = ctx.get_discrete_state_vector().value()
    still = closed_events(memory, np.zeros_like(memory), ctx.get_time())  # open, ending now
    want = sorted(expected + still, key=lambda e: (e["start"], e["level"]))
    events = dut.GetOutputPort("singularity_events_estimated").Eval(ctx)
    assert len(expected) >= 3 and events == want
    assert [[type(v) for v in e.values()] for e in events] == [
        [type(v) for v in e.values()] for e in want
    ]
