"""The simulated scene: a MultibodyPlant with SAP and hydroelastic contact, a robot, environment."""

import dataclasses

import numpy as np
from pydrake.geometry import (
    AddCompliantHydroelasticProperties,
    AddContactMaterial,
    AddRigidHydroelasticProperties,
    Box,
    ProximityProperties,
    SceneGraph,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import ModelInstanceIndex, SpatialInertia, UnitInertia
from pydrake.systems.framework import DiagramBuilder

from drake_prioctl.errors import ConfigError
from drake_prioctl.models import add_robot


@dataclasses.dataclass
class BoxConfig:
    """A box welded to the world: a table, a wall, a panel.

    Args:
        name: body name.
        size: edge lengths [m].
        position: centre in world [m].
        rpy: orientation in world, roll-pitch-yaw [rad].
        hydroelastic: "rigid" or "compliant".
        hydroelastic_modulus: E [Pa] of a compliant box (soft foam ~ 1e5–1e6).
        resolution_hint: mesh resolution of the hydroelastic representation [m].
        friction: Coulomb friction coefficient (static = dynamic).
        relaxation_time: SAP dissipation time scale [s].
    """

    name: str = "table"
    size: list[float] = dataclasses.field(default_factory=lambda: [1.2, 1.2, 0.05])
    position: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, -0.025])
    rpy: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    hydroelastic: str = "rigid"
    hydroelastic_modulus: float = 5e5
    resolution_hint: float = 0.05
    friction: float = 0.5
    relaxation_time: float = 0.01


def validate_box(box: BoxConfig, field: str) -> None:
    """Raise a ConfigError naming `field` if `box` is not a valid box."""
    for key, k in (("size", 3), ("position", 3), ("rpy", 3)):
        value = np.asarray(getattr(box, key), dtype=float)
        if value.shape != (k,) or not np.all(np.isfinite(value)):
            raise ConfigError(f"{field}.{key}", getattr(box, key), f"{k} finite numbers")
    if np.any(np.asarray(box.size) <= 0):
        raise ConfigError(f"{field}.size", box.size, "positive edge lengths [m]")
    if box.hydroelastic not in ("rigid", "compliant"):
        raise ConfigError(f"{field}.hydroelastic", box.hydroelastic, '"rigid" or "compliant"')
    for key in ("hydroelastic_modulus", "resolution_hint", "relaxation_time"):
        value = getattr(box, key)
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"{field}.{key}", value, "a positive number")
    if not (np.isfinite(box.friction) and box.friction >= 0):
        raise ConfigError(f"{field}.friction", box.friction, "a number >= 0")


def add_box(plant: MultibodyPlant, box: BoxConfig) -> None:
    """Weld `box` to the world with visual and hydroelastic collision geometry."""
    X_WB = RigidTransform(RollPitchYaw(box.rpy), np.asarray(box.position, dtype=float))
    instance = plant.AddModelInstance(box.name)
    body = plant.AddRigidBody(
        box.name, instance, SpatialInertia(1.0, np.zeros(3), UnitInertia.SolidBox(*box.size))
    )
    plant.WeldFrames(plant.world_frame(), body.body_frame(), X_WB)
    shape = Box(*box.size)
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(box.friction, box.friction), properties=props)
    props.AddProperty("material", "relaxation_time", box.relaxation_time)
    if box.hydroelastic == "compliant":
        AddCompliantHydroelasticProperties(box.resolution_hint, box.hydroelastic_modulus, props)
    else:
        AddRigidHydroelasticProperties(box.resolution_hint, props)
    plant.RegisterCollisionGeometry(body, RigidTransform(), shape, f"{box.name}_collision", props)
    plant.RegisterVisualGeometry(
        body, RigidTransform(), shape, f"{box.name}_visual", np.array([0.55, 0.45, 0.35, 1.0])
    )


def add_scene(
    builder: DiagramBuilder,
    *,
    robot: str,
    time_step: float = 1e-3,
    environment: list[BoxConfig] | None = None,
) -> tuple[MultibodyPlant, SceneGraph, ModelInstanceIndex]:
    """A finalized plant (SAP, `hydroelastic_with_fallback`) holding the robot welded to the world
    at the origin and the environment boxes.

    Every environment body is welded, so the plant's positions and velocities are the robot's.
    """
    if not (np.isfinite(time_step) and 0 < time_step <= 0.01):
        raise ConfigError("time_step", time_step, "a period in (0, 0.01] s")
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=time_step,
            discrete_contact_approximation="sap",
            contact_model="hydroelastic_with_fallback",
        ),
        builder,
    )
    instance = add_robot(plant, robot)
    for i, box in enumerate(environment or []):
        validate_box(box, f"environment[{i}]")
        add_box(plant, box)
    plant.Finalize()
    return plant, scene_graph, instance
