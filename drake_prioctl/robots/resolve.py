"""`get_robot`: the robot `robot:` names, resolved against its model file and checked.

The model is parsed once into a scratch plant (no SceneGraph, so no mesh is loaded) and
everything a run relies on is checked there — the file, its packages and meshes, the base, the
joint kinds, the actuators, the inertias, the frames, the home — so that a bad description is
one line (field, value, what was expected) before anything is simulated. The answer is cached
per description file and time.
"""

import copy
import dataclasses
import functools
import pathlib
import re

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from drake_prioctl.errors import ConfigError
from drake_prioctl.robots import checks, model_text
from drake_prioctl.robots.description import (
    RobotDescription,
    bare_description,
    check_fields,
    locate,
    read_description,
    resolve_folder,
)
from drake_prioctl.robots.loader import (
    RobotModel,
    actuators_of,
    add_model,
    instance_joints,
    models_dir,
    parse_model,
)


def get_robot(name_or_path) -> RobotModel:
    """The robot `robot:` names — a shipped name, a description .yaml or a .urdf/.sdf file —
    resolved and checked. Raises a one-line ConfigError.

    The answer is cached by the texts of the description and the model file, so an edited file
    is read again (a file's time can stay the same across two quick writes)."""
    path, kind = locate(name_or_path)
    text = path.read_text()
    if kind == "model":
        return _resolve(str(path), kind, text, str(path), text)
    d = _read(str(path), text)
    model = _model_path(d, path.parent, _packages(d, path.parent, None, ""))
    return _resolve(str(path), kind, text, str(model), model.read_text())


@functools.lru_cache(maxsize=32)
def _read(path_text: str, _text: str) -> RobotDescription:
    d = read_description(pathlib.Path(path_text))
    check_fields(d)
    return d


def add_robot(
    plant: MultibodyPlant, robot, X_WB: RigidTransform | None = None, *, edit=None
) -> ModelInstanceIndex:
    """Parse robot `robot` (a name or path `get_robot` takes, or its answer) into `plant`,
    weld its base to the world at `X_WB` and apply its description (see `loader.add_model`).

    Returns:
        The model instance of the robot.
    """
    if not isinstance(robot, RobotModel):
        robot = get_robot(robot)
    return add_model(plant, robot, X_WB, edit=edit)


def _packages(d: RobotDescription, folder: pathlib.Path, model, text: str) -> dict:
    """package name → folder: drake_prioctl's models, the description's packages, and each
    package the model uses that is named like a folder above it (the ROS layout)."""
    packages = {"drake_prioctl": models_dir()}
    for name, value in d.packages.items():
        packages[name] = resolve_folder(f"packages.{name}", value, folder)
    if model is not None:
        for name in set(re.findall(r"(?:package|model)://([^/\"'<\s]+)/", text)) - set(packages):
            for parent in model.parents:
                if parent.name == name:
                    packages[name] = parent
                    break
    return packages


def _model_path(d: RobotDescription, folder: pathlib.Path, packages: dict) -> pathlib.Path:
    if not d.model:
        raise ConfigError("model", d.model, "a .urdf or .sdf file")
    match = re.match(r"^package://([^/]+)/(.*)$", d.model)
    if match:
        if match.group(1) not in packages:
            raise ConfigError(
                f"packages.{match.group(1)}",
                sorted(packages),
                f"a folder for the package {match.group(1)!r} of model {d.model}",
            )
        path = packages[match.group(1)] / match.group(2)
    else:
        path = pathlib.Path(d.model).expanduser()
        path = path if path.is_absolute() else folder / path
    if path.suffix.lower() not in (".urdf", ".sdf"):
        raise ConfigError("model", d.model, "a file ending in .urdf or .sdf")
    if not path.is_file():
        raise ConfigError("model", d.model, f"an existing file (looked for {path})")
    return path.resolve()


@functools.lru_cache(maxsize=32)
def _resolve(path_text: str, kind: str, _text: str, model_text_: str, text: str) -> RobotModel:
    path, model = pathlib.Path(path_text), pathlib.Path(model_text_)
    bare = kind == "model"
    # A copy: the checks below fill in what a bare file leaves to them.
    d = bare_description(path) if bare else copy.deepcopy(_read(path_text, _text))
    packages = _packages(d, path.parent, model, text)
    fmt = model.suffix[1:].lower()
    root = checks.parse_xml(text, str(model))
    checks.check_inertials(root, fmt, str(model))
    checks.check_actuator_names(root, fmt, str(model))
    model_text.prepare(  # every mesh URI resolves, every package is mapped
        text,
        fmt,
        model_dir=model.parent,
        packages=packages,
        model=str(model),
        collision=d.collision,
        convert=False,
    )
    robot = RobotModel(
        name=d.name or path.stem,
        url=d.model or str(path),
        model_path=model,
        format=fmt,
        base_link=d.base,
        links=(),
        joints=tuple(d.joints),
        home=tuple(d.home),
        welded_by_file=False,
        source=str(path),
        packages=tuple((k, str(v)) for k, v in packages.items()),
        description=d,
    )
    return _check_against_model(robot, d, text, bare)


