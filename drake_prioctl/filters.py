"""The first-order low-pass filter that the sensing chain and the controller both use.

Shared by `drake_prioctl.world` (the encoders' velocity, the F/T sensor) and
`drake_prioctl.controller` (the observer's view of the measured contact force), which must not
import each other.
"""

import numpy as np
from pydrake.systems.primitives import LinearSystem

from drake_prioctl.errors import ConfigError


def filter_pole(cutoff_hz: float, time_step: float) -> float:
    """a = exp(−2π f h), the pole of the discrete first-order low-pass y(k) = a y(k−1) +
    (1 − a) u(k) at cutoff f [Hz] and period h [s]; 0 (no filtering) when f is 0."""
    return float(np.exp(-2.0 * np.pi * cutoff_hz * time_step)) if cutoff_hz > 0 else 0.0


def low_pass_filter(*, size: int, cutoff_hz: float, time_step: float, field: str) -> LinearSystem:
    """A discrete first-order low-pass filter y(k) = a y(k−1) + (1 − a) u(k), a = exp(−2π f h).

    A C++ `LinearSystem` with direct feedthrough: its output at a tick already holds that tick's
    sample (no added delay); its state is the previous output. `field` names the setting.
    """
    if not (np.isfinite(cutoff_hz) and cutoff_hz > 0):
        raise ConfigError(field, cutoff_hz, "a positive cutoff [Hz]")
    a = filter_pole(cutoff_hz, time_step)
    eye = np.eye(size)
    return LinearSystem(a * eye, (1.0 - a) * eye, a * eye, (1.0 - a) * eye, time_step)
