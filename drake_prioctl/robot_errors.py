"""The simulated robot's departures from the nominal model: what the controller does not know.

The controller's model is always the nominal SDF (`drake_prioctl.scene.make_model_plant`). The
simulated robot is the same SDF with `RobotErrorsConfig` applied before the plant is finalized:

- per link, its mass, centre of mass and rotational inertia (written into the SDF text before
  parsing: Drake has no default-parameter setter for a parsed body's inertia);
- a payload welded at the flange (on the robot side of the force/torque sensor, which therefore
  does not see it);
- joint viscous friction, as the joints' damping (Drake treats it implicitly in the discrete step,
  so it is stable at any value), and Coulomb friction with a Stribeck peak, applied by the
  `JointFriction` system of `drake_prioctl.systems.friction`;
- the reflected rotor inertia, scaled per joint.

No ``from __future__ import annotations`` here: yaml_load_typed reads the field types unresolved.
"""

import dataclasses
import re

import numpy as np

from drake_prioctl.errors import ConfigError


@dataclasses.dataclass
class LinkErrorConfig:
    """The inertial error of one link of the simulated robot.

    Args:
        link: the link's body name, e.g. "lwr_3_link".
        mass_scale: the true mass is nominal × mass_scale + mass_offset.
        mass_offset: [kg].
        com_offset: shift of the centre of mass in the link frame [m].
        inertia_scale: factor on the rotational inertia about the centre of mass (set it equal
            to mass_scale for a link of the same shape and a different density).
    """

    link: str = ""
    mass_scale: float = 1.0
    mass_offset: float = 0.0
    com_offset: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    inertia_scale: float = 1.0


@dataclasses.dataclass
class PayloadConfig:
    """A mass welded to the flange, on the robot side of the F/T sensor (a solid sphere).

    Args:
        mass: [kg]; 0 for none.
        com: its centre in the flange frame [m].
        radius: of the sphere that gives its inertia [m].
    """

    mass: float = 0.0
    com: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.03])
    radius: float = 0.03


@dataclasses.dataclass
class JointFrictionConfig:
    """Joint friction of the simulated robot (the controller's model has none).

    τ_f(q̇) = −b q̇ − [τ_c + (τ_s − τ_c) exp(−(q̇/v_s)²)] tanh(q̇/v_ε)

    The tanh regularisation makes the Coulomb term a continuous force that the explicit 1 kHz
    step can apply without chattering; v_ε must be large enough for the joint's inertia (checked:
    h τ_s / v_ε below the joint's smallest diagonal inertia).

    Args:
        viscous: b per joint, one value or one per joint [N m s/rad]; empty: none.
        coulomb: τ_c per joint [N m]; empty: none.
        static: breakaway τ_s per joint [N m]; empty: equal to coulomb (no Stribeck peak).
        stribeck_velocity: v_s [rad/s].
        smoothing_velocity: v_ε [rad/s].
    """

    viscous: list[float] = dataclasses.field(default_factory=list)
    coulomb: list[float] = dataclasses.field(default_factory=list)
    static: list[float] = dataclasses.field(default_factory=list)
    stribeck_velocity: float = 0.05
    smoothing_velocity: float = 0.01


@dataclasses.dataclass
class RobotErrorsConfig:
    """How the simulated robot differs from the controller's nominal model (all off by default).

    Args:
        links: inertial errors, one entry per link that differs.
        payload: an unmodelled mass at the flange.
        friction: joint friction.
        rotor_inertia_scale: factor on each joint's reflected rotor inertia, one value or one per
            joint; empty: 1.
    """

    links: list[LinkErrorConfig] = dataclasses.field(default_factory=list)
    payload: PayloadConfig = dataclasses.field(default_factory=PayloadConfig)
    friction: JointFrictionConfig = dataclasses.field(default_factory=JointFrictionConfig)
    rotor_inertia_scale: list[float] = dataclasses.field(default_factory=list)


def per_joint(field: str, value, n: int, default: float, minimum: float = 0.0) -> np.ndarray:
    """`value` as n finite numbers ≥ `minimum`: empty gives `default`, one value is repeated."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 0:
        return np.full(n, float(default))
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < minimum):
        raise ConfigError(field, list(value), f"one number or {n} numbers, each >= {minimum}")
    return arr


def _positive(field: str, value) -> float:
    if not (np.isfinite(value) and value > 0):
        raise ConfigError(field, value, "a positive number")
    return float(value)


def validate_robot_errors(errors: RobotErrorsConfig, links: tuple[str, ...], n: int) -> None:
    """Raise a ConfigError naming the field (robot_errors.…) for any invalid entry."""
    seen = set()
    for i, e in enumerate(errors.links):
        field = f"robot_errors.links[{i}]"
        if e.link not in links:
            raise ConfigError(f"{field}.link", e.link, f"one of the robot's links {list(links)}")
        if e.link in seen:
            raise ConfigError(f"{field}.link", e.link, "a link not listed before")
        seen.add(e.link)
        _positive(f"{field}.mass_scale", e.mass_scale)
        _positive(f"{field}.inertia_scale", e.inertia_scale)
        if not np.isfinite(e.mass_offset):
            raise ConfigError(f"{field}.mass_offset", e.mass_offset, "a finite mass [kg]")
        com = np.asarray(e.com_offset, dtype=float)
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise ConfigError(f"{field}.com_offset", e.com_offset, "3 finite numbers [m]")
    p = errors.payload
    if not (np.isfinite(p.mass) and p.mass >= 0):
        raise ConfigError("robot_errors.payload.mass", p.mass, "a mass >= 0 [kg]")
    com = np.asarray(p.com, dtype=float)
    if com.shape != (3,) or not np.all(np.isfinite(com)):
        raise ConfigError("robot_errors.payload.com", p.com, "3 finite numbers [m]")
    _positive("robot_errors.payload.radius", p.radius)
    f = errors.friction
    friction_arrays(f, n)
    _positive("robot_errors.friction.stribeck_velocity", f.stribeck_velocity)
    _positive("robot_errors.friction.smoothing_velocity", f.smoothing_velocity)
    per_joint("robot_errors.rotor_inertia_scale", errors.rotor_inertia_scale, n, 1.0, 1e-9)


def friction_arrays(friction, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(viscous, coulomb, static) per joint, (n,) each, of a FrictionConfig; the static
    (breakaway) friction defaults to the Coulomb one. Raises a ConfigError naming the field."""
    f = friction
    viscous = per_joint("robot_errors.friction.viscous", f.viscous, n, 0.0)
    coulomb = per_joint("robot_errors.friction.coulomb", f.coulomb, n, 0.0)
    static = per_joint("robot_errors.friction.static", f.static or list(coulomb), n, 0.0)
    return viscous, coulomb, static


def has_robot_errors(errors: RobotErrorsConfig | None) -> bool:
    """Whether `errors` changes anything (the nominal robot is then parsed as it is)."""
    return errors is not None and errors != RobotErrorsConfig()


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


__all__ = [
    "JointFrictionConfig",
    "LinkErrorConfig",
    "PayloadConfig",
    "RobotErrorsConfig",
    "has_robot_errors",
    "per_joint",
    "perturbed_sdf",
    "validate_robot_errors",
]
