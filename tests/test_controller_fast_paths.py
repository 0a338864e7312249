"""The controller systems' per-tick shortcuts give exactly what the general functions give."""

import dataclasses

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from drake_prioctl.controller.dynamics import ArmDynamicsSystem
from drake_prioctl.controller.hierarchy_system import TaskHierarchy
from drake_prioctl.controller.task_level import TaskLevelController, saturated_command
from drake_prioctl.controller.tasks import OrientationTask, PositionTask
from drake_prioctl.models import PAPER_Q, add_robot


@pytest.fixture(scope="module")
def lwr():
    plant = MultibodyPlant(1e-3)
    add_robot(plant, "lwr4plus")
    plant.Finalize()
    return plant


def _snapshots(plant, levels, count=4, seed=3):
    hierarchy = TaskHierarchy(plant=plant, levels=levels, q_reference=PAPER_Q)
    dynamics = ArmDynamicsSystem(plant=plant, stack=hierarchy.stack)
    rng = np.random.default_rng(seed)
    for _ in range(count):
        x = np.r_[np.asarray(PAPER_Q) + 0.1 * rng.standard_normal(7), rng.standard_normal(7)]
        yield hierarchy.compute(dynamics.compute(x))


@pytest.mark.parametrize("v_max", [0.0, 0.05, 50.0])
def test_level_command_is_saturated_command_of_each_task_bit_for_bit(lwr, v_max):
    """A level's ẍ_c with speed and acceleration bounds (its kp/kd computed once, a single
    task's rows taken whole) equals `saturated_command` of each task, concatenated, bit for
    bit: bounds active (0.05 m/s, 1 m/s²) and not (50), position slowed by σ/slow_sigma,
    orientation not slowed; without bounds (0) each task's own command; one task and two per
    level."""
    position = PositionTask(
        plant=lwr, name="p", frame="lwr_7_link", axes="xz", target=[0.3, 0.1, 0.6], kp=[90, 40]
    )
    orientation = OrientationTask(plant=lwr, name="o", frame="lwr_7_link", target=np.eye(3))
    wrist = PositionTask(plant=lwr, name="w", frame="lwr_4_link", axes="y", target=[0, 0.1, 0])
    levels = [[position, orientation], [wrist]]
    a_max = 1.0 if v_max else 0.0
    controllers = [
        TaskLevelController(
            level=i,
            tasks=tasks,
            num_velocities=7,
            max_velocity=v_max,
            max_acceleration=a_max,
            max_angular_velocity=2 * v_max,
            max_angular_acceleration=2 * a_max,
            slow_sigma=2.0,  # σ ≤ 1 < 2: the position speed bound is always scaled here
        )
        for i, tasks in enumerate(levels)
    ]
    for snap in _snapshots(lwr, levels):
        for i, (controller, tasks) in enumerate(zip(controllers, levels, strict=True)):
            sigma = snap.hierarchy.levels[i].sigma
            slow = min(1.0, max(sigma / 2.0, 0.2))
            want, start = [], 0
            for task, kin in zip(tasks, snap.kinematics[i], strict=True):
                xd = snap.xdot_bar[i][start : start + task.dim]
                start += task.dim
                position_task = task.kind == "position"
                bound = v_max * slow if position_task else 2 * v_max
                limit = a_max if position_task else 2 * a_max
                if v_max == 0.0:  # no bounds: the task's own eq 24 / 25
                    want.append(task.command(kin, xd))
                else:
                    e = task.error(kin)
                    want.append(saturated_command(task.kp, task.kd, e, xd, bound, limit))
            got = controller.command(snap)
            assert np.array_equal(got, np.concatenate(want))


def test_records_built_per_tick_are_their_dataclass_with_every_field(lwr):
    """The ArmDynamics, TaskKinematics, Levels and HierarchySnapshot a tick builds with
    `fast.records.record` (no generated __init__) are instances of their dataclass holding
    exactly its fields, equal to what the constructor builds from the same values, and still
    frozen."""
    position = PositionTask(plant=lwr, name="p", frame="lwr_7_link", target=[0.3, 0.1, 0.6])
    wrist = PositionTask(plant=lwr, name="w", frame="lwr_4_link", axes="y", target=[0, 0.1, 0])
    snap = next(_snapshots(lwr, [[position], [wrist]], count=1))
    built = [snap, snap.dynamics, snap.kinematics[0][0], snap.kinematics[1][0]]
    built += list(snap.hierarchy.levels)
    for obj in built:
        cls = type(obj)
        names = {f.name for f in dataclasses.fields(cls)}
        assert set(vars(obj)) == names, cls.__name__
        twin = cls(**{name: getattr(obj, name) for name in names})
        assert all(getattr(twin, name) is getattr(obj, name) for name in names)
        with pytest.raises(dataclasses.FrozenInstanceError):
            obj.__setattr__(next(iter(names)), None)