def _raw(robot: RobotModel):
    """The model as the file has it, in a scratch plant: (plant, instance, joints)."""
    plant = MultibodyPlant(1e-3)
    instance = parse_model(plant, robot, None)
    return plant, instance, instance_joints(plant, instance)


def _check_against_model(robot: RobotModel, d: RobotDescription, text: str, bare: bool):
    model = str(robot.model_path)
    plant, instance, joints = _raw(robot)
    by_name = {j.name(): j for j in joints}
    world = plant.world_body().index()
    links = sorted(plant.get_body(i).name() for i in plant.GetBodyIndices(instance))
    children = {j.child_body().name(): j for j in joints}
    welded = [j.child_body().name() for j in joints if j.parent_body().index() == world]
    roots = [name for name in links if name not in children]
    for j in joints:
        if j.type_name() not in (*checks.MOVING, "weld"):
            field = (
                f"joints[{d.joints.index(j.name())}]"
                if j.name() in d.joints
                else f"locked.{j.name()}"
                if j.name() in d.locked
                else f"joint {j.name()!r}"
            )
            raise ConfigError(
                field,
                f"{j.name()} ({j.type_name()})",
                "a revolute or prismatic joint (or a fixed one)",
                where=model,
            )
    # The base.
    if welded:
        base = welded[0]
        if d.base and d.base != base:
            raise ConfigError("base", d.base, f"{base!r}, the link the file welds to the world")
    elif d.base:
        if d.base not in links:
            raise ConfigError("base", d.base, f"a link of the model, one of {links}")
        if d.base not in roots:
            raise ConfigError(
                "base",
                d.base,
                f"a root link of the model: it hangs from joint "
                f"{children[d.base].name()!r}; the root is {roots}",
            )
        base = d.base
    elif bare and len(roots) == 1:
        base = roots[0]
    else:
        raise ConfigError(
            "base",
            d.base,
            f"the link to weld to the world: the model's root {roots} is free (a floating base);"
            f" set base: {roots[0] if roots else 'LINK'}",
        )
    floating = [r for r in roots if r != base]
    if floating:
        raise ConfigError(
            "base", base, f"the one root of the model: {floating} would float (a floating base)"
        )
    moving = [j.name() for j in joints if j.type_name() in checks.MOVING]
    if bare:
        d.joints = _bare_joints(robot, base, welded, moving, text)
    if not d.joints:
        raise ConfigError("joints", d.joints, f"the controlled joints, from {moving}")
    for k, name in enumerate(d.joints):
        if name not in by_name:
            raise ConfigError(f"joints[{k}]", name, f"a moving joint of the model, one of {moving}")
        if by_name[name].type_name() == "weld":
            raise ConfigError(
                f"joints[{k}]", name, f"a revolute or prismatic joint, one of {moving}"
            )
        leader = model_text.has_mimic(text, name)
        if leader:
            raise ConfigError(
                f"joints[{k}]",
                name,
                f"a joint the controller drives alone: it mimics "
                f"{leader!r} in the model; lock both",
            )
    for name, value in d.locked.items():
        if name not in by_name or by_name[name].type_name() == "weld":
            raise ConfigError(
                f"locked.{name}", value, f"a moving joint of the model, one of {moving}"
            )
        j = by_name[name]
        low, high = j.position_lower_limits()[0], j.position_upper_limits()[0]
        if not low <= value <= high:
            raise ConfigError(f"locked.{name}", value, f"a value within [{low:g}, {high:g}]")
    free = [m for m in moving if m not in d.joints and m not in d.locked]
    if free:
        raise ConfigError(
            "locked", dict(d.locked), f"a value for each moving joint not in joints: {free}"
        )
    _check_actuators(plant, instance, d, robot)
    _check_frames(plant, instance, d, bare)
    robot = _replace(robot, base_link=base, joints=tuple(d.joints), welded_by_file=bool(welded))
    return _check_assembled(robot, d, by_name)


def _replace(robot: RobotModel, **changes) -> RobotModel:
    return dataclasses.replace(robot, **changes)


def _bare_joints(robot, base, welded, moving, text) -> list[str]:
    """A bare model's controlled joints: all moving ones, in the model's order."""
    for name in moving:
        leader = model_text.has_mimic(text, name)
        if leader:
            raise ConfigError(
                "robot",
                str(robot.model_path),
                f"a description (.yaml) for this model: joint "
                f"{name!r} mimics {leader!r}; list the controlled joints and lock the others",
            )
    plant = MultibodyPlant(1e-3)
    instance = parse_model(plant, robot, None)
    if not welded:
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(base, instance))
    plant.Finalize()
    return sorted(moving, key=lambda n: plant.GetJointByName(n, instance).position_start())


