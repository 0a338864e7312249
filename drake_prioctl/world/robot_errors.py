"""The simulated robot's departures from the nominal model: what the controller does not know.

The controller's model is always the nominal model file (`drake_prioctl.models.make_model_plant`).
The simulated robot is the same file with `RobotErrorsConfig` (`drake_prioctl.scenario_world`)
applied before the plant is finalized:

- per link, its mass, centre of mass and rotational inertia (written into the SDF or URDF text
  before parsing: Drake has no default-parameter setter for a parsed body's inertia);
- a payload welded at the flange (on the robot side of the force/torque sensor, which therefore
  does not see it);
- joint viscous friction, as the joints' damping (Drake treats it implicitly in the discrete step,
  so it is stable at any value), and Coulomb friction with a Stribeck peak, applied by the
  `JointFriction` system of `drake_prioctl.world.friction`;
- the reflected rotor inertia, scaled per joint.

No ``from __future__ import annotations`` here: yaml_load_typed reads the field types unresolved.
"""

import re

import numpy as np

from drake_prioctl.errors import ConfigError
from drake_prioctl.scenario_world import LinkErrorConfig

_NUMBER = r"[-+0-9.eE]+"
_INERTIAL = re.compile(r"<inertial>.*?</inertial>", re.S)


def _link_block(text: str, link: str, fmt: str = "sdf") -> re.Match:
    match = re.search(rf'<link\s+name\s*=\s*["\']{re.escape(link)}["\']\s*>.*?</link>', text, re.S)
    if match is None or _INERTIAL.search(match.group(0)) is None:
        raise ConfigError(
            "robot_errors.links", link, f"a link with an <inertial> in the {fmt.upper()}"
        )
    return match


def _edit_inertial(inertial: str, e: LinkErrorConfig, field: str) -> str:
    """One SDF <inertial> block with the link error applied."""
    mass = float(re.search(rf"<mass>({_NUMBER})</mass>", inertial).group(1))
    new_mass = mass * e.mass_scale + e.mass_offset
    if new_mass <= 0:
        raise ConfigError(
            f"{field}.mass_offset", e.mass_offset, f"a true mass > 0 (got {new_mass})"
        )
    out = re.sub(rf"<mass>{_NUMBER}</mass>", f"<mass>{new_mass!r}</mass>", inertial)
    pose = re.search(rf"<pose>((?:\s*{_NUMBER}){{6}})\s*</pose>", out)
    values = [float(x) for x in pose.group(1).split()]
    values[:3] = [float(v) for v in np.asarray(values[:3]) + np.asarray(e.com_offset, dtype=float)]
    out = out.replace(pose.group(0), "<pose>" + " ".join(repr(v) for v in values) + "</pose>")
    # The SDF inertia is about the centre of mass; mass and shape scale it independently.
    for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
        out = re.sub(
            rf"<{key}>({_NUMBER})</{key}>",
            lambda m, k=key: f"<{k}>{float(m.group(1)) * e.inertia_scale!r}</{k}>",
            out,
        )
    return out


def _attribute(element: str, name: str) -> re.Match | None:
    return re.search(rf'(\b{name}\s*=\s*)(["\'])(.*?)\2', element, re.S)


def _edit_urdf_inertial(inertial: str, e: LinkErrorConfig, field: str) -> str:
    """One URDF <inertial> block with the link error applied (as `_edit_inertial`)."""
    mass_tag = re.search(r"<mass\b[^>]*>", inertial)
    value = _attribute(mass_tag.group(0), "value") if mass_tag else None
    if value is None:
        raise ConfigError(f"{field}.link", e.link, "a link whose <inertial> has a <mass value>")
    new_mass = float(value.group(3)) * e.mass_scale + e.mass_offset
    if new_mass <= 0:
        raise ConfigError(
            f"{field}.mass_offset", e.mass_offset, f"a true mass > 0 (got {new_mass})"
        )
    new_tag = mass_tag.group(0).replace(value.group(0), f'value="{new_mass!r}"')
    out = inertial.replace(mass_tag.group(0), new_tag)
    origin = re.search(r"<origin\b[^>]*>", out)
    offset = np.asarray(e.com_offset, dtype=float)
    if origin is None:
        xyz = " ".join(repr(float(v)) for v in offset)
        out = out.replace("<inertial>", f'<inertial><origin xyz="{xyz}" rpy="0 0 0"/>', 1)
    else:
        old = _attribute(origin.group(0), "xyz")
        com = np.zeros(3) if old is None else np.array([float(x) for x in old.group(3).split()])
        xyz = " ".join(repr(float(v)) for v in com + offset)
        tag = (
            origin.group(0).replace(old.group(0), f'xyz="{xyz}"')
            if old is not None
            else origin.group(0).replace("<origin", f'<origin xyz="{xyz}"', 1)
        )
        out = out.replace(origin.group(0), tag)
    inertia_tag = re.search(r"<inertia\b[^>]*>", out)
    if inertia_tag is not None:
        tag = inertia_tag.group(0)
        for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
            match = _attribute(tag, key)
            if match is not None:
                scaled = float(match.group(3)) * e.inertia_scale
                tag = tag.replace(match.group(0), f'{key}="{scaled!r}"')
        out = out.replace(inertia_tag.group(0), tag)
    return out


def perturbed_model(text: str, fmt: str, links: list[LinkErrorConfig]) -> str:
    """The model text `text` (`fmt` "sdf" or "urdf") with the inertial errors of `links`."""
    edit = _edit_inertial if fmt == "sdf" else _edit_urdf_inertial
    for i, e in enumerate(links):
        block = _link_block(text, e.link, fmt)
        body = block.group(0)
        inertial = _INERTIAL.search(body).group(0)
        new_body = body.replace(inertial, edit(inertial, e, f"robot_errors.links[{i}]"))
        text = text[: block.start()] + new_body + text[block.end() :]
    return text


def perturbed_sdf(text: str, links: list[LinkErrorConfig]) -> str:
    """The SDF text `text` with the inertial errors of `links` written in."""
    return perturbed_model(text, "sdf", links)


__all__ = ["perturbed_model", "perturbed_sdf"]
