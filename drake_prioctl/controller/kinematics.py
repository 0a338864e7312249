"""One owner of each tick's task kinematics: `StackKinematics` evaluates every task of a stack
on one plant Context, sharing what tasks on the same frame share, into `TaskKinematics` records
that the tasks then read (error, command) and the hierarchy stacks (J_i, J̇_i q̇).
"""

import dataclasses

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import Context

from drake_prioctl.fast.records import record


def axis_selection(rows: np.ndarray):
    """`rows` (world axes, increasing) as an index of the same entries: a slice when they are
    contiguous — a view instead of a fancy-index copy, the same values — else `rows`."""
    if rows.size and np.array_equal(rows, np.arange(rows[0], rows[0] + rows.size)):
        return slice(int(rows[0]), int(rows[0]) + rows.size)
    return rows


@dataclasses.dataclass(frozen=True)
class TaskKinematics:
    """What a task reads of the robot at one tick.

    Args:
        p_WP: position of the task point in world (for orientation tasks, the frame origin).
        R_WF: orientation of the task frame in world, a 3×3 matrix.
        J: task Jacobian J_i, (k, nv).
        bias: J̇_i q̇, (k,).
        value: x itself, for a task whose value is not a frame's pose (a task of one's own,
            e.g. a joint angle); None for the tasks on frames.

    Plain arrays rather than a RigidTransform: this is built several times per tick, and each
    call through the pydrake transform-times-point wrapper is slow next to the arithmetic.
    """

    p_WP: np.ndarray  # (3,)
    R_WF: np.ndarray  # (3, 3)
    J: np.ndarray  # (k, nv)
    bias: np.ndarray  # (k,)
    value: np.ndarray | None = None


