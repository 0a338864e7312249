"""The robot models, the tool and the controller's model plant.

The robots are descriptions (`drake_prioctl.robots`): a shipped name — the two models written
here, ``lwr4plus`` and ``iiwa14`` (SDF files in ``<repo>/models``, resolved as
``package://drake_prioctl/<robot>.sdf`` without network; a wheel carries them as
``drake_prioctl/robot_models``), and the third-party arms of the ``[arms]`` extra — or a path to
a description .yaml or a .urdf/.sdf file. This module keeps the names the rest of the package
imports: `get_robot`, `add_robot`, `make_parser`, `models_dir`, `ROBOTS`.
"""

import collections.abc
import dataclasses
import math

import numpy as np
from pydrake.geometry import (
    AddContactMaterial,
    AddRigidHydroelasticProperties,
    Cylinder,
    ProximityProperties,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    SpatialInertia,
    UnitInertia,
    WeldJoint,
)

from drake_prioctl.errors import ConfigError
from drake_prioctl.robots.description import shipped_names
from drake_prioctl.robots.loader import RobotModel, make_parser, models_dir
from drake_prioctl.robots.resolve import add_robot, get_robot

#: The models written here (models/*.sdf); `shipped_names()` lists every shipped description.
WRITTEN_HERE = ("iiwa14", "lwr4plus")


class _Robots(collections.abc.Mapping):
    """name → RobotModel of the models written here, resolved on first access."""

    def __getitem__(self, name: str) -> RobotModel:
        if name not in WRITTEN_HERE:
            raise KeyError(name)
        return get_robot(name)

    def __iter__(self):
        return iter(WRITTEN_HERE)

    def __len__(self) -> int:
        return len(WRITTEN_HERE)


ROBOTS: collections.abc.Mapping = _Robots()

#: The paper's configuration (rad): flange pointing straight down in front of the robot.
PAPER_Q: tuple[float, ...] = (0.0, math.pi / 6, 0.0, -math.pi / 2, 0.0, math.pi / 3, 0.0)


@dataclasses.dataclass
class ToolConfig:
    """A tool on the flange: a shaft ending in a spherical tip, welded to the flange through a
    6-axis force/torque sensor (the weld joint "ft_sensor", read from the plant's reaction forces;
    the paper used an ATI Mini-45).

    The tip sphere is rigid-hydroelastic: the soft side of a foam-panel contact is the panel.

    Args:
        enabled: mount the tool.
        length: flange to tip-sphere centre, along the flange z axis [m].
        tip_radius: radius of the spherical tip [m].
        mass: sensor + shaft + tip [kg] (its weight is removed from the sensor reading).
        resolution_hint: hydroelastic mesh resolution of the tip sphere [m]; the contact cost
            grows with the number of surface polygons it yields (see DRAKE_NOTES).
        friction: Coulomb friction of the tip.
    """

    enabled: bool = False
    length: float = 0.10
    tip_radius: float = 0.01
    mass: float = 0.25
    resolution_hint: float = 0.01
    friction: float = 0.3


TOOL_BODY = "tool"
TOOL_TIP_FRAME = "tool_tip"
SENSOR_JOINT = "ft_sensor"


def validate_tool(tool: ToolConfig) -> None:
    """Raise a ConfigError naming the field if `tool` is not valid."""
    for key in ("length", "tip_radius", "mass", "resolution_hint"):
        value = getattr(tool, key)
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"tool.{key}", value, "a positive number")
    if tool.tip_radius >= tool.length:
        raise ConfigError("tool.tip_radius", tool.tip_radius, f"< tool.length = {tool.length}")
    if not (np.isfinite(tool.friction) and tool.friction >= 0):
        raise ConfigError("tool.friction", tool.friction, "a number >= 0")


def add_tool(plant: MultibodyPlant, flange, tool: ToolConfig) -> None:
    """Weld the tool to `flange` by the joint SENSOR_JOINT; add the frame TOOL_TIP_FRAME at the
    tip-sphere centre."""
    instance = plant.AddModelInstance(TOOL_BODY)
    com = np.array([0.0, 0.0, 0.5 * tool.length])
    inertia = UnitInertia.SolidCylinder(0.015, tool.length, [0.0, 0.0, 1.0])
    body = plant.AddRigidBody(
        TOOL_BODY, instance, SpatialInertia(tool.mass, com, inertia.ShiftFromCenterOfMass(-com))
    )
    plant.AddJoint(WeldJoint(SENSOR_JOINT, flange, body.body_frame(), RigidTransform()))
    tip = np.array([0.0, 0.0, tool.length])
    plant.AddFrame(FixedOffsetFrame(TOOL_TIP_FRAME, body.body_frame(), RigidTransform(tip)))
    if not plant.geometry_source_is_registered():  # the controller's model: no geometry
        return
    shaft_length = tool.length - tool.tip_radius
    shaft_pose = RigidTransform([0.0, 0.0, 0.5 * shaft_length])
    plant.RegisterVisualGeometry(
        body, shaft_pose, Cylinder(0.012, shaft_length), "tool_shaft", [0.7, 0.7, 0.75, 1.0]
    )
    plant.RegisterVisualGeometry(
        body, RigidTransform(tip), Sphere(tool.tip_radius), "tool_tip_visual", [0.9, 0.3, 0.1, 1.0]
    )
    props = ProximityProperties()
    AddContactMaterial(
        dissipation=5.0,
        point_stiffness=1e5,
        friction=CoulombFriction(tool.friction, tool.friction),
        properties=props,
    )
    props.AddProperty("material", "relaxation_time", 0.01)
    AddRigidHydroelasticProperties(tool.resolution_hint, props)
    plant.RegisterCollisionGeometry(
        body, RigidTransform(tip), Sphere(tool.tip_radius), "tool_tip_collision", props
    )


def make_model_plant(
    *, robot: str, time_step: float = 1e-3, tool: ToolConfig | None = None
) -> MultibodyPlant:
    """The controller's model: a standalone finalized plant of the nominal robot (and tool).

    It lives outside any diagram, is never stepped and has no geometry: the controller's systems
    only evaluate its kinematics and dynamics in their own contexts. It is built from the nominal
    model, so nothing of the simulated robot's `robot_errors` is in it.
    """
    plant = MultibodyPlant(time_step)
    model = get_robot(robot)
    instance = add_robot(plant, model)
    if tool is not None and tool.enabled:
        validate_tool(tool)
        add_tool(plant, plant.GetFrameByName(model.flange_frame, instance), tool)
    plant.Finalize()
    return plant


__all__ = [
    "PAPER_Q",
    "ROBOTS",
    "SENSOR_JOINT",
    "TOOL_BODY",
    "TOOL_TIP_FRAME",
    "WRITTEN_HERE",
    "RobotModel",
    "ToolConfig",
    "add_robot",
    "add_tool",
    "get_robot",
    "make_model_plant",
    "make_parser",
    "models_dir",
    "shipped_names",
    "validate_tool",
]
