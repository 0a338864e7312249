"""The simulated robot's departures from the nominal model: what the controller does not know.

The controller's model is always the nominal SDF (`drake_prioctl.models.make_model_plant`). The
simulated robot is the same SDF with `RobotErrorsConfig` (`drake_prioctl.scenario_world`) applied
before the plant is finalized:

- per link, its mass, centre of mass and rotational inertia (written into the SDF text before
  parsing: Drake has no default-parameter setter for a parsed body's inertia);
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


def _link_block(text: str, link: str) -> re.Match:
    match = re.search(rf'<link name="{re.escape(link)}">.*?</link>', text, re.S)
    if match is None or _INERTIAL.search(match.group(0)) is None:
        raise ConfigError("robot_errors.links", link, "a link with an <inertial> in the SDF")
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


def perturbed_sdf(text: str, links: list[LinkErrorConfig]) -> str:
    """The SDF text `text` with the inertial errors of `links` written in."""
    for i, e in enumerate(links):
        block = _link_block(text, e.link)
        body = block.group(0)
        inertial = _INERTIAL.search(body).group(0)
        new_body = body.replace(inertial, _edit_inertial(inertial, e, f"robot_errors.links[{i}]"))
        text = text[: block.start()] + new_body + text[block.end() :]
    return text


__all__ = ["perturbed_sdf"]
