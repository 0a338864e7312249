"""What the check reads of the controller's model plant: the tasks' inertias, the levels'
conditioning, the configuration the targets ask for, the reach and the holding torques.

The only part of the check that needs Drake: it builds the controller's own model
(`models.make_model_plant`) and its tasks (`controller.setup.make_tasks`), never a diagram.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable

from drake_prioctl.controller.force_task import ForceTask
from drake_prioctl.controller.hierarchy import Hierarchy, prioritize
from drake_prioctl.controller.kinematics import TaskKinematics
from drake_prioctl.controller.setup import check_joint_limits, effort_limits, make_tasks
from drake_prioctl.controller.tasks import OrientationTask
from drake_prioctl.errors import HierarchyError
from drake_prioctl.models import get_robot, make_model_plant
from drake_prioctl.scenarios import Scenario


@dataclasses.dataclass
class Pose:
    """The model at one configuration.

    Attributes:
        label: where it is ("q_initial", "the targets").
        q: the configuration [rad], (n,).
        M: the joint-space inertia, (n, n).
        hierarchy: eqs 6–15 with the scenario's settings (its singularity handling).
        sigma: each task level's relative σ_min (√ of the smallest eigenvalue of J̄ M⁻¹ J̄ᵀ
            over the largest of J M⁻¹ Jᵀ, each task's rows unit-scaled), exactly.
        gravity: g(q) of eq 1, the torque that holds the arm still [Nm], (n,).
    """

    label: str
    q: np.ndarray
    M: np.ndarray
    hierarchy: Hierarchy
    sigma: list[float]
    gravity: np.ndarray


class Arm:
    """The controller's model of a resolved scenario's robot, with its tasks."""

    def __init__(self, scenario: Scenario):
        s = scenario
        self.scenario = s
        self.plant = make_model_plant(robot=s.robot, time_step=s.time_step, tool=s.tool)
        check_joint_limits(self.plant, s)
        self.levels = make_tasks(self.plant, s)  # raises on frames, points and reach
        self.context = self.plant.CreateDefaultContext()
        self.lower = self.plant.GetPositionLowerLimits()
        self.upper = self.plant.GetPositionUpperLimits()
        self.effort = effort_limits(self.plant, s)
        self._world = self.plant.world_frame()
        self._blocks = [[t.dim for t in level] for level in self.levels]

    def set_configuration(self, q) -> None:
        """Set the model's configuration (the context every query below reads) [rad]."""
        self.plant.SetPositions(self.context, np.asarray(q, dtype=float))

    def jacobians(self) -> list[np.ndarray]:
        """Each level's stacked task Jacobian J_i at the set configuration, (n_i, n)."""
        return [
            np.vstack([t.jacobian(self.plant, self.context) for t in level])
            for level in self.levels
        ]

    def pose(self, label: str, q) -> Pose:
        """The model at `q`."""
        self.set_configuration(q)
        M = self.plant.CalcMassMatrix(self.context)
        Js = self.jacobians()
        h = self.scenario.hierarchy
        common = dict(method=h.method, blocks=self._blocks)
        try:
            hierarchy = prioritize(
                M,
                Js,
                damping=h.damping,
                sigma_start=h.singular_start,
                sigma_end=h.singular_end,
                **common,
            )
        except HierarchyError:  # singular with the handling off: damped, for the inertias
            hierarchy = prioritize(M, Js, sigma_start=0.05, sigma_end=0.01, **common)
        # sigma_start = 1 makes prioritize measure every level's σ exactly (no cheap bound).
        exact = prioritize(M, Js, sigma_start=1.0, sigma_end=0.5, **common)
        sigma = [float(level.sigma) for level in exact.levels[:-1]]
        gravity = -self.plant.CalcGravityGeneralizedForces(self.context)
        return Pose(label, np.asarray(q, dtype=float), M, hierarchy, sigma, gravity)

    def tip_inertia(self, task) -> np.ndarray:
        """(J_c M⁻¹ J_cᵀ)⁻¹ (3, 3) of the point of `task` at the set configuration: its
        Cartesian inertia with all three directions held (a stuck or rigid contact)."""
        J = self.plant.CalcJacobianTranslationalVelocity(
            self.context, JacobianWrtVariable.kV, task.frame, task.point, self._world, self._world
        )
        M = self.plant.CalcMassMatrix(self.context)
        return np.linalg.inv(J @ np.linalg.solve(M, J.T))

    def point(self, task) -> np.ndarray:
        """The task's point in world at the set configuration [m], (3,)."""
        return task.frame.CalcPoseInWorld(self.context) @ task.point

    def reach(self, task) -> float:
        """How far a position target lies from the shoulder on the task's axes, as a fraction of
        the farthest the point can be (the stretched arm, q = 0): `setup.check_reach`'s
        measure, which refuses a fraction above 1."""
        self.set_configuration(np.zeros(self.plant.num_positions()))
        links = get_robot(self.scenario.robot).links
        shoulder = self.plant.GetBodyByName(links[1]).body_frame()
        origin = shoulder.CalcPoseInWorld(self.context).translation()
        longest = np.linalg.norm(self.point(task) - origin)
        return float(np.linalg.norm((task.target - origin)[task.rows]) / longest)

    def target_configuration(self, iterations: int = 300) -> tuple[np.ndarray, str, float]:
        """The configuration the targets ask for, the task left farthest from its target there
        and that error [m, or rad for an orientation].

        Prioritized damped least squares, the kinematic image of the controller: each level's
        step within the null space of the levels above (damped, so a level losing its rank
        gives up its singular directions rather than swinging the arm), the null space pulled
        toward nullspace.q_desired, within the joint limits. It starts from q_desired: the
        posture the null space holds, at which the shipped cases' targets were taken (from a
        singular q_initial the tasks alone head for another branch, docs/safety.md).
        """
        s = self.scenario
        posture = np.asarray(s.nullspace.q_desired, dtype=float)
        q = posture.copy()
        n = len(q)
        worst = ("", 0.0)
        for _ in range(iterations):
            self.set_configuration(q)
            step, N, worst = np.zeros(n), np.eye(n), ("", 0.0)
            for level in self.levels:
                rows, errors = [], []
                for task in level:
                    if isinstance(task, ForceTask):
                        continue  # a force target has no position: the contact sets it
                    J = task.jacobian(self.plant, self.context)
                    X = task.frame.CalcPoseInWorld(self.context)
                    R = X.rotation().matrix()
                    point = getattr(task, "point", np.zeros(3))  # an orientation: the origin
                    kin = TaskKinematics(R @ point + X.translation(), R, J, np.zeros(len(J)))
                    e = task.error(kin)
                    if isinstance(task, OrientationTask):
                        e = 2.0 * e  # ε ≈ θ/2 along the axis: J_ω Δq = θ
                    if float(np.abs(e).max()) > worst[1]:
                        worst = (task.name, float(np.abs(e).max()))
                    rows.append(J)
                    errors.append(e)
                if not rows:
                    continue
                J, e = np.vstack(rows), np.concatenate(errors)
                JN = J @ N
                damped = JN.T @ np.linalg.inv(JN @ JN.T + 1e-4 * np.eye(len(J)))
                step += damped @ (e - J @ step)
                N = N - np.linalg.pinv(JN, rcond=1e-6) @ JN
            step += N @ (0.1 * (posture - q))
            norm = np.linalg.norm(step)
            if norm > 0.1:
                step *= 0.1 / norm
            q = np.clip(q + step, self.lower, self.upper)
            if norm < 1e-9:
                break
        return q, *worst

    def force_rows(self, pose: Pose, level: int, task) -> tuple[np.ndarray, np.ndarray]:
        """The force task's inertias at `pose` along its axes, (k, k) each: with the level's
        other rows controlled, (Λ̄⁻¹ restricted to the force rows)⁻¹ — the compliant contact's
        mass — and with the tip held in all directions, the tip inertia's force block."""
        self.set_configuration(pose.q)
        start = sum(t.dim for t in self.levels[level][: self.levels[level].index(task)])
        rows = slice(start, start + task.dim)
        Lam = pose.hierarchy.levels[level].Lambda
        compliant = np.linalg.inv(np.linalg.inv(Lam)[rows, rows])
        held = self.tip_inertia(task)[np.ix_(task.rows, task.rows)]
        return compliant, held

    def holding_torque(self, pose: Pose) -> tuple[np.ndarray, list[np.ndarray]]:
        """At `pose`: g + Σ J_fᵀ f_d (eq 1 at rest, pressing with every force target), (n,),
        and each task level's own share of it, J̄_iᵀ f_d on its force rows (the position and
        orientation tasks hold with zero error and add nothing)."""
        self.set_configuration(pose.q)
        total = pose.gravity.copy()
        per_level = []
        for i, level in enumerate(self.levels):
            f = np.zeros(sum(t.dim for t in level))
            start = 0
            for task in level:
                if isinstance(task, ForceTask):
                    f[start : start + task.dim] = task.target[task.rows]
                start += task.dim
            J = np.vstack([t.jacobian(self.plant, self.context) for t in level])
            total += J.T @ f
            per_level.append(pose.hierarchy.levels[i].Jbar.T @ f)
        return total, per_level