class StackKinematics:
    """The kinematics of every task of levels 1..l−1 at one context, each frame queried once.

    `TaskHierarchy` needs, per tick, each task's TaskKinematics at x and the stacked Jacobian
    J_i of each level at x ± ε q̇ (for J̇_i). Asking every task for its own would query Drake
    once per task; here the tasks are grouped at construction:

    - tasks on one frame and point (e.g. Case I's tip force and tip position, or a position of
      a frame's origin and its orientation) share one Jacobian query, a spatial one when both
      angular and translational rows are needed; each frame's pose is asked once;
    - the bias J̇_i q̇ is queried only for the first `bias_levels` levels (one by default): the
      hierarchy uses Drake's J̇_1 q̇ on level 1, while below it J̄̇_i q̇ comes from eqs 6–11
      differentiated, so the tasks of lower levels get `bias=None`.

    The values are those of each task's own `kinematics` and `jacobian` (the same Drake
    quantities; rows of a spatial query equal the translational or angular query's).

    Args:
        plant: the finalized plant the tasks were made for.
        levels: task levels, highest priority first; each a sequence of tasks.
        bias_levels: how many levels, from the first, get their bias J̇ q̇.
        derivatives: whether the reader also needs J̇_i (several levels): `ArmDynamicsSystem`
            reads this to compute them with Ṁ.
    """

    def __init__(self, *, plant: MultibodyPlant, levels, bias_levels: int = 1, derivatives=False):
        self.levels = tuple(tuple(level) for level in levels)
        self.derivatives = bool(derivatives)
        self._world = plant.world_frame()
        frames: dict[int, int] = {}  # frame index → its slot in the poses
        self._frames = []
        groups: dict[tuple, dict] = {}  # (frame index, point) → what it needs
        placed = []  # per level, per task: (group key, kind)
        for i, level in enumerate(self.levels):
            row = []
            for task in level:
                query = task.frame_query()
                if query is None:  # a task with its own kinematics: a group of its own
                    key = ("own", id(task))
                    groups[key] = {"frame": task, "point": None, "parts": {"own"}, "bias": set()}
                    row.append((key, "own", None, np.arange(task.dim)))
                    continue
                frame, point, part, rows = query
                point = tuple(float(p) for p in point)
                key = (int(frame.index()), point)
                if key[0] not in frames:
                    frames[key[0]] = len(self._frames)
                    self._frames.append(frame)
                g = groups.setdefault(
                    key, {"frame": frame, "point": np.array(point), "parts": set(), "bias": set()}
                )
                g["parts"].add(part)
                if i < bias_levels:
                    g["bias"].add(part)
                row.append((key, part, np.array(point), np.asarray(rows)))
            placed.append(row)
        # Each group's Jacobian block has rows [ω; v] when both are asked, else the one asked.
        self._groups, offset = [], {}
        for key, g in groups.items():
            parts = ("angular", "translational") if len(g["parts"]) == 2 else tuple(g["parts"])
            offset[key] = {part: 3 * k for k, part in enumerate(parts)}
            self._groups.append((g["frame"], g["point"], parts, tuple(sorted(g["bias"]))))
        #: Jacobian queries per context (one per distinct frame and point).
        self.num_queries = len(self._groups)
        keys = list(groups)
        # Per level: J_i as pieces (group, rows of its block), consecutive tasks of one group
        # merged, rows a slice where contiguous (None: the whole block, no copy); and per task
        # its rows in J_i (None: all), its frame's pose slot, its group, the part of its bias (or
        # None) and whether its point is off the frame's origin.
        self._pieces, self._tasks = [], []
        for i, (level, row) in enumerate(zip(self.levels, placed, strict=True)):
            pieces, tasks, a = [], [], 0
            for task, (key, part, point, own) in zip(level, row, strict=True):
                group = keys.index(key)
                rows = offset[key][part] + own
                if pieces and pieces[-1][0] == group:
                    pieces[-1] = (group, np.concatenate([pieces[-1][1], rows]))
                else:
                    pieces.append((group, rows))
                part_bias = part if i < bias_levels else None
                off_origin = part == "translational" and bool(np.any(point != 0.0))
                own_rows = slice(a, a + task.dim) if len(level) > 1 else None  # None: all of J_i
                axes = axis_selection(own) if part == "translational" else None
                pose = frames[key[0]] if part != "own" else None
                tasks.append((task, own_rows, pose, group, part_bias, off_origin, axes, point))
                a += task.dim
            self._pieces.append(tuple((g, self._rows(g, r)) for g, r in pieces))
            self._tasks.append(tasks)

    def _rows(self, group: int, rows: np.ndarray):
        """`rows` of a group's block as None (all of it), a slice (contiguous) or the array."""
        frame, _, parts, _ = self._groups[group]
        size = frame.dim if parts == ("own",) else 3 * len(parts)
        if rows.size == size and np.array_equal(rows, np.arange(size)):
            return None
        return axis_selection(rows)

    def _group_jacobian(self, plant: MultibodyPlant, context: Context, group) -> np.ndarray:
        frame, point, parts, _ = group
        if parts == ("own",):  # `frame` is the task itself
            return frame.jacobian(plant, context)
        w, kV = self._world, JacobianWrtVariable.kV
        if len(parts) == 2:
            return plant.CalcJacobianSpatialVelocity(context, kV, frame, point, w, w)
        if parts[0] == "angular":
            return plant.CalcJacobianAngularVelocity(context, kV, frame, w, w)
        return plant.CalcJacobianTranslationalVelocity(context, kV, frame, point, w, w)

    def blocks(self, plant: MultibodyPlant, context: Context) -> list[np.ndarray]:
        """The Jacobian of each frame and point the tasks use, (3 or 6, nv) each: one query
        each. `levels_of` takes the levels' J_i from them (or their J̇_i from their
        derivatives: a difference of blocks, then rows, is the same as rows, then difference)."""
        return [self._group_jacobian(plant, context, g) for g in self._groups]

    def jacobians(self, plant: MultibodyPlant, context: Context) -> list[np.ndarray]:
        """J_i of each level, (n_i, nv) each: one Jacobian query per frame and point."""
        return self.levels_of(self.blocks(plant, context))

    def levels_of(self, blocks: list[np.ndarray]) -> list[np.ndarray]:
        """Each level's rows of `blocks` (as `blocks` gives them), (n_i, nv) each, C-ordered
        like a stack of the tasks' own Jacobians (Drake returns column-major arrays)."""
        out = []
        for pieces in self._pieces:
            if len(pieces) == 1:  # the usual case: J_i is (rows of) one block
                g, rows = pieces[0]
                out.append(np.ascontiguousarray(blocks[g] if rows is None else blocks[g][rows]))
            else:
                parts = [blocks[g] if r is None else blocks[g][r] for g, r in pieces]
                out.append(np.ascontiguousarray(np.concatenate(parts)))  # F-ordered if all are
        return out

    def _group_bias(self, plant: MultibodyPlant, context: Context, group) -> dict:
        frame, point, _, bias = group
        if not bias:
            return {}
        w, kV = self._world, JacobianWrtVariable.kV
        if bias == ("translational",):
            a = plant.CalcBiasTranslationalAcceleration(context, kV, frame, point, w, w)
            return {"translational": a.reshape(-1)}
        a = plant.CalcBiasSpatialAcceleration(context, kV, frame, point, w, w)
        return {"angular": a.rotational(), "translational": a.translational()}

    def kinematics(self, plant: MultibodyPlant, context: Context):
        """(J_i of each level, each level's TaskKinematics per task) at `context`; a task's J is
        its rows of J_i, its bias None below the first `bias_levels` levels."""
        jacobians = self.jacobians(plant, context)
        poses = []
        for frame in self._frames:
            X = frame.CalcPoseInWorld(context)
            poses.append((X.rotation().matrix(), X.translation()))
        biases = [self._group_bias(plant, context, g) for g in self._groups]
        out = []
        for J, tasks in zip(jacobians, self._tasks, strict=True):
            level = []
            for task, rows, pose, group, part, off_origin, axes, point in tasks:
                J_task = J if rows is None else J[rows]
                if pose is None:  # a task with its own kinematics
                    own = task.kinematics(plant, context)
                    bias = own.bias if part is not None else None
                    level.append(dataclasses.replace(own, J=J_task, bias=bias))
                    continue
                R_WF, p_WF = poses[pose]
                p_WP = R_WF @ point + p_WF if off_origin else p_WF  # P at the origin: p_WF
                bias = biases[group][part] if part is not None else None
                if part == "translational":
                    bias = bias[axes]
                level.append(  # TaskKinematics(...), built faster
                    record(TaskKinematics, p_WP=p_WP, R_WF=R_WF, J=J_task, bias=bias, value=None)
                )
            out.append(tuple(level))
        return jacobians, tuple(out)
