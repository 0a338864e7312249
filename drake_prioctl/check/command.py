"""The command line's side of the check: `drake-prioctl check` and the `--unchecked` warning."""

from __future__ import annotations

import sys

from drake_prioctl.check.assess import check_scenario
from drake_prioctl.check.report import CheckFailed
from drake_prioctl.check.table import format_report


def print_check(scenario, out=None, err=None) -> int:
    """Print the check's table and verdict; each failing field on its own error line.
    Returns the exit status: 0 when it passes, 2 when run would refuse the scenario."""
    out, err = out or sys.stdout, err or sys.stderr
    report = check_scenario(scenario)
    print(format_report(report), file=out, flush=True)
    if report.passed:
        return 0
    for line in CheckFailed(report).lines:
        print(f"drake-prioctl: error: {line}", file=err)
    return 2


def warn_unchecked(scenario, err=None) -> None:
    """The warning of `run --unchecked`: the check is skipped, and what it would refuse."""
    err = err or sys.stderr
    report = check_scenario(scenario)
    print(
        "drake-prioctl: warning: --unchecked: simulating without the pre-flight check"
        + ("" if not report.passed else " (it passes anyway)"),
        file=err,
    )
    if not report.passed:
        for line in CheckFailed(report).lines:
            print(f"drake-prioctl: warning: would refuse {line}", file=err)
    err.flush()
