"""`drake-prioctl bench`: the controller's cost, measured against Drake's C++ controller.

Speed is quoted as a ratio measured in one process, so that it carries from one machine to
another: the CPU time of a whole run of a case under our controller–observer, divided by the CPU
time of the same plant, scene and pushes under Drake's C++ `InverseDynamicsController` (the
`joint_pd_id` baseline with joint gains K_p = 900, K_d = 60, holding one configuration). The two
runs alternate, `repeats` times, and the smallest time of each is kept (the least disturbed by
the rest of the machine).

- For a case with contact (Case I) the C++ controller holds the configuration where our run
  ends, pressing the panel, so that both runs carry the same contact.
- Both runs are bare: no logging monitor, no Meshcat. The tick (`tick_at_states`) is the whole
  controller's work for one step, without the plant's: the torque that drives the plant and every
  controller system's periodic update, timed at seeded states near q_initial, each from a cold
  cache.
- The floor (`floor_diagram`): the C++ reference run again, plus as many trivial Python
  LeafSystems as our diagram has (each reads the state and outputs a zero torque; those of ours
  with a per-tick update get a trivial update too). Its ratio to the reference is what the
  design — each concern a separate Python LeafSystem — costs before any of them does work: no
  kernel can take `cpu_ratio_vs_idc` below it.
- `levels_benchmark` times one tick at fresh states for 1..N one-dimensional position levels,
  to show how the cost grows per level.

Imports run one way: cli → bench → builder / run.
"""

import copy
import dataclasses
import json
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder

from drake_prioctl.baselines.diagram import BaselineController
from drake_prioctl.baselines.joint_pd_id import JointPdInverseDynamics
from drake_prioctl.builder import (
    BuiltScenario,
    add_joint_friction,
    add_pushes,
    add_scenario_scene,
    build_scenario,
)
from drake_prioctl.controller.diagram import PrioritizedController
from drake_prioctl.controller.singularity import SingularityMonitor
from drake_prioctl.models import make_model_plant
from drake_prioctl.run import simulate
from drake_prioctl.scenario_world import SensingConfig
from drake_prioctl.scenarios import LevelConfig, Scenario, TaskConfig, load_scenario, resolved
from drake_prioctl.world.station import SimulatedRobot

CONTROLLERS = (PrioritizedController, BaselineController)

IDC_KP = 900.0  # [1/s^2]
IDC_KD = 60.0  # [1/s]


def _actuation_source(built: BuiltScenario):
    """The output port that drives the plant's actuation input, whatever system it is: a
    system of the robot's (a delay line), else the controller's command (`command_source`,
    the leaf port behind its exported `torque_commanded`)."""
    target = (built.plant, built.plant.get_actuation_input_port().get_index())
    for (system, index), (source, out) in built.station.connection_map().items():
        if system is target[0] and index == target[1]:
            return source.get_output_port(out)
    return built.controller.command_source


def _reference_scene(builder: DiagramBuilder, s: Scenario, q_hold: np.ndarray):
    """The scene and pushes of the resolved `s` under Drake's C++ InverseDynamicsController
    holding `q_hold`, its torque not yet connected: (plant, controller)."""
    # The same simulated robot as ours: its robot_errors and joint friction included.
    plant, _ = add_scenario_scene(builder, s)
    add_joint_friction(builder, plant, s, {})
    idc = builder.AddNamedSystem(
        "controller",
        JointPdInverseDynamics(
            plant=make_model_plant(robot=s.robot, time_step=s.time_step, tool=s.tool),
            q_desired=q_hold,
            kp=IDC_KP,
            kd=IDC_KD,
        ),
    )
    add_pushes(builder, plant, s)
    builder.Connect(plant.get_state_output_port(), idc.GetInputPort("state_estimated"))
    return plant, idc


def idc_diagram(scenario: Scenario, q_hold: np.ndarray):
    """The scene and pushes of `scenario` under Drake's C++ InverseDynamicsController holding
    `q_hold`: (diagram, plant). Its model is a contact-free plant of the robot and tool."""
    builder = DiagramBuilder()
    plant, idc = _reference_scene(builder, resolved(scenario), q_hold)
    builder.Connect(
        idc.GetOutputPort("generalized_force_commanded"), plant.get_actuation_input_port()
    )
    return builder.Build(), plant


class _TrivialOutput(LeafSystem):
    """A Python LeafSystem that reads the state and outputs a zero torque: what the framework
    charges for one evaluated Python output port, with none of the controller's work."""

    def __init__(self, nx: int, nv: int):
        super().__init__()
        self._state = self.DeclareVectorInputPort("state", nx)
        self._zero = np.zeros(nv)
        self.DeclareVectorOutputPort("generalized_force", nv, self._calc)

    def _calc(self, context, output) -> None:
        self._state.Eval(context)
        output.SetFromVector(self._zero)


