"""The bench measures what it says: both diagrams run the same scene, the ratio is theirs."""

import numpy as np
import pytest

from drake_prioctl.bench import (
    LEVEL_ROWS,
    _actuation_source,
    bench_case,
    floor_diagram,
    idc_diagram,
    initialized_context,
    levels_scenario,
    python_systems,
    tick_at_states,
)
from drake_prioctl.builder import build_scenario
from drake_prioctl.scenarios import load_scenario, resolved


def test_idc_diagram_holds_its_configuration():
    """Drake's C++ InverseDynamicsController with gains 900/60 holds q_hold on the same scene
    (no pushes yet in the first 0.3 s of Case III): the reference the ratio is measured against."""
    from pydrake.systems.analysis import Simulator

    s = resolved(load_scenario("case3"))
    q_hold = np.asarray(s.q_initial) + 0.01
    diagram, plant = idc_diagram(s, q_hold)
    sim = Simulator(diagram)
    ctx = plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
    plant.SetPositions(ctx, s.q_initial)
    sim.AdvanceTo(0.5)
    assert np.abs(plant.GetPositions(ctx) - q_hold).max() < 1e-3


def test_floor_has_our_python_systems_and_holds_like_the_reference():
    """The floor diagram carries as many Python LeafSystems (and per-tick updates) as ours,
    adds exactly zero torque to the C++ controller's, so it runs the same motion as the
    reference: its extra CPU is the framework's alone."""
    from pydrake.systems.analysis import Simulator

    s = resolved(load_scenario("case3"))
    systems, updates = python_systems(build_scenario(s))
    assert systems >= 10 and 1 <= updates <= systems  # observer, levels, safety layer ...
    q_hold = np.asarray(s.q_initial) + 0.01
    runs = []
    for diagram, plant in (floor_diagram(s, q_hold, systems, updates), idc_diagram(s, q_hold)):
        names = [system.get_name() for system in diagram.GetSystems()]
        runs.append((names, plant))
        sim = Simulator(diagram)
        ctx = plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
        plant.SetPositions(ctx, s.q_initial)
        sim.AdvanceTo(0.2)
        runs[-1] = (names, plant.GetPositions(ctx))
    (floor_names, q_floor), (_, q_idc) = runs
    assert sum(n.startswith("trivial_output_") for n in floor_names) == systems
    assert sum(n.startswith("trivial_update_") for n in floor_names) == updates
    np.testing.assert_array_equal(q_floor, q_idc)


def test_actuation_source_is_the_torque_sum():
    """The tick is timed on the port that drives the plant's actuation: the torque limiter."""
    built = build_scenario(load_scenario("case3"))
    port = _actuation_source(built)
    assert port.get_system().get_name() == "limiter"


def test_bench_case_reports_a_ratio():
    """A short bench of Case III gives positive CPU times, their ratio and a tick."""
    b = bench_case("case3", duration=0.2, repeats=1)
    assert b.cpu_s > 0 and b.idc_cpu_s > 0
    assert b.cpu_ratio_vs_idc == pytest.approx(b.cpu_s / b.idc_cpu_s, rel=0.05)
    assert 0 < b.tick_us_median <= b.tick_us_p99
    assert b.python_systems >= 10 and b.floor_ratio_vs_idc > 0


@pytest.mark.parametrize("count", [1, len(LEVEL_ROWS)])
def test_levels_scenario_builds(count):
    """The levels bench stacks 1..6 independent one-dimensional levels on the LWR."""
    built = build_scenario(levels_scenario(count))
    assert len([k for k in built.systems if k.startswith("level_")]) == count
    assert np.all(np.isfinite(tick_at_states(built, samples=20)))


def test_tick_covers_every_controller_update():
    """The tick times the update of every controller system that has one — the singularity
    monitor's unrestricted update included — and the observer's step, not its initialization
    (the context's initialization events run first)."""
    from drake_prioctl.bench import _controller_updates

    built = build_scenario(load_scenario("case3"))
    ctx = built.diagram.CreateDefaultContext()
    names = {system.get_name() for system, _, _ in _controller_updates(built, ctx)}
    assert {"observer", "limiter", "supervisor", "singularity"} <= names
    monitor = built.systems["singularity"]
    monitor_ctx = monitor.GetMyContextFromRoot(ctx)
    scratch = monitor.CreateDefaultContext()
    monitor.CalcForcedUnrestrictedUpdate(monitor_ctx, scratch.get_mutable_state())
    # The forced event is the periodic update: the same discrete state comes out.
    periodic = monitor.CreateDefaultContext()
    monitor._update(monitor_ctx, periodic.get_mutable_state())
    np.testing.assert_array_equal(
        scratch.get_discrete_state_vector().value(), periodic.get_discrete_state_vector().value()
    )
    observer = built.systems["observer"]
    memory = observer.GetMyContextFromRoot(initialized_context(built))
    memory = memory.get_discrete_state_vector().value()
    assert memory[0] == 1.0  # initialized: the timed update is the observer's step
