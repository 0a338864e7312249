"""The two robot models (KUKA LWR 4+ and KUKA LBR iiwa 14) and how to add them to a plant.

The SDF files live in ``<repo>/models`` next to a ``package.xml`` naming the package
``drake_prioctl``, so ``package://drake_prioctl/<robot>.sdf`` resolves without network access. A
wheel carries that folder as the package data ``drake_prioctl/robot_models`` (pyproject.toml maps
it), found with importlib.resources; a checkout (``pip install -e .``) reads ``<repo>/models``.
Both models leave their base link free; :func:`add_robot` welds it to the world.
"""

import dataclasses
import importlib.resources
import math
import pathlib

import numpy as np
from pydrake.geometry import (
    AddContactMaterial,
    AddRigidHydroelasticProperties,
    Cylinder,
    ProximityProperties,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    ModelInstanceIndex,
    SpatialInertia,
    UnitInertia,
    WeldJoint,
)

from drake_prioctl.errors import ConfigError, PrioctlError


@dataclasses.dataclass(frozen=True)
class RobotModel:
    """Names of one robot's model file and frames."""

    name: str  # "lwr4plus" | "iiwa14"
    url: str  # "package://drake_prioctl/lwr4plus.sdf"
    base_link: str
    links: tuple[str, ...]  # moving links, from link 1 to link 7
    joints: tuple[str, ...]  # the 7 revolute joints in order
    flange_frame: str = "flange"
    wrist_frame: str = "wrist"


ROBOTS: dict[str, RobotModel] = {
    "lwr4plus": RobotModel(
        name="lwr4plus",
        url="package://drake_prioctl/lwr4plus.sdf",
        base_link="lwr_base_link",
        links=tuple(f"lwr_{i}_link" for i in range(1, 8)),
        joints=(
            "lwr_a1_joint",
            "lwr_a2_joint",
            "lwr_e1_joint",
            "lwr_a3_joint",
            "lwr_a4_joint",
            "lwr_a5_joint",
            "lwr_a6_joint",
        ),
    ),
    "iiwa14": RobotModel(
        name="iiwa14",
        url="package://drake_prioctl/iiwa14.sdf",
        base_link="iiwa_link_0",
        links=tuple(f"iiwa_link_{i}" for i in range(1, 8)),
        joints=tuple(f"iiwa_joint_{i}" for i in range(1, 8)),
    ),
}

#: The paper's configuration (rad): flange pointing straight down in front of the robot.
PAPER_Q: tuple[float, ...] = (0.0, math.pi / 6, 0.0, -math.pi / 2, 0.0, math.pi / 3, 0.0)


def models_dir() -> pathlib.Path:
    """Return the directory holding ``package.xml`` and the SDF files.

    Installed from a wheel: the package data ``drake_prioctl/robot_models``. From a checkout
    (``pip install -e .``, as the Makefile does): ``<repo>/models``, beside the package.
    """
    installed = pathlib.Path(str(importlib.resources.files("drake_prioctl") / "robot_models"))
    checkout = pathlib.Path(__file__).resolve().parent.parent / "models"
    for path in (installed, checkout):
        if (path / "package.xml").is_file():
            return path
    raise PrioctlError(
        f"the robot models are missing: neither {installed} (an installed wheel) nor {checkout} "
        "(a checkout) holds package.xml; reinstall drake_prioctl"
    )


def make_parser(plant: MultibodyPlant) -> Parser:
    """Return a ``Parser(plant)`` whose package map resolves ``package://drake_prioctl/...``."""
    parser = Parser(plant)
    package_map = parser.package_map()
    if not package_map.Contains("drake_prioctl"):
        package_map.AddPackageXml(str(models_dir() / "package.xml"))
    return parser


def get_robot(name: str) -> RobotModel:
    """Return the :class:`RobotModel` called ``name``.

    Raises:
        ConfigError: (field ``"robot"``) when ``name`` is not one of :data:`ROBOTS`.
    """
    try:
        return ROBOTS[name]
    except (KeyError, TypeError):
        raise ConfigError("robot", name, f"one of {sorted(ROBOTS)}") from None


def add_robot(
    plant: MultibodyPlant, name: str, X_WB: RigidTransform | None = None
) -> ModelInstanceIndex:
    """Parse robot ``name`` into ``plant`` and weld its base link to the world at ``X_WB``.

    Args:
        plant: a plant that is not finalized yet.
        name: a key of :data:`ROBOTS`.
        X_WB: pose of the base link in the world; identity when None.

    Returns:
        The model instance of the robot.
    """
    robot = get_robot(name)
    (instance,) = make_parser(plant).AddModels(url=robot.url)
    plant.WeldFrames(
        plant.world_frame(),
        plant.GetFrameByName(robot.base_link, instance),
        RigidTransform() if X_WB is None else X_WB,
    )
    return instance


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
    SDF, so nothing of the simulated robot's `robot_errors` is in it.
    """
    plant = MultibodyPlant(time_step)
    instance = add_robot(plant, robot)
    if tool is not None and tool.enabled:
        validate_tool(tool)
        add_tool(plant, plant.GetFrameByName(get_robot(robot).flange_frame, instance), tool)
    plant.Finalize()
    return plant