class _TrivialUpdate(LeafSystem):
    """A Python LeafSystem whose periodic update stores the state: what the framework charges
    for one Python periodic discrete update."""

    def __init__(self, nx: int, period: float):
        super().__init__()
        self._state = self.DeclareVectorInputPort("state", nx)
        self._x = self.DeclareDiscreteState(nx)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _update(self, context, discrete_state) -> None:
        discrete_state.set_value(self._x, self._state.Eval(context))


def _updates_each_tick(system) -> bool:
    """Whether `system` has a per-tick update: a periodic discrete one, or the singularity
    monitor's unrestricted one."""
    return system.GetUniquePeriodicDiscreteUpdateAttribute() is not None or isinstance(
        system, SingularityMonitor
    )


def _diagrams(diagram: Diagram) -> list[Diagram]:
    """The robot and the controller, the sub-diagrams of `diagram` that hold our systems."""
    return [s for s in diagram.GetSystems() if isinstance(s, (SimulatedRobot, *CONTROLLERS))]


def _leaf_systems(diagram: Diagram) -> list:
    """The systems of `diagram`, those of the robot and the controller diagrams included."""
    out = []
    for system in diagram.GetSystems():
        out += system.GetSystems() if system in _diagrams(diagram) else [system]
    return out


def python_systems(built: BuiltScenario) -> tuple[int, int]:
    """(Python systems, those of them with a per-tick update) in our diagram, the push source
    excepted (the reference diagram has it too)."""
    systems = updates = 0
    for system in _leaf_systems(built.diagram):
        if system.get_name() == "pushes" or not type(system).__module__.startswith("drake_prioctl"):
            continue
        systems += 1
        updates += _updates_each_tick(system)
    return systems, updates


def floor_diagram(scenario: Scenario, q_hold: np.ndarray, systems: int, updates: int):
    """The C++ reference diagram plus `systems` trivial Python systems whose zero torques join
    its command, and `updates` trivial periodic updates: the CPU that a design of that many
    Python LeafSystems pays before doing any work. (diagram, plant)."""
    s = resolved(scenario)
    builder = DiagramBuilder()
    plant, idc = _reference_scene(builder, s, q_hold)
    nx, nv = plant.num_positions() + plant.num_velocities(), plant.num_velocities()
    total = builder.AddNamedSystem("torque_sum", Adder(systems + 1, nv))
    builder.Connect(idc.GetOutputPort("generalized_force_commanded"), total.get_input_port(0))
    for i in range(systems):
        trivial = builder.AddNamedSystem(f"trivial_output_{i}", _TrivialOutput(nx, nv))
        builder.Connect(plant.get_state_output_port(), trivial.get_input_port())
        builder.Connect(trivial.get_output_port(), total.get_input_port(i + 1))
    for i in range(updates):
        trivial = builder.AddNamedSystem(f"trivial_update_{i}", _TrivialUpdate(nx, s.time_step))
        builder.Connect(plant.get_state_output_port(), trivial.get_input_port())
    builder.Connect(total.get_output_port(), plant.get_actuation_input_port())
    return builder.Build(), plant


def _timed_run(diagram, plant, q0, duration: float) -> float:
    """CPU seconds of one run of `diagram` from rest at q0."""
    simulator = Simulator(diagram)
    ctx = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    plant.SetPositions(ctx, q0)
    plant.SetVelocities(ctx, np.zeros(plant.num_velocities()))
    simulator.Initialize()
    t0 = time.process_time()
    simulator.AdvanceTo(duration)
    return time.process_time() - t0


@dataclasses.dataclass
class CaseBench:
    """The bench of one case; times in µs, CPU in s."""

    scenario: str
    duration_s: float
    cpu_s: float
    idc_cpu_s: float
    cpu_ratio_vs_idc: float
    python_systems: int
    floor_ratio_vs_idc: float
    tick_us_median: float
    tick_us_p99: float
    real_time_factor: float


