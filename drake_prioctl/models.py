"""The two robot models (KUKA LWR 4+ and KUKA LBR iiwa 14) and how to add them to a plant.

The SDF files live in ``<repo>/models`` next to a ``package.xml`` naming the package
``drake_prioctl``, so ``package://drake_prioctl/<robot>.sdf`` resolves without network access. A
wheel carries that folder as the package data ``drake_prioctl/robot_models`` (pyproject.toml maps
it), found with importlib.resources; a checkout (``pip install -e .``) reads ``<repo>/models``.
Both models leave their base link free; :func:`add_robot` welds it to the world.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import pathlib

from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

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
