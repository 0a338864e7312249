"""What a model file must be for the controller, read from its XML where Drake would not say.

Drake's parser repairs a negative or impossible inertia with a warning and goes on; the
controller would then compute with a body the file does not describe. These checks read the
file's own numbers instead, and the kinematic structure the description relies on.
"""

import math
import re
import xml.etree.ElementTree as ET

import numpy as np

from drake_prioctl.errors import ConfigError

MOVING = ("revolute", "prismatic")


def _strip_namespaces(root: ET.Element) -> None:
    for element in root.iter():
        if isinstance(element.tag, str) and "}" in element.tag:
            element.tag = element.tag.split("}", 1)[1]


def parse_xml(text: str, model: str) -> ET.Element:
    """The model's XML tree (tags without namespaces), or a one-line error."""
    try:
        root = ET.fromstring(re.sub(r"<\?xml[^>]*\?>", "", text, count=1))
    except ET.ParseError as e:
        raise ConfigError("model", model, f"well-formed XML ({e})") from None
    _strip_namespaces(root)
    return root


def _number(text, default=math.nan) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return default


def _inertia_entry(element, fmt: str, key: str) -> float:
    """One entry of an <inertia> (URDF: an attribute, SDF: a child element); 0 when absent."""
    if element is None:
        return 0.0
    raw = element.get(key) if fmt == "urdf" else getattr(element.find(key), "text", None)
    return _number(raw, 0.0)


def inertials(root: ET.Element, fmt: str) -> dict[str, tuple[float, np.ndarray] | None]:
    """Each link's (mass, rotational inertia about its centre of mass) as the file writes it;
    None for a link without an <inertial>."""
    out: dict[str, tuple[float, np.ndarray] | None] = {}
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    for link in root.iter("link"):
        inertial = link.find("inertial")
        if inertial is None:
            out[link.get("name", "")] = None
            continue
        mass_element = inertial.find("mass")
        inertia_element = inertial.find("inertia")
        if fmt == "urdf":
            mass = _number(None if mass_element is None else mass_element.get("value"))
        else:
            mass = _number(None if mass_element is None else mass_element.text, 1.0)
        values = [_inertia_entry(inertia_element, fmt, k) for k in keys]
        ixx, ixy, ixz, iyy, iyz, izz = values
        out[link.get("name", "")] = (
            mass,
            np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]),
        )
    return out


def check_inertials(root: ET.Element, fmt: str, model: str) -> None:
    """Refuse a link whose mass is negative or not a number, or whose rotational inertia is not
    one a rigid body can have (not finite, not positive semi-definite, or breaking the
    triangle inequality Ixx + Iyy >= Izz of its principal moments)."""
    for link, value in inertials(root, fmt).items():
        if value is None:
            continue
        mass, inertia = value
        if not (math.isfinite(mass) and mass >= 0):
            raise ConfigError(f"link {link!r} mass", mass, "a finite mass >= 0 [kg]", where=model)
        if not np.all(np.isfinite(inertia)):
            raise ConfigError(
                f"link {link!r} inertia", inertia.tolist(), "finite numbers", where=model
            )
        moments = np.linalg.eigvalsh(inertia)
        scale = max(float(np.max(np.abs(moments))), 1e-300)
        a, b, c = moments
        if moments[0] < -1e-9 * scale or a + b < c - 1e-9 * scale:
            raise ConfigError(
                f"link {link!r} inertia",
                [float(inertia[0, 0]), float(inertia[1, 1]), float(inertia[2, 2])],
                "a rotational inertia a rigid body can have: principal moments >= 0 with each "
                f"at most the sum of the other two (got {np.round(moments, 9).tolist()})",
                where=model,
            )


def urdf_effort_limits(root: ET.Element, fmt: str) -> dict[str, float]:
    """Each joint's effort limit as the file writes it (URDF <limit effort>, SDF
    <axis><limit><effort>), for actuators the description adds."""
    out = {}
    for joint in root.iter("joint"):
        if fmt == "urdf":
            limit = joint.find("limit")
            value = None if limit is None else limit.get("effort")
        else:
            value = getattr(joint.find("axis/limit/effort"), "text", None)
        effort = _number(value)
        if math.isfinite(effort) and effort > 0:
            out[joint.get("name", "")] = effort
    return out


def transmission_actuators(root: ET.Element) -> list[str]:
    """The actuator names of a URDF's <transmission>s, in order."""
    return [
        a.get("name", "")
        for t in root.iter("transmission")
        for a in t.findall("actuator")
        if a.get("name")
    ]


def check_actuator_names(root: ET.Element, fmt: str, model: str) -> None:
    """Refuse two actuators of one name (Drake stops at the second with a C++ message)."""
    if fmt != "urdf":
        return
    seen = set()
    for name in transmission_actuators(root):
        if name in seen:
            raise ConfigError(
                "actuator name", name, "each <transmission> actuator named once", where=model
            )
        seen.add(name)


__all__ = [
    "MOVING",
    "check_actuator_names",
    "check_inertials",
    "inertials",
    "parse_xml",
    "transmission_actuators",
    "urdf_effort_limits",
]
