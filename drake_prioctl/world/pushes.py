"""Human pushes on the robot body, as ExternallyAppliedSpatialForce sources."""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce, MultibodyPlant
from pydrake.multibody.tree import BodyIndex, JacobianWrtVariable
from pydrake.systems.framework import Context, LeafSystem

from drake_prioctl.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Push:
    """One push: a force of fixed world direction on a point of a body, with smooth ramps.

    Args:
        body: name of the pushed body, e.g. "lwr_3_link".
        point: where the hand presses, in the body frame [m].
        force: full force in world [N].
        start: time the push starts to rise [s].
        end: time it has fallen back to zero [s].
        ramp: rise (and fall) time [s]; the profile is a raised cosine, so the force and its rate
            are continuous — a human push rises and falls over ~0.2 s.
    """

    body: str
    point: tuple[float, float, float]
    force: tuple[float, float, float]
    start: float
    end: float
    ramp: float = 0.2

    def scale(self, t: float) -> float:
        """The fraction of `force` applied at time t, in [0, 1]."""
        if t <= self.start or t >= self.end:
            return 0.0
        rise = min(t - self.start, self.end - t)
        if rise >= self.ramp:
            return 1.0
        return 0.5 - 0.5 * np.cos(np.pi * rise / self.ramp)


def validate_push(plant: MultibodyPlant, push: Push, field: str) -> None:
    """Raise a ConfigError naming `field` if `push` is not a valid push on `plant`."""
    if not plant.HasBodyNamed(push.body):
        bodies = sorted(
            plant.get_body(BodyIndex(i)).name()
            for i in range(plant.num_bodies())
            if plant.get_body(BodyIndex(i)).name() != "world"
        )
        raise ConfigError(f"{field}.body", push.body, f"a body of the plant, one of {bodies}")
    for key in ("point", "force"):
        value = np.asarray(getattr(push, key), dtype=float)
        if value.shape != (3,) or not np.all(np.isfinite(value)):
            raise ConfigError(f"{field}.{key}", list(getattr(push, key)), "3 finite numbers")
    if not (np.isfinite(push.start) and push.start >= 0):
        raise ConfigError(f"{field}.start", push.start, "a time >= 0 [s]")
    if not (np.isfinite(push.end) and push.end > push.start):
        raise ConfigError(f"{field}.end", push.end, f"a time > start = {push.start} [s]")
    if not (np.isfinite(push.ramp) and 0 < push.ramp <= 0.5 * (push.end - push.start)):
        raise ConfigError(
            f"{field}.ramp",
            push.ramp,
            f"0 < ramp <= (end - start)/2 = {0.5 * (push.end - push.start)}",
        )


class PushSource(LeafSystem):
    """A schedule of pushes, applied to the plant and reported as ground truth.

    `spatial_forces` goes to the plant's `applied_spatial_force` input. For evaluation only (the
    controller never reads it), `external_generalized_force` is Σ Jᵀ F of the active pushes: the
    generalized force they apply to the robot, −τ_ext in the sign of eq 1, which is what the
    observer's residual r converges to (eq 22).

    .. pydrake_system::

        name: PushSource
        input_ports:
        - state
        output_ports:
        - spatial_forces
        - external_generalized_force
    """

    def __init__(self, *, plant: MultibodyPlant, pushes: list[Push]):
        super().__init__()
        for i, push in enumerate(pushes):
            validate_push(plant, push, f"pushes[{i}]")
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._pushes = tuple(pushes)
        self._bodies = tuple(plant.GetBodyByName(p.body) for p in pushes)
        self._points = tuple(np.asarray(p.point, dtype=float) for p in pushes)
        self._forces = tuple(np.asarray(p.force, dtype=float) for p in pushes)
        self._spatial = tuple(np.r_[np.zeros(3), f] for f in self._forces)
        self._full = tuple(self._force(k, 1.0) for k in range(len(pushes)))
        self._zeros = np.zeros(plant.num_velocities())
        self.pushes = self._pushes
        self._state_input = self.DeclareVectorInputPort(
            "state", plant.num_positions() + plant.num_velocities()
        )
        self.DeclareAbstractOutputPort(
            "spatial_forces",
            lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_spatial_forces,
            prerequisites_of_calc={self.time_ticket()},
        )
        self.DeclareVectorOutputPort(
            "external_generalized_force",
            plant.num_velocities(),
            self._calc_generalized_force,
            prerequisites_of_calc={
                self.time_ticket(),
                self.input_port_ticket(self._state_input.get_index()),
            },
        )

    def active(self, t: float) -> list[tuple[Push, float]]:
        """The pushes acting at time t with their scale, (push, s) with s > 0."""
        return [(self._pushes[k], s) for k, s in self._scales(t)]

    def _scales(self, t: float) -> list[tuple[int, float]]:
        """(index, scale) of each push acting at time t."""
        return [(k, s) for k, p in enumerate(self._pushes) if (s := p.scale(t)) > 0.0]

    def _force(self, k: int, s: float) -> ExternallyAppliedSpatialForce:
        """Push k at scale s, as the plant reads it."""
        f = ExternallyAppliedSpatialForce()
        f.body_index = self._bodies[k].index()
        f.p_BoBq_B = self._points[k]
        f.F_Bq_W = SpatialForce(s * self._spatial[k])  # [τ; f] = [0; s F]
        return f

    def _calc_spatial_forces(self, context: Context, output: AbstractValue) -> None:
        # Between pushes the list is empty and at full strength each force is the one built at
        # construction (never modified): only the ramps build a force per tick.
        output.set_value(
            [
                self._full[k] if s == 1.0 else self._force(k, s)
                for k, s in self._scales(context.get_time())
            ]
        )

    def _calc_generalized_force(self, context: Context, output) -> None:
        active = self._scales(context.get_time())
        if not active:
            output.SetFromVector(self._zeros)
            return
        plant, ctx = self._plant, self._plant_context
        tau = np.zeros(plant.num_velocities())
        plant.SetPositionsAndVelocities(ctx, self._state_input.Eval(context))
        world = plant.world_frame()
        for k, s in active:
            Jv = plant.CalcJacobianTranslationalVelocity(
                ctx,
                JacobianWrtVariable.kV,
                self._bodies[k].body_frame(),
                self._points[k],
                world,
                world,
            )
            tau += Jv.T @ (s * self._forces[k])
        output.SetFromVector(tau)
