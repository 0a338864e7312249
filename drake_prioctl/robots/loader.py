"""A robot description resolved against its model file, and the robot added to a plant.

`add_model` parses a resolved robot (`robots.resolve.get_robot`) into a plant of the caller —
the simulated plant with its SceneGraph (meshes resolved and converted, see `model_text`) or the
controller's geometry-free model — welds the base, welds each locked joint at its value, gives
the controlled joints their actuators in joint order and adds the flange and the task frames.
"""

import contextlib
import dataclasses
import importlib.resources
import logging
import pathlib
import re
from collections.abc import Callable

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    JointActuatorIndex,
    JointIndex,
    ModelInstanceIndex,
    WeldJoint,
)

from drake_prioctl.errors import ConfigError, PrioctlError
from drake_prioctl.robots import checks, model_text
from drake_prioctl.robots.description import RobotDescription


@dataclasses.dataclass(frozen=True)
class RobotModel:
    """A description resolved against its model: names a run needs, all checked."""

    name: str
    url: str  # the model as the description names it
    model_path: pathlib.Path
    format: str  # "urdf" | "sdf"
    base_link: str
    links: tuple[str, ...]  # the child links of the controlled joints, in order
    joints: tuple[str, ...]  # the controlled joints, in the model's order
    home: tuple[float, ...]
    welded_by_file: bool  # the file welds its base to the world itself
    source: str  # the description file (the model file itself for a bare one)
    packages: tuple[tuple[str, str], ...] = ()
    description: RobotDescription = dataclasses.field(
        default_factory=RobotDescription, compare=False
    )
    flange_frame: str = "flange"
    wrist_frame: str = "wrist"


def models_dir() -> pathlib.Path:
    """Return the directory holding ``package.xml`` and the SDF files written here.

    Installed from a wheel: the package data ``drake_prioctl/robot_models``. From a checkout
    (``pip install -e .``, as the Makefile does): ``<repo>/models``, beside the package.
    """
    installed = pathlib.Path(str(importlib.resources.files("drake_prioctl") / "robot_models"))
    checkout = pathlib.Path(__file__).resolve().parents[2] / "models"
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


# -- Drake's parser warnings, each distinct one shown once per process -----------------------

_SHOWN: set[str] = set()


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@contextlib.contextmanager
def _drake_warnings(model: str):
    """Collect Drake's warnings while parsing `model`; repeat each distinct one once, counted
    (a URDF written for ROS warns of the same unsupported tag on every joint)."""
    logger = logging.getLogger("drake")
    handler, propagate = _Collect(), logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate
        counts: dict[str, int] = {}
        for message in handler.messages:
            text = re.sub(r"^.*?:\d+: warning: ", "", message)
            counts[text] = counts.get(text, 0) + 1
        for text, n in counts.items():
            if (model, text) not in _SHOWN:
                _SHOWN.add((model, text))
                logger.warning(
                    f"{pathlib.Path(model).name}: {text}" + (f" ({n}×)" if n > 1 else "")
                )


# -- Parsing ---------------------------------------------------------------------------------


def parse_model(plant: MultibodyPlant, robot: RobotModel, text: str | None) -> ModelInstanceIndex:
    """Parse the model (its file, or `text` in its place) into `plant`: one model instance."""
    parser = make_parser(plant)
    for package, folder in robot.packages:
        if not parser.package_map().Contains(package):
            parser.package_map().Add(package, folder)
    try:
        with _drake_warnings(str(robot.model_path)):
            if text is None:
                instances = parser.AddModels(file_name=str(robot.model_path))
            else:
                instances = parser.AddModelsFromString(text, robot.format)
    except RuntimeError as e:  # Drake's own message, which names the file and line
        first = " ".join(str(e).split())
        raise ConfigError(
            "model", str(robot.model_path), f"a model Drake parses: {first}"
        ) from None
    if len(instances) != 1:
        raise ConfigError("model", str(robot.model_path), "one model (robot) in the file")
    return instances[0]


def instance_joints(plant: MultibodyPlant, instance: ModelInstanceIndex) -> list:
    joints = []
    index = 0
    while len(joints) < plant.num_joints() and index < 10 * plant.num_joints() + 10:
        if plant.has_joint(JointIndex(index)):
            joint = plant.get_joint(JointIndex(index))
            if joint.model_instance() == instance:
                joints.append(joint)
        index += 1
    return joints


def actuators_of(plant: MultibodyPlant, instance: ModelInstanceIndex) -> list:
    """The actuators of `instance` in index order (GetJointActuatorIndices is empty before
    Finalize, and a removed actuator leaves a hole in the indices)."""
    found, seen, index = [], 0, 0
    while seen < plant.num_actuators():
        if plant.has_joint_actuator(JointActuatorIndex(index)):
            seen += 1
            actuator = plant.get_joint_actuator(JointActuatorIndex(index))
            if actuator.model_instance() == instance:
                found.append(actuator)
        index += 1
    return found


