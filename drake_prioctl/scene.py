"""The simulated scene: a MultibodyPlant with SAP and hydroelastic contact, a robot, environment."""

import dataclasses

import numpy as np
from pydrake.geometry import (
    AddCompliantHydroelasticProperties,
    AddContactMaterial,
    AddRigidHydroelasticProperties,
    Box,
    CollisionFilterDeclaration,
    Cylinder,
    ProximityProperties,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    JointActuatorIndex,
    ModelInstanceIndex,
    SpatialInertia,
    UnitInertia,
    WeldJoint,
)
from pydrake.systems.framework import DiagramBuilder

from drake_prioctl.errors import ConfigError
from drake_prioctl.models import add_robot, get_robot, make_parser, models_dir
from drake_prioctl.robot_errors import (
    RobotErrorsConfig,
    friction_arrays,
    has_robot_errors,
    per_joint,
    perturbed_sdf,
)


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


def _exclude_robot_tool_collisions(plant: MultibodyPlant, scene_graph: SceneGraph, robot) -> None:
    """The tool never collides with its own robot (it is welded to link 7 and passes the wrist)."""
    bodies = [plant.get_body(i) for i in plant.GetBodyIndices(robot)]
    bodies += [plant.GetBodyByName(TOOL_BODY)]
    geometries = plant.CollectRegisteredGeometries(bodies)
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(geometries)
    )


PAYLOAD_BODY = "payload"


def add_true_robot(
    plant: MultibodyPlant, robot: str, errors: RobotErrorsConfig
) -> ModelInstanceIndex:
    """The robot `robot` from its nominal SDF with `errors` applied (see robot_errors.py).

    Joint damping (viscous friction) and rotor inertia are set as the joints' and actuators'
    defaults; the Coulomb part is the `JointFriction` system's. `plant` must not be finalized.
    """
    model = get_robot(robot)
    if errors.links:
        text = (models_dir() / f"{model.name}.sdf").read_text()
        (instance,) = make_parser(plant).AddModelsFromString(
            perturbed_sdf(text, errors.links), "sdf"
        )
        plant.WeldFrames(
            plant.world_frame(), plant.GetFrameByName(model.base_link, instance), RigidTransform()
        )
    else:
        instance = add_robot(plant, robot)
    n = len(model.joints)
    viscous, _, _ = friction_arrays(errors.friction, n)
    rotor = per_joint("robot_errors.rotor_inertia_scale", errors.rotor_inertia_scale, n, 1.0, 1e-9)
    for i, name in enumerate(model.joints):
        joint = plant.GetJointByName(name, instance)
        joint.set_default_damping(joint.default_damping() + viscous[i])
    # (GetJointActuatorIndices is empty before Finalize: walk the indices.)
    for index in range(plant.num_actuators()):
        actuator = plant.get_joint_actuator(JointActuatorIndex(index))
        if actuator.model_instance() != instance:
            continue
        i = model.joints.index(actuator.joint().name())
        actuator.set_default_rotor_inertia(actuator.default_rotor_inertia() * rotor[i])
    payload = errors.payload
    if payload.mass > 0:
        com = np.asarray(payload.com, dtype=float)
        inertia = UnitInertia.SolidSphere(payload.radius).ShiftFromCenterOfMass(-com)
        body = plant.AddRigidBody(
            PAYLOAD_BODY, instance, SpatialInertia(payload.mass, com, inertia)
        )
        plant.WeldFrames(
            plant.GetFrameByName(model.flange_frame, instance), body.body_frame(), RigidTransform()
        )
    return instance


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


def add_scene(
    builder: DiagramBuilder,
    *,
    robot: str,
    time_step: float = 1e-3,
    environment: list[BoxConfig] | None = None,
    tool: ToolConfig | None = None,
    robot_errors: RobotErrorsConfig | None = None,
) -> tuple[MultibodyPlant, SceneGraph, ModelInstanceIndex]:
    """A finalized plant (SAP, `hydroelastic_with_fallback`) holding the robot welded to the world
    at the origin, an optional tool on its flange and the environment boxes.

    Every environment body and the tool are welded, so the plant's positions and velocities are
    the robot's. With `robot_errors`, the robot is the nominal one with those errors (the
    simulated "real" robot; see `add_true_robot`).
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
    if has_robot_errors(robot_errors):
        instance = add_true_robot(plant, robot, robot_errors)
    else:
        instance = add_robot(plant, robot)
    if tool is not None and tool.enabled:
        validate_tool(tool)
        add_tool(plant, plant.GetFrameByName(get_robot(robot).flange_frame, instance), tool)
    names = set()
    for i, box in enumerate(environment or []):
        validate_box(box, f"environment[{i}]")
        if box.name in names or box.name in (TOOL_BODY,):
            raise ConfigError(f"environment[{i}].name", box.name, "a name not used before")
        names.add(box.name)
        add_box(plant, box)
    plant.Finalize()
    if tool is not None and tool.enabled:
        _exclude_robot_tool_collisions(plant, scene_graph, instance)
    return plant, scene_graph, instance
