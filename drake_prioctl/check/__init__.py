"""The pre-flight check: Proposition 1's closed loops as they will run, sampled, and the set-up.

`check_scenario(scenario)` returns a `Report` from the scenario and the controller's model
alone (no simulation); `refuse_unchecked(scenario)` raises `CheckFailed` — a ConfigError with
one line per failing field — when the report fails, and is what `run`, `sweep` and `drive`
call before anything moves. `format_report` prints it. The math is in numpy modules of its
own (`sampled`, `continuous`, `contact`); `arm` reads the model plant. See docs/check.md.
"""

from drake_prioctl.check.assess import check_scenario
from drake_prioctl.check.report import CheckFailed, Item, Report
from drake_prioctl.check.table import format_report

__all__ = [
    "CheckFailed",
    "Item",
    "Report",
    "check_scenario",
    "format_report",
    "refuse_unchecked",
]


def refuse_unchecked(scenario) -> Report:
    """The check's report of `scenario`; raises `CheckFailed` if it fails.

    Every path that runs a scenario on a robot, simulated or real, calls this before it
    builds anything; only a simulation may skip it (`run --unchecked`), never `drive`.
    """
    report = check_scenario(scenario)
    if not report.passed:
        raise CheckFailed(report)
    return report
