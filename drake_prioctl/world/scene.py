"""The simulated scene: a MultibodyPlant with SAP and hydroelastic contact, a robot, environment."""

import numpy as np
from pydrake.geometry import (
    AddCompliantHydroelasticProperties,
    AddContactMaterial,
    AddRigidHydroelasticProperties,
    Box,
    CollisionFilterDeclaration,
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
from pydrake.multibody.tree import (
    ModelInstanceIndex,
    SpatialInertia,
    UnitInertia,
)
from pydrake.systems.framework import DiagramBuilder

from drake_prioctl.errors import ConfigError
from drake_prioctl.models import (
    TOOL_BODY,
    ToolConfig,
    add_robot,
    add_tool,
    get_robot,
    validate_tool,
)
from drake_prioctl.robots.loader import actuators_of
from drake_prioctl.scenario_world import (
    BoxConfig,
    RobotErrorsConfig,
    friction_arrays,
    has_robot_errors,
    per_joint,
    validate_box,
)
from drake_prioctl.world.robot_errors import perturbed_model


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


def _filter_robot_collisions(
    plant: MultibodyPlant, scene_graph: SceneGraph, robot, tool: bool
) -> None:
    """The robot never collides with itself, nor the tool with its robot (it is welded to the
    flange and passes the wrist). The models written here filter their own pairs already; a
    URDF's collision meshes become convex hulls, which overlap between links that are not
    neighbours (a URDF leaves that to an SRDF Drake does not read)."""
    bodies = [plant.get_body(i) for i in plant.GetBodyIndices(robot)]
    if tool:
        bodies += [plant.GetBodyByName(TOOL_BODY)]
    geometries = plant.CollectRegisteredGeometries(bodies)
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(geometries)
    )


PAYLOAD_BODY = "payload"


def add_true_robot(
    plant: MultibodyPlant, robot: str, errors: RobotErrorsConfig
) -> ModelInstanceIndex:
    """The robot `robot` from its nominal model file with `errors` applied (robot_errors.py).

    Joint damping (viscous friction) and rotor inertia are set as the joints' and actuators'
    defaults; the Coulomb part is the `JointFriction` system's. `plant` must not be finalized.
    """
    model = get_robot(robot)
    if errors.links:
        instance = add_robot(
            plant, model, edit=lambda text, fmt: perturbed_model(text, fmt, errors.links)
        )
    else:
        instance = add_robot(plant, model)
    n = len(model.joints)
    viscous, _, _ = friction_arrays(errors.friction, n)
    rotor = per_joint("robot_errors.rotor_inertia_scale", errors.rotor_inertia_scale, n, 1.0, 1e-9)
    for i, name in enumerate(model.joints):
        joint = plant.GetJointByName(name, instance)
        joint.set_default_damping(joint.default_damping() + viscous[i])
    # (GetJointActuatorIndices is empty before Finalize, and a locked joint's actuator leaves a
    # hole in the indices: actuators_of walks them.)
    for actuator in actuators_of(plant, instance):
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
    _filter_robot_collisions(plant, scene_graph, instance, tool is not None and tool.enabled)
    return plant, scene_graph, instance