def _lock(plant: MultibodyPlant, joint, value: float) -> None:
    """Replace `joint` by a weld at `value` (its actuators go with it)."""
    if joint.type_name() == "revolute":
        X_FM = RigidTransform(AngleAxis(value, joint.revolute_axis()), np.zeros(3))
    else:
        X_FM = RigidTransform(np.asarray(joint.translation_axis()) * value)
    for actuator in actuators_of(plant, joint.model_instance()):
        if actuator.joint().index() == joint.index():
            plant.RemoveJointActuator(actuator)
    name, parent, child = joint.name(), joint.frame_on_parent(), joint.frame_on_child()
    plant.RemoveJoint(joint)
    plant.AddJoint(WeldJoint(name, parent, child, X_FM))


def assemble(plant: MultibodyPlant, robot: RobotModel, instance: ModelInstanceIndex, X_WB) -> None:
    """Weld, lock, actuate, limit and name frames as the description says (plant not
    finalized)."""
    d = robot.description
    if not robot.welded_by_file:
        plant.WeldFrames(
            plant.world_frame(),
            plant.GetFrameByName(robot.base_link, instance),
            RigidTransform() if X_WB is None else X_WB,
        )
    elif X_WB is not None and not X_WB.IsExactlyIdentity():
        raise ConfigError("X_WB", X_WB.translation().tolist(), "identity: the file welds its base")
    for name, value in d.locked.items():
        _lock(plant, plant.GetJointByName(name, instance), float(value))
    efforts = (
        checks.urdf_effort_limits(
            checks.parse_xml(robot.model_path.read_text(), str(robot.model_path)), robot.format
        )
        if d.actuators == "add"
        else {}
    )
    actuators = actuators_of(plant, instance)
    by_joint = {a.joint().name(): a for a in actuators}
    order = [a.joint().name() for a in actuators]
    if d.actuators == "add" or order != list(robot.joints):
        # Rebuilt in joint order: the plant's actuation input is in actuator order and the
        # controller's torque in joint order.
        kept = [
            (
                a.name(),
                a.joint().name(),
                a.effort_limit(),
                a.default_rotor_inertia(),
                a.default_gear_ratio(),
            )
            for a in actuators
        ]
        for a in actuators:
            plant.RemoveJointActuator(a)
        kept_by_joint = {k[1]: k for k in kept}
        for k, joint_name in enumerate(robot.joints):
            if joint_name in kept_by_joint:
                name, _, effort, rotor, gear = kept_by_joint[joint_name]
            else:
                name, rotor, gear = f"{joint_name}_actuator", 0.0, 1.0
                effort = d.effort_limits[k] if d.effort_limits else efforts[joint_name]
            actuator = plant.AddJointActuator(
                name, plant.GetJointByName(joint_name, instance), effort
            )
            actuator.set_default_rotor_inertia(rotor)
            actuator.set_default_gear_ratio(gear)
        by_joint = {a.joint().name(): a for a in actuators_of(plant, instance)}
    for k, joint_name in enumerate(robot.joints):
        if d.effort_limits:
            by_joint[joint_name].set_effort_limit(float(d.effort_limits[k]))
        if d.velocity_limits:
            v = float(d.velocity_limits[k])
            plant.GetJointByName(joint_name, instance).set_velocity_limits([-v], [v])
    if d.flange and d.flange != robot.flange_frame:
        plant.AddFrame(
            FixedOffsetFrame(
                robot.flange_frame, plant.GetFrameByName(d.flange, instance), RigidTransform()
            )
        )
    for name, f in d.frames.items():
        X = RigidTransform(RollPitchYaw(f.rpy), np.asarray(f.xyz, dtype=float))
        plant.AddFrame(FixedOffsetFrame(name, plant.GetFrameByName(f.link, instance), X))


def model_text_for(
    robot: RobotModel, *, geometry: bool, edit: Callable[[str, str], str] | None = None
) -> str | None:
    """The model text to parse in place of the file, or None when the file parses as it is."""
    text = robot.model_path.read_text()
    new = edit(text, robot.format) if edit is not None else text
    new = model_text.strip_mimic(new, robot.format, robot.description.locked)
    if geometry or new != text:
        new = model_text.prepare(
            new,
            robot.format,
            model_dir=robot.model_path.parent,
            packages={k: pathlib.Path(v) for k, v in robot.packages},
            model=str(robot.model_path),
            collision=robot.description.collision,
            convert=geometry,
        )
    return None if new == text and edit is None else new


def add_model(
    plant: MultibodyPlant,
    robot: RobotModel,
    X_WB: RigidTransform | None = None,
    *,
    edit: Callable[[str, str], str] | None = None,
) -> ModelInstanceIndex:
    """Parse `robot` into `plant` (not finalized), weld its base to the world at `X_WB`
    (identity when None) and apply its description; `edit(text, format)` changes the model
    text before parsing. Returns the robot's model instance."""
    text = model_text_for(robot, geometry=plant.geometry_source_is_registered(), edit=edit)
    instance = parse_model(plant, robot, text)
    assemble(plant, robot, instance, X_WB)
    return instance


__all__ = [
    "RobotModel",
    "actuators_of",
    "add_model",
    "assemble",
    "instance_joints",
    "make_parser",
    "model_text_for",
    "models_dir",
    "parse_model",
]
