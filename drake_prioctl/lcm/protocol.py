"""Drake's LCM iiwa protocol as drake-iiwa-driver speaks it in torque-only mode: the channels,
the URLs allowed here, the driver's constants and the gravity rule.

The constants are drake-iiwa-driver's (kuka-driver/kuka_driver.cc): the station behaves as it
does, and the drive is written against it.
"""

import dataclasses
import re

import numpy as np

from drake_prioctl.errors import ConfigError
from drake_prioctl.lcm.hub import HOST, check_port, hub_answers

STATUS_CHANNEL = "IIWA_STATUS"
COMMAND_CHANNEL = "IIWA_COMMAND"
#: The F/T sensor's channel (lcmt_force_torque); no convention exists, so it is an option.
FT_CHANNEL = "IIWA_FORCE_TORQUE"

PERIOD = 1e-3  # [s] torque-only mode needs the 1 ms FRI period
START_GUARD = 0.250  # [s] a command this soon after the first status makes the driver abort
COMMAND_EXPIRE = 0.050  # [s] a command this old makes the driver hold with its PD
VELOCITY_CUTOFF_HZ = 40.0  # the driver's low-pass on the differentiated positions
HOLD_KP = (1000.0, 1000.0, 1000.0, 500.0, 500.0, 500.0, 500.0)  # [N m/rad]
HOLD_KD = (50.0, 50.0, 50.0, 50.0, 35.0, 35.0, 35.0)  # [N m s/rad]


@dataclasses.dataclass
class Channels:
    """The LCM channel names of one robot."""

    status: str = STATUS_CHANNEL
    command: str = COMMAND_CHANNEL
    ft: str = FT_CHANNEL


_URL = re.compile(r"^([a-z]+)://(.*)$")
_URL_HELP = (
    "an LCM URL: memq:// (one process) or tcpq://127.0.0.1:PORT (processes on this machine, "
    "through `drake-prioctl lcm-hub --port PORT`); on a robot's LAN, the URL its driver uses "
    "(docs/real_robot.md)"
)


def check_lcm_url(url: str | None, field: str = "--lcm-url") -> str:
    """`url` if it is an explicit LCM URL, else a ConfigError naming `field`.

    There is no default: an empty URL would let LCM pick its own, which sends to the network.
    A tcpq URL must name 127.0.0.1 and a port: the hub binds to nothing else.
    """
    match = _URL.match(url or "")
    if not match:
        raise ConfigError(field, url, _URL_HELP)
    scheme, rest = match.groups()
    if scheme == "memq":
        return url
    if scheme == "tcpq":
        host, _, port = rest.partition(":")
        if host != HOST or not port.isdigit():
            raise ConfigError(field, url, f"tcpq://{HOST}:PORT (the hub listens on {HOST} only)")
        check_port(int(port), field)
        return url
    return url  # a robot's own network: the user named it


def tcpq_port(url: str) -> int | None:
    """The hub port of a tcpq URL (checked), or None for another transport."""
    if not url.startswith("tcpq://"):
        return None
    return int(url.rpartition(":")[2])


def open_lcm(url: str, field: str = "--lcm-url"):
    """A DrakeLcm on the checked `url`; for tcpq, only once a hub answers there.

    Without a hub DrakeLcm("tcpq://…") still constructs, keeps reporting the URL and delivers a
    process's messages to itself only, so a drive would wait for statuses that cannot come.
    """
    from pydrake.lcm import DrakeLcm

    url = check_lcm_url(url, field)
    port = tcpq_port(url)
    if port is not None and not hub_answers(port):
        raise ConfigError(
            field,
            url,
            f"a running hub: none answers at {HOST}:{port} "
            f"(start `drake-prioctl lcm-hub --port {port}` first)",
        )
    lcm = DrakeLcm(url)
    if port is not None:
        no_delay_to_hub(port)
    return lcm


def no_delay_to_hub(port: int) -> int:
    """Set TCP_NODELAY on this process's connections to the hub at 127.0.0.1:`port`; how many.

    LCM's tcpq client writes each publish in five small pieces and leaves Nagle's algorithm
    on, so every piece after the first waits for the hub's ACK — which the kernel delays unless
    the hub, a process that may not be scheduled, has just re-armed TCP_QUICKACK. On a busy
    machine a status took 10 ms to cross. The client's socket is not reachable through DrakeLcm,
    so it is found among the process's file descriptors by its peer address.
    """
    import os
    import socket

    found = 0
    for name in os.listdir("/proc/self/fd"):
        fd = int(name)
        try:
            sock = socket.socket(fileno=os.dup(fd))
        except OSError:
            continue
        try:
            if sock.type == socket.SOCK_STREAM and sock.getpeername() == (HOST, port):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                found += 1
        except OSError:
            pass
        finally:
            sock.close()  # the duplicate only; LCM's descriptor stays open
    return found


def drain(lcm) -> int:
    """Handle every message waiting on `lcm` (a tcpq socket yields one per call); how many."""
    total = 0
    while (handled := lcm.HandleSubscriptions(0)) > 0:
        total += handled
    return total


# The gravity rule. In torque-only mode the robot adds its own gravity compensation g(q) to
# every torque it receives (KUKA's FRI torque overlay; Drake's SimIiwaDriver; the station). This
# controller's τ already holds g_model(q) (eq 19), so it sends τ − g_model(q), and the robot
# applies τ − g_model(q) + g_robot(q): gravity once. What the robot applied over the step a
# status closes is, as the observer must integrate it, the command it echoes in that status plus
# the gravity of that step (g_model at the step's start, the previous status's q): the status's
# measured torque is the sensed joint torque, with its own gravity term and sign conventions.


def torque_to_send(tau: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """The torque-only command: τ − g_model(q)."""
    return tau - gravity


def torque_applied(echoed: np.ndarray, gravity_before: np.ndarray) -> np.ndarray:
    """The motor torque over the step a status closes: its echoed command + g_model(q) of the
    step's start."""
    return echoed + gravity_before


def hold_torque(q: np.ndarray, v: np.ndarray, q_hold: np.ndarray) -> np.ndarray:
    """The driver's holding PD (on top of its gravity compensation): −Kp (q − q_hold) − Kd v."""
    return -np.asarray(HOLD_KP) * (q - q_hold) - np.asarray(HOLD_KD) * v
