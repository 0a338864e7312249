"""A robot description as data: which model file, which joints the controller drives, which are
locked, where the base, the flange and the task frames are, and the home configuration.

`robot:` in a scenario names a shipped description (``drake_prioctl/robots/<name>.yaml``), a
description file (``.yaml``) or a model file (``.urdf`` / ``.sdf``) taken with the defaults a bare
file allows (see `bare_description`). This module reads and checks the data alone; the model is
parsed and checked against it by `drake_prioctl.robots.loader`.

No ``from __future__ import annotations`` here: yaml_load_typed reads the field types unresolved.
"""

import dataclasses
import difflib
import importlib.metadata
import os
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from drake_prioctl.errors import ConfigError
from drake_prioctl.schema_check import check_yaml

SHIPPED_DIR = Path(__file__).resolve().parent
MODEL_SUFFIXES = (".urdf", ".sdf")
COLLISION_CHOICES = ("mesh", "none")
ACTUATOR_CHOICES = ("file", "add")
#: The extra that installs the third-party models and the mesh converter.
ARMS_EXTRA = "pip install 'drake_prioctl[arms]'"


@dataclasses.dataclass
class FrameConfig:
    """A named task frame: a link of the model and a fixed offset from it.

    Args:
        link: a link (body) of the model, or a frame of the file.
        xyz: the frame's origin in the link frame [m].
        rpy: its orientation in the link frame, roll-pitch-yaw [rad].
    """

    link: str = ""
    xyz: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclasses.dataclass
class RobotDescription:
    """What the controller needs to know of an arm beyond its model file.

    Args:
        name: the robot's name in listings and metrics; defaults to the file's stem.
        model: the URDF or SDF file: a path (relative to the description file) or
            ``package://<package>/<path>``.
        packages: package name → folder, for the model's ``package://`` URIs: an absolute path,
            a path relative to the description file, ``~/...``, or ``pip:<distribution>/<path>``
            for a folder inside an installed Python distribution. A package named like a folder
            above the model file (the ROS layout) is found without being listed.
        base: the link welded to the world, unless the file welds one itself.
        joints: the controlled joints, in the model's order (revolute or prismatic).
        locked: every other moving joint and its fixed value [rad or m]: fingers, mimic joints.
        flange: the frame or link the tool mounts on, given the name "flange" (empty: the
            model's own frame "flange").
        frames: named task frames such as "wrist", each a link plus an offset.
        home: q_d, the configuration a scenario starts from unless it says otherwise [rad, m].
        effort_limits: |τ| per controlled joint [Nm or N], overriding the file's (empty: the
            file's).
        velocity_limits: |q̇| per controlled joint [rad/s or m/s], overriding the file's.
        actuators: "file" (the file's actuators, URDF <transmission>s) or "add" (one actuator
            per controlled joint that has none, at its effort limit).
        collision: "mesh" (the file's collision geometry, STL/DAE converted to OBJ in a cache)
            or "none" (no robot collision geometry: nothing of the robot touches anything).
    """

    name: str = ""
    model: str = ""
    packages: dict[str, str] = dataclasses.field(default_factory=dict)
    base: str = ""
    joints: list[str] = dataclasses.field(default_factory=list)
    locked: dict[str, float] = dataclasses.field(default_factory=dict)
    flange: str = ""
    frames: dict[str, FrameConfig] = dataclasses.field(default_factory=dict)
    home: list[float] = dataclasses.field(default_factory=list)
    effort_limits: list[float] = dataclasses.field(default_factory=list)
    velocity_limits: list[float] = dataclasses.field(default_factory=list)
    actuators: str = "file"
    collision: str = "mesh"


def shipped_names() -> list[str]:
    """The descriptions shipped with the package."""
    return sorted(p.stem for p in SHIPPED_DIR.glob("*.yaml"))