def bench_case(name: str, *, duration: float | None = None, repeats: int = 2) -> CaseBench:
    """Bench one shipped case (or scenario file) against the C++ InverseDynamicsController."""
    scenario = load_scenario(name)
    if duration is not None:
        scenario.duration = float(duration)
    s = resolved(scenario)
    q0 = np.asarray(s.q_initial)
    q_hold = q0
    if s.environment:  # hold where our run presses, so that both carry the same contact
        _, log = simulate(s, figures=False, replay=False)
        q_hold = log["q"][-1]
    ours, idc, floor = [], [], []
    for _ in range(max(1, int(repeats))):
        built = build_scenario(s)
        counts = python_systems(built)
        ours.append(_timed_run(built.diagram, built.plant, q0, s.duration))
        diagram, plant = idc_diagram(s, q_hold)
        idc.append(_timed_run(diagram, plant, q0, s.duration))
        diagram, plant = floor_diagram(s, q_hold, *counts)
        floor.append(_timed_run(diagram, plant, q0, s.duration))
    # The tick is timed on the plant's true state: with sampled sensing the controller would
    # read a held measurement that a new plant state does not invalidate.
    ideal = copy.deepcopy(s)
    ideal.sensing = SensingConfig()
    ticks = tick_at_states(build_scenario(ideal), samples=500)
    cpu, cpu_idc = min(ours), min(idc)
    return CaseBench(
        scenario=s.name,
        duration_s=s.duration,
        cpu_s=round(cpu, 3),
        idc_cpu_s=round(cpu_idc, 3),
        cpu_ratio_vs_idc=round(cpu / cpu_idc, 2),
        python_systems=counts[0],
        floor_ratio_vs_idc=round(min(floor) / cpu_idc, 2),
        tick_us_median=round(float(np.median(ticks)), 1),
        tick_us_p99=round(float(np.percentile(ticks, 99)), 1),
        real_time_factor=round(s.duration / cpu, 3),
    )


#: One-dimensional position rows for the levels bench, in order: (frame, axis).
LEVEL_ROWS = (
    ("flange", "x"),
    ("flange", "y"),
    ("flange", "z"),
    ("wrist", "x"),
    ("wrist", "y"),
    ("lwr_4_link", "y"),
)


def levels_scenario(count: int) -> Scenario:
    """Case III's robot and null space with `count` one-dimensional position levels (1..6)."""
    if not 1 <= count <= len(LEVEL_ROWS):
        raise ValueError(f"--levels: got {count}, expected 1..{len(LEVEL_ROWS)}")
    s = load_scenario("case3")
    s.name = f"levels_{count}"
    s.pushes = []
    s.levels = [
        LevelConfig(
            tasks=[TaskConfig(name=f"{frame}_{axis}", kind="position", frame=frame, axes=axis)]
        )
        for frame, axis in LEVEL_ROWS[:count]
    ]
    return s


def _controller_updates(built: BuiltScenario, root) -> list:
    """(update, system, context) of every controller system's per-tick update, the plant
    excepted: the periodic discrete ones (the observer, the force integrals, the limiter, the
    supervisor, the sensing path ...) and the singularity monitor's unrestricted one, which
    it also declares as a forced event so that it can be timed here."""
    out = []
    for system in _leaf_systems(built.diagram):
        if system is built.plant or not _updates_each_tick(system):
            continue
        ctx = system.GetMyContextFromRoot(root)
        if system.GetUniquePeriodicDiscreteUpdateAttribute() is not None:
            out.append((system, ctx, None))
        else:
            out.append((system, ctx, system.CreateDefaultContext()))  # receives the update
    return out


def initialized_context(built: BuiltScenario):
    """A context of the diagram at rest at q_initial after its initialization events, as a
    simulation starts: the observer holds p(0), so its update is its step."""
    ctx = built.diagram.CreateDefaultContext()
    built.plant.SetPositions(
        built.plant.GetMyMutableContextFromRoot(ctx), np.asarray(built.scenario.q_initial)
    )
    built.diagram.ExecuteInitializationEvents(ctx)
    return ctx


def tick_at_states(built: BuiltScenario, samples: int = 400, seed: int = 0) -> np.ndarray:
    """Times [µs] of one whole controller tick at seeded random states near q_initial: the
    torque that drives the plant, then every controller system's update (observer, force
    integral, limiter, supervisor, singularity monitor, sensing), each tick starting cold from
    a new state — the controller's share of a step, without the plant's.

    The context's initialization events run first, as in a simulation: without them the
    observer would time its initialization instead of its step. Each tick is timed in CPU time
    of this thread (`time.thread_time`, like the runs' `process_time`): on a shared machine a
    wall-clock tick also counts the time the process waited for a core, which made the p99
    a measure of the other processes."""
    ctx = initialized_context(built)
    plant_ctx = built.plant.GetMyMutableContextFromRoot(ctx)
    q0 = np.asarray(built.scenario.q_initial)
    port = _actuation_source(built)
    port_ctx = port.get_system().GetMyContextFromRoot(ctx)
    updates = _controller_updates(built, ctx)
    rng = np.random.default_rng(seed)
    times = []
    for _ in range(samples):
        x = np.r_[q0 + 0.05 * rng.standard_normal(q0.size), 0.2 * rng.standard_normal(q0.size)]
        built.plant.SetPositionsAndVelocities(plant_ctx, x)
        t0 = time.thread_time()
        port.Eval(port_ctx)
        for system, system_ctx, scratch in updates:
            if scratch is None:
                system.EvalUniquePeriodicDiscreteUpdate(system_ctx)
            else:
                system.CalcForcedUnrestrictedUpdate(system_ctx, scratch.get_mutable_state())
        times.append(time.thread_time() - t0)
    return np.asarray(times[10:]) * 1e6


