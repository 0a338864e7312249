"""Simulator-based unit tests of a set-up: run it, then assert what a user promises of it.

A test of one's own arm, tasks and pushes reads as the promise it checks::

    result = simulate("case3", 2.0, pushes=[PushConfig(body="lwr_4_link", ...)])
    assert_tasks_hold(result, 1e-4, during="pushes")
    assert_priority(result)
    assert_within_limits(result)

`simulate` is `drake_prioctl.run.simulate` with the knobs a test turns (a duration, extra pushes,
an initial configuration, overrides, a noise seed), or a user's own Diagram around
`PrioritizedController` run as built, and a `Result` that holds the numbers the assertions
read, the same for both. Each assertion fails with a small table of what was measured against
what was asked, and names the run's folder when the run wrote one, so a red test can be looked
at.
"""

from drake_prioctl.testing.assertions import (
    assert_null_space_yields,
    assert_priority,
    assert_tasks_hold,
    assert_within_limits,
)
from drake_prioctl.testing.simulation import Result, add_pushes, make_scenario, simulate

__all__ = [
    "Result",
    "add_pushes",
    "assert_null_space_yields",
    "assert_priority",
    "assert_tasks_hold",
    "assert_within_limits",
    "make_scenario",
    "simulate",
]
