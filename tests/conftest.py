"""Shared test helpers."""

import numpy as np
import pytest

from drake_prioctl.run import simulate
from drake_prioctl.scenario_world import PushConfig


@pytest.fixture
def constant_push_run():
    """Run `scenario` with one near-step push on the forearm from `start`, for 5/K_obs + `extra`
    after the ramp, and return (log, mask of the samples after 5/K_obs, relative error of r
    against the push's Σ JᵀF there)."""

    def run(scenario, start: float, extra: float = 0.05):
        K = scenario.observer.gain
        scenario.pushes = [
            PushConfig(
                body="lwr_4_link",
                point=[0, 0, 0.1],
                force=[0.0, 15.0, 10.0],
                start=start,
                end=start + 2.0,
                ramp=0.01,
            )
        ]
        _, log = simulate(scenario, duration=start + 0.01 + 5.0 / K + extra)
        after = log["t"] >= start + 0.01 + 5.0 / K
        err = np.linalg.norm(log["r"][after] - log["tau_true"][after], axis=1)
        size = np.linalg.norm(log["tau_true"][after], axis=1)
        assert size.min() > 1.0, "the push should be felt"
        return log, after, err / size

    return run