def levels_benchmark(max_levels: int, samples: int = 400) -> dict:
    """Tick median and p99 for 1..max_levels one-dimensional levels, and the cost per level
    (least-squares slope of the medians)."""
    rows = []
    for count in range(1, max_levels + 1):
        ticks = tick_at_states(build_scenario(levels_scenario(count)), samples)
        rows.append(
            {
                "levels": count,
                "tick_us_median": round(float(np.median(ticks)), 1),
                "tick_us_p99": round(float(np.percentile(ticks, 99)), 1),
            }
        )
    slope = 0.0
    if len(rows) >= 2:
        x = np.array([r["levels"] for r in rows], dtype=float)
        y = np.array([r["tick_us_median"] for r in rows])
        slope = float(np.polyfit(x, y, 1)[0])
    return {"levels": rows, "us_per_level": round(slope, 1)}


def contact_estimator_cost(samples: int = 20, seed: int = 0) -> dict:
    """The ContactEstimator's update on the LWR at q_d for exact residuals of surface pushes on
    links 3–7 (its default settings), in CPU time: the median update per link [µs] and, over
    all, the median, p99 and the cost per 1 ms tick at its default period (the update / the
    ticks between updates)."""
    from pydrake.multibody.tree import JacobianWrtVariable

    from drake_prioctl.controller.contact import ContactEstimator
    from drake_prioctl.models import PAPER_Q, make_model_plant
    from drake_prioctl.scenarios import ContactEstimationConfig

    config = ContactEstimationConfig(enabled=True)
    plant = make_model_plant(robot="lwr4plus")
    estimator = ContactEstimator(plant=plant, robot="lwr4plus", config=config)
    ctx = plant.CreateDefaultContext()
    q = np.asarray(PAPER_Q)
    plant.SetPositions(ctx, q)
    world = plant.world_frame()
    rng = np.random.default_rng(seed)
    per_link, every = {}, []
    for k in range(3, 8):
        body = plant.GetBodyByName(estimator.links[k - 1])
        surface = estimator._surfaces[k - 1]
        times = []
        for _ in range(samples):
            i = rng.integers(len(surface.points_B))
            R = body.EvalPoseInWorld(ctx).rotation().matrix()
            f = -(R @ surface.normals_B[i]) * 20.0 + rng.normal(scale=5.0, size=3)
            Jv = plant.CalcJacobianTranslationalVelocity(
                ctx, JacobianWrtVariable.kV, body.body_frame(), surface.points_B[i], world, world
            )
            r = Jv.T @ f
            # CPU time: on a shared machine the wall clock holds the other jobs' time too.
            t0 = time.process_time()
            estimator.estimate(r, q)
            times.append(time.process_time() - t0)
        per_link[estimator.links[k - 1]] = round(float(np.median(times)) * 1e6)
        every += times
    ticks = round(config.period / 1e-3)
    return {
        "update_us_by_link": per_link,
        "update_us_median": round(float(np.median(every)) * 1e6),
        "update_us_p99": round(float(np.percentile(every, 99)) * 1e6),
        "period_s": config.period,
        "per_tick_us": round(float(np.median(every)) * 1e6 / ticks, 1),
    }


def format_contact(c: dict) -> str:
    return (
        f"contact estimator (links 3-7, off by default): update median {c['update_us_median']} us "
        "CPU, "
        f"p99 {c['update_us_p99']} us, every {c['period_s'] * 1e3:g} ms: {c['per_tick_us']} us "
        f"per 1 ms tick; by link {c['update_us_by_link']}"
    )


def format_case(b: CaseBench) -> str:
    return (
        f"{b.scenario}: cpu_ratio_vs_idc {b.cpu_ratio_vs_idc:.2f} ({b.cpu_s:.2f} s vs "
        f"{b.idc_cpu_s:.2f} s CPU for {b.duration_s:g} s), tick median {b.tick_us_median:.0f} us, "
        f"p99 {b.tick_us_p99:.0f} us, real-time factor {b.real_time_factor:.2f}; "
        f"{b.python_systems} Python systems alone: ratio {b.floor_ratio_vs_idc:.2f}"
    )


def write_json(path, data) -> None:
    with open(path, "w") as f:
        json.dump(data, f, indent=2)
        f.write("\n")