def _refuse_name(name) -> ConfigError:
    close = difflib.get_close_matches(str(name), shipped_names(), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ConfigError(
        "robot",
        name,
        f"a shipped robot (one of {shipped_names()}){hint}, a description .yaml or a "
        ".urdf/.sdf file",
    )


def locate(name_or_path) -> tuple[Path, str]:
    """The description or model file `robot:` names, and its kind ("yaml" or "model")."""
    if not isinstance(name_or_path, str) or not name_or_path:
        raise _refuse_name(name_or_path)
    path = Path(name_or_path).expanduser()
    if not path.suffix:
        if "/" in name_or_path or name_or_path not in shipped_names():
            raise _refuse_name(name_or_path)
        return SHIPPED_DIR / f"{name_or_path}.yaml", "yaml"
    if path.suffix.lower() not in (".yaml", ".yml", *MODEL_SUFFIXES):
        raise ConfigError(
            "robot", name_or_path, "a description .yaml or a model file ending in .urdf or .sdf"
        )
    if not path.is_file():
        raise ConfigError("robot", name_or_path, "an existing file")
    kind = "model" if path.suffix.lower() in MODEL_SUFFIXES else "yaml"
    return path.resolve(), kind


def beside(robot: str, folder: Path) -> str:
    """`robot` as a scenario in `folder` names it: a relative robot file found beside the
    scenario becomes its absolute path (so the run folder's scenario.yaml runs from anywhere)."""
    path = Path(robot).expanduser()
    if path.suffix and not path.is_absolute() and (folder / path).is_file():
        return str((folder / path).resolve())
    return robot


def read_description(path: Path) -> RobotDescription:
    """The description in the YAML file `path`, its fields checked for type (schema_check)."""
    text = path.read_text()
    check_yaml(text, RobotDescription, source=str(path))
    try:
        description = yaml_load_typed(schema=RobotDescription, data=text)
    except Exception as e:  # what check_yaml does not catch: yaml_load_typed's own message
        raise ConfigError(f"robot file {path}", "its content", f"a RobotDescription: {e}") from e
    if not description.name:
        description.name = path.stem
    return description


def bare_description(path: Path) -> RobotDescription:
    """The description of a model file given without one: every moving joint is controlled,
    the base is the file's root link, the flange its last link; the home is q = 0 (the
    loader fills these in from the parsed model)."""
    return RobotDescription(name=path.stem, model=str(path))


def resolve_folder(field: str, value: str, folder: Path) -> Path:
    """A folder named in a description: absolute, ``~``, relative to `folder`, or
    ``pip:<distribution>/<path>``."""
    if value.startswith("pip:"):
        dist, _, inner = value.removeprefix("pip:").partition("/")
        try:
            path = Path(str(importlib.metadata.distribution(dist).locate_file(inner)))
        except importlib.metadata.PackageNotFoundError:
            raise ConfigError(
                field, value, f"an installed Python distribution {dist!r} ({ARMS_EXTRA})"
            ) from None
    else:
        path = Path(os.path.expandvars(value)).expanduser()
        if not path.is_absolute():
            path = folder / path
    if not path.is_dir():
        raise ConfigError(field, value, f"an existing folder (looked in {path})")
    return path.resolve()


def check_fields(d: RobotDescription) -> None:
    """Raise a ConfigError for what can be told wrong without parsing the model."""
    if d.actuators not in ACTUATOR_CHOICES:
        raise ConfigError("actuators", d.actuators, f"one of {list(ACTUATOR_CHOICES)}")
    if d.collision not in COLLISION_CHOICES:
        raise ConfigError("collision", d.collision, f"one of {list(COLLISION_CHOICES)}")
    if len(set(d.joints)) != len(d.joints):
        raise ConfigError("joints", d.joints, "each joint once")
    for k, name in enumerate(d.joints):
        if name in d.locked:
            raise ConfigError(
                f"locked.{name}", d.locked[name], f"a joint not in joints (joints[{k}])"
            )
    for name, value in d.locked.items():
        if not np.isfinite(value):
            raise ConfigError(f"locked.{name}", value, "a finite joint value [rad or m]")
    n = len(d.joints)
    for field in ("home", "effort_limits", "velocity_limits"):
        values = np.asarray(getattr(d, field), dtype=float)
        if values.size == 0:
            continue
        if n and values.size != n:
            raise ConfigError(field, getattr(d, field), f"{n} numbers, one per joint of joints")
        if not np.all(np.isfinite(values)) or (field != "home" and np.any(values <= 0)):
            what = "finite numbers" if field == "home" else "positive numbers"
            raise ConfigError(field, getattr(d, field), what)
    for name, frame in d.frames.items():
        if not frame.link:
            raise ConfigError(f"frames.{name}.link", frame.link, "a link of the model")
        for key in ("xyz", "rpy"):
            values = np.asarray(getattr(frame, key), dtype=float)
            if values.shape != (3,) or not np.all(np.isfinite(values)):
                raise ConfigError(f"frames.{name}.{key}", getattr(frame, key), "3 finite numbers")


__all__ = [
    "ARMS_EXTRA",
    "beside",
    "FrameConfig",
    "RobotDescription",
    "bare_description",
    "check_fields",
    "locate",
    "read_description",
    "resolve_folder",
    "shipped_names",
]
