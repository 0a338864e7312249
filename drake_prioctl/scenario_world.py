"""The world part of a scenario, as data: the sensing chain, the F/T sensor, the environment boxes,
the pushes and the simulated robot's departures from its model (`robot_errors`).

Only data and its validation: the systems that simulate these live in `drake_prioctl.world`.

No ``from __future__ import annotations`` here: yaml_load_typed reads the field types unresolved.
"""

import dataclasses

import numpy as np

from drake_prioctl.errors import ConfigError


@dataclasses.dataclass
class SensorConfig:
    """The tool's force/torque sensor.

    Keep each force task's contact_threshold above the noise (about 4 noise_std): the force
    integral runs only in contact, and noise above the threshold would start it during the
    approach.

    Args:
        noise_std: force noise [N] (off by default).
        cutoff_hz: first-order low-pass cutoff [Hz]; 0 for no filter (default).
        seed: noise seed.
        bias: a constant force offset in the sensor frame [N] (an untared sensor).
    """

    noise_std: float = 0.0
    cutoff_hz: float = 0.0
    seed: int = 0
    bias: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])


VELOCITY_SOURCES = ("true", "differentiated")


@dataclasses.dataclass
class SensingConfig:
    """What the controller reads of the robot, and how its command reaches the motors.

    The defaults are the ideal robot (true state, no delay). On the LWR over FRI the controller
    gets encoder positions and its torque command is applied about one 1 ms cycle later.

    Args:
        encoder_resolution: one encoder count [rad]; 0 for exact positions.
        encoder_noise_std: noise on the positions before quantization [rad].
        velocity: "true" (the simulator's q̇) or "differentiated" (a discrete derivative of the
            measured positions, low-pass filtered at velocity_cutoff_hz).
        velocity_cutoff_hz: the velocity filter's cutoff [Hz]; 0 for none.
        command_delay_ticks: k, the ticks between the controller's command and the motors.
        command_jitter_ticks: J, an extra random delay of 0…J ticks per tick (needs k ≥ 1).
        seed: the seed of the encoder noise and of the jitter.
    """

    encoder_resolution: float = 0.0
    encoder_noise_std: float = 0.0
    velocity: str = "true"
    velocity_cutoff_hz: float = 0.0
    command_delay_ticks: int = 0
    command_jitter_ticks: int = 0
    seed: int = 0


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


@dataclasses.dataclass
class PushConfig:
    """A human push on the robot body (see systems.pushes.Push)."""

    body: str = ""
    point: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    force: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    start: float = 0.0
    end: float = 0.0
    ramp: float = 0.2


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


def friction_arrays(friction, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(viscous, coulomb, static) per joint, (n,) each, of a FrictionConfig; the static
    (breakaway) friction defaults to the Coulomb one. Raises a ConfigError naming the field."""
    f = friction
    viscous = per_joint("robot_errors.friction.viscous", f.viscous, n, 0.0)
    coulomb = per_joint("robot_errors.friction.coulomb", f.coulomb, n, 0.0)
    static = per_joint("robot_errors.friction.static", f.static or list(coulomb), n, 0.0)
    return viscous, coulomb, static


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


def has_robot_errors(errors: RobotErrorsConfig | None) -> bool:
    """Whether `errors` changes anything (the nominal robot is then parsed as it is)."""
    return errors is not None and errors != RobotErrorsConfig()
