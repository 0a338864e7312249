"""The set-up part of the pre-flight check: reach, conditioning, joint-limit margins and the
torque that holding the targets takes."""

from __future__ import annotations

import numpy as np

from drake_prioctl.check.arm import Arm, Pose
from drake_prioctl.check.report import Item
from drake_prioctl.controller.force_task import ForceTask
from drake_prioctl.controller.tasks import PositionTask

#: A target farther than this fraction of the reach stretches the arm toward a singularity.
NEAR_REACH = 0.95


def setup_items(arm: Arm, poses: list[Pose], residual: tuple[str, float]) -> list[Item]:
    """Reach at each position target, each level's relative σ at every pose, the joint-limit
    margins and the holding torque at the targets against the effort limits."""
    s = arm.scenario
    items: list[Item] = []
    for i, level in enumerate(arm.levels):
        for j, task in enumerate(level):
            if not isinstance(task, PositionTask) or not s.levels[i].tasks[j].target:
                continue
            ratio = arm.reach(task)
            items.append(
                Item(
                    "set-up",
                    task.name,
                    f"reach, {task.axes}",
                    continuous=f"{ratio:.3f} of it",
                    bound=f"<= {NEAR_REACH:g}",
                    status="ok" if ratio <= NEAR_REACH else "warn",
                )
            )
    start = s.hierarchy.singular_start
    for pose in poses:
        low = min(pose.sigma)
        which = int(np.argmin(pose.sigma)) + 1
        items.append(
            Item(
                "set-up",
                "relative σ",
                f"per level, {pose.label}",
                continuous=", ".join(f"{x:.3f}" for x in pose.sigma),
                bound=f"> {start:g}" if start > 0 else "",
                status="warn" if start > 0 and low < start else "ok",
                field="" if low >= start else f"level {which}",
            )
        )
    for i in range(len(arm.levels)):
        if all(pose.sigma[i] < 1e-9 for pose in poses):  # dependent rows, not a singular pose
            items.append(
                Item(
                    "set-up",
                    f"level {i + 1}",
                    "rank at every pose",
                    continuous="rank-deficient",
                    bound="> 0",
                    status="FAIL",
                    field=f"levels[{i}]",
                    value=[t.name for t in arm.levels[i]],
                    expected="tasks whose rows are independent of each other and of the levels "
                    "above (this level has no rank at q_initial nor at the targets)",
                )
            )
    if len(poses) > 1 and residual[1] > 1e-4:
        items.append(
            Item(
                "set-up",
                "targets",
                "all held at once",
                continuous=f"{residual[0]} stays {residual[1]:.3g} off",
                bound="< 1e-4",
                status="warn",
            )
        )
    margin = s.limits.joint_margin if s.limits.enabled else 0.0
    configurations = [("q_initial", poses[0].q), ("nullspace.q_desired", s.nullspace.q_desired)]
    configurations += [(p.label, p.q) for p in poses[1:]]
    for label, q in configurations:
        q = np.asarray(q, dtype=float)
        room = np.minimum(q - arm.lower, arm.upper - q)
        k = int(np.argmin(room))
        items.append(
            Item(
                "set-up",
                "joint limits",
                f"closest, {label}",
                continuous=f"joint {k + 1}: {np.degrees(room[k]):.1f}°",
                bound=f"> {np.degrees(margin):.1f}°" if margin else "> 0",
                status="warn" if room[k] < margin else "ok",
            )
        )
    target = poses[-1]
    total, per_level = arm.holding_torque(target)
    use = np.abs(total) / arm.effort
    k = int(np.argmax(use))
    item = Item(
        "set-up",
        "torque headroom",
        f"g + J_fᵀf_d, {target.label}",
        continuous=f"joint {k + 1}: {use[k]:.2f} of limit",
        bound="< 1",
        status="ok" if use[k] < 1.0 else "FAIL",
    )
    if item.status == "FAIL":
        item.field, item.value = "limits.effort", s.limits.effort or arm.effort.tolist()
        item.expected = (
            f"limits that hold the arm at {target.label}: joint {k + 1} needs "
            f"{abs(total[k]):.1f} Nm of its {arm.effort[k]:.1f} Nm"
        )
    items.append(item)
    if s.limits.enabled and s.limits.term_bound:
        share = (arm.effort - np.abs(target.gravity)) / (len(arm.levels) + 1)
        for i, tau in enumerate(per_level):
            if not np.any(tau):
                continue
            use = np.abs(tau) / np.maximum(share, 1e-9)
            k = int(np.argmax(use))
            item = Item(
                "set-up",
                f"level {i + 1} share",
                "J̄ᵀf_d / its term_bound share",
                continuous=f"joint {k + 1}: {use[k]:.2f}",
                bound="< 1",
                status="ok" if use[k] < 1.0 else "FAIL",
            )
            if item.status == "FAIL":
                j = next(j for j, t in enumerate(arm.levels[i]) if isinstance(t, ForceTask))
                item.field = f"levels[{i}].tasks[{j}].target"
                item.value = s.levels[i].tasks[j].target
                item.expected = (
                    f"a force level {i + 1} can hold within its share of the torque limits "
                    f"(joint {k + 1}: {abs(tau[k]):.1f} of {share[k]:.1f} Nm)"
                )
            items.append(item)
    return items