def _check_actuators(plant, instance, d: RobotDescription, robot: RobotModel) -> None:
    actuated = {a.joint().name() for a in actuators_of(plant, instance)}
    if d.actuators == "add":
        efforts = checks.urdf_effort_limits(
            checks.parse_xml(robot.model_path.read_text(), str(robot.model_path)), robot.format
        )
        for name in d.joints:
            if name not in actuated and not d.effort_limits and name not in efforts:
                raise ConfigError(
                    "effort_limits",
                    d.effort_limits,
                    f"{len(d.joints)} limits [Nm]: joint "
                    f"{name!r} has none in the model, and an added actuator needs one",
                )
        return
    if not actuated:
        raise ConfigError(
            "actuators",
            d.actuators,
            f"a model with actuators: {robot.model_path.name} has "
            "none (a URDF gives them in <transmission>s); set actuators: add for one per "
            "controlled joint",
        )
    for k, name in enumerate(d.joints):
        if name not in actuated:
            raise ConfigError(
                f"joints[{k}]",
                name,
                f"an actuated joint (the model actuates {sorted(actuated)}); or set actuators: add",
            )


def _check_frames(plant, instance, d: RobotDescription, bare: bool) -> None:
    # The names one would write: links and the file's frames, not the parser's joint frames.
    joints = instance_joints(plant, instance)
    made = {f.name() for j in joints for f in (j.frame_on_parent(), j.frame_on_child())}
    frames = sorted(
        name
        for name in (plant.get_frame(i).name() for i in plant.GetFrameIndices(instance))
        if name not in ("__model__", "")
        and not (name in made and not plant.HasBodyNamed(name, instance))
        and not any(name.startswith(f"{j.name()}_") for j in joints)
    )
    if bare and not d.flange and "flange" not in frames:
        d.flange = plant.GetJointByName(d.joints[-1], instance).child_body().name()
    if d.flange:
        if d.flange not in frames:
            raise ConfigError("flange", d.flange, f"a frame or link of the model, one of {frames}")
        if d.flange != "flange" and "flange" in frames:
            raise ConfigError("flange", d.flange, "empty: the model has its own frame 'flange'")
    elif "flange" not in frames:
        raise ConfigError(
            "flange",
            d.flange,
            f"the frame or link the tool mounts on (the model has no frame "
            f"'flange'), one of {frames}",
        )
    for name, f in d.frames.items():
        if name in frames or name == "flange":
            raise ConfigError(f"frames.{name}", name, "a name the model does not use")
        if f.link not in frames:
            raise ConfigError(
                f"frames.{name}.link", f.link, f"a link or frame of the model, one of {frames}"
            )


def _check_assembled(robot: RobotModel, d: RobotDescription, raw_joints) -> RobotModel:
    """Assemble the description into a scratch plant: order, home, mass matrix."""
    model = str(robot.model_path)
    plant = MultibodyPlant(1e-3)
    instance = add_model(plant, robot)
    plant.Finalize()
    n = len(robot.joints)
    if plant.num_positions() != n or plant.num_velocities() != n:
        raise ConfigError("joints", list(robot.joints), f"all {plant.num_positions()} positions")
    joints = [plant.GetJointByName(name, instance) for name in robot.joints]
    order = sorted(
        robot.joints, key=lambda name: plant.GetJointByName(name, instance).position_start()
    )
    if [j.position_start() for j in joints] != list(range(n)):
        raise ConfigError("joints", list(robot.joints), f"the model's order {order}")
    home = np.asarray(d.home or np.zeros(n), dtype=float)
    low, high = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    for k in range(n):
        if not low[k] <= home[k] <= high[k]:
            raise ConfigError(
                f"home[{k}]",
                float(home[k]),
                f"a value within joint {robot.joints[k]!r}'s limits [{low[k]:.4f}, {high[k]:.4f}]",
            )
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, home)
    M = plant.CalcMassMatrix(context)
    eig = np.linalg.eigvalsh(M)
    if not eig[0] > 1e-9 * max(eig[-1], 1e-300):
        k = int(np.argmin(np.diag(M)))
        link = joints[k].child_body().name()
        raise ConfigError(
            f"link {link!r} inertia",
            f"{float(M[k, k]):.3g} kg m^2 about {robot.joints[k]!r}",
            "a link with mass and inertia: the arm beyond that joint has none, so the mass "
            "matrix is singular",
            where=model,
        )
    links = tuple(j.child_body().name() for j in joints)
    return _replace(robot, links=links, home=tuple(float(x) for x in home))


__all__ = ["add_robot", "get_robot"]
