"""The pytest plugin of drake_prioctl (the `pytest11` entry point): fixtures for simulator-based
tests of one's own set-up, and the `slow` marker.

Fixtures:
    prioctl_scenario(name_or_path_or_scenario, *overrides, robot=None): a scenario loaded with
        "a.b=1" overrides (`testing.make_scenario`).
    prioctl_run(scenario, seconds, **simulate_kwargs): `testing.simulate`, cached for the test
        session, so that several tests of one run simulate it once; each run writes its
        metrics.json and log.npz to a folder of its own (figures too with `--prioctl-figures`),
        and a failed test that used runs names their folders.

The `slow` marker is registered for long simulations; leave them out with `-m "not slow"`.
Nothing here acts on a test that does not ask for these fixtures: the plugin also loads in test
runs that have nothing to do with it.
"""

from __future__ import annotations

import pytest

from drake_prioctl import testing
from drake_prioctl.errors import ConfigError
from drake_prioctl.scenarios import Scenario

_RUNS_KEY = pytest.StashKey[list]()


def pytest_addoption(parser):
    group = parser.getgroup("drake_prioctl")
    group.addoption(
        "--prioctl-figures",
        action="store_true",
        default=False,
        help="write the paper-style figures of every prioctl_run into its run folder",
    )


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: a long simulation; leave the slow tests out with -m 'not slow'"
    )


@pytest.fixture
def prioctl_scenario():
    """A factory: prioctl_scenario("case3", "observer.gain=80", robot="iiwa14") → a Scenario."""

    def make(scenario, *overrides, robot=None) -> Scenario:
        return testing.make_scenario(scenario, overrides, robot)

    return make


def _key(scenario, seconds, kwargs) -> str:
    """What makes two runs the same: the scenario's YAML (not its identity) and the arguments."""
    from pydrake.common.yaml import yaml_dump_typed

    text = yaml_dump_typed(scenario) if isinstance(scenario, Scenario) else str(scenario)
    return repr((text, float(seconds), sorted((k, repr(v)) for k, v in kwargs.items())))


@pytest.fixture(scope="session")
def _prioctl_cache(tmp_path_factory):
    """The session's runs by key, and where to put their folders."""
    return {"runs": {}, "root": tmp_path_factory}


@pytest.fixture
def prioctl_run(request, _prioctl_cache):
    """A factory: prioctl_run(scenario, seconds, pushes=..., ...) → testing.Result, simulated
    once per session for the same arguments. The Result is shared: read it, do not change it."""
    used = request.node.stash.setdefault(_RUNS_KEY, [])
    figures = request.config.getoption("--prioctl-figures", default=False)

    def run(scenario, seconds, **kwargs) -> testing.Result:
        if "out_dir" in kwargs or "figures" in kwargs:
            raise ConfigError(
                "prioctl_run", sorted(kwargs), "no out_dir or figures (the fixture sets them)"
            )
        key = _key(scenario, seconds, kwargs)
        runs = _prioctl_cache["runs"]
        if key not in runs:
            folder = _prioctl_cache["root"].mktemp("prioctl-run")
            runs[key] = testing.simulate(
                scenario, seconds, out_dir=folder, figures=figures, **kwargs
            )
        used.append(runs[key])
        return runs[key]

    return run


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    runs = item.stash.get(_RUNS_KEY, None)
    if report.failed and runs:
        folders = "\n".join(dict.fromkeys(str(r.out_dir) for r in runs))
        report.sections.append(("drake_prioctl run folders", folders))
