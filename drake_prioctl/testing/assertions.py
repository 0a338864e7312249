"""The assertions of `drake_prioctl.testing`: each fails with a table of what was measured
against what was asked, and the run's folder."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from drake_prioctl.errors import ConfigError
from drake_prioctl.scenario_world import PushConfig
from drake_prioctl.testing.simulation import Result


def _table(header: str, rows: list[tuple], result: Result) -> str:
    """`header`, then one aligned line per row (name, measured, asked, unit, verdict)."""
    lines = [("", "measured", "asked", "", "")] + [
        (str(a), f"{b:.6g}", c if isinstance(c, str) else f"{c:.6g}", d, e)
        for a, b, c, d, e in rows
    ]
    widths = [max(len(row[i]) for row in lines) for i in range(5)]
    text = "\n".join(
        "  " + "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
        for row in lines
    )
    return f"{header}\n{text}{result.where()}"


def assert_tasks_hold(
    result: Result,
    tolerance: float | dict[str, float],
    during: str = "pushes",
    tasks: Iterable[str] | None = None,
) -> None:
    """Every task (or those named in `tasks`) stays within `tolerance` (one number, or one per
    task name, in the task's units) over the pushes (`during="pushes"`) or the whole run
    (`during="run"`)."""
    __tracebackhide__ = True  # pytest shows the failing test's line, not this one
    if during not in ("pushes", "run"):
        raise ConfigError("during", during, '"pushes" or "run"')
    if during == "pushes" and not result.pushes:
        raise ConfigError("during", during, 'a run with pushes, or during="run"')
    peaks = result.peaks_during_pushes if during == "pushes" else result.peaks
    names = list(peaks) if tasks is None else list(tasks)
    rows, failed = [], False
    for name in names:
        if name not in peaks:
            raise ConfigError("tasks", name, f"a task of the run: one of {sorted(peaks)}")
        limit = tolerance.get(name) if isinstance(tolerance, dict) else tolerance
        if limit is None:
            continue
        ok = peaks[name] <= float(limit)
        failed |= not ok
        rows.append(
            (name, peaks[name], f"<= {float(limit):g}", result.units[name], "ok" if ok else "FAIL")
        )
    if failed:
        where = "during the pushes" if during == "pushes" else "over the run"
        raise AssertionError(_table(f"task peak error {where} beyond tolerance", rows, result))


def assert_priority(result: Result, tolerance: float = 1e-9) -> None:
    """The priority audit holds along the run: the largest relative residuals of eq 13
    (J_aug,i−1 J̄_i^# = 0) and eq 14 (J̄_i M⁻¹ J̄_jᵀ = 0) stay within `tolerance`."""
    __tracebackhide__ = True  # pytest shows the failing test's line, not this one
    audit = result.priority_audit
    if audit is None:
        raise AssertionError(
            f"no priority audit: controller {result.scenario.controller!r} has no hierarchy"
            + result.where()
        )
    rows = [
        (name, audit[key], f"<= {tolerance:g}", "", "ok" if audit[key] <= tolerance else "FAIL")
        for name, key in (("eq 13", "eq13_max_residual"), ("eq 14", "eq14_max_residual"))
    ]
    if any(row[-1] == "FAIL" for row in rows):
        raise AssertionError(_table("priority residuals beyond tolerance", rows, result))


def _on_ticks(result: Result) -> tuple[np.ndarray, np.ndarray]:
    h = result.scenario.time_step
    t = result.t
    on_tick = np.abs(t / h - np.round(t / h)) < 1e-6
    return t[on_tick], result.tau_applied[on_tick]


def assert_within_limits(result: Result, slack: float = 1e-9) -> None:
    """The applied torque stays within the effort limits and its change per tick within the
    rate limits (when the limiter is on), and every joint's speed within its velocity limit
    (`limits.velocity`, or the model's). `slack` is relative, for the rounding of a torque
    clipped exactly to its limit."""
    __tracebackhide__ = True  # pytest shows the failing test's line, not this one
    rows = []

    def check(what: str, peak: np.ndarray, limit: np.ndarray, unit: str) -> None:
        for j in range(len(limit)):
            if limit[j] > 0.0:
                ok = peak[j] <= limit[j] * (1.0 + slack)
                rows.append(
                    (
                        f"{what} joint {j + 1}",
                        peak[j],
                        f"<= {limit[j]:.6g}",
                        unit,
                        "ok" if ok else "FAIL",
                    )
                )

    check("|tau|", np.abs(result.tau_applied).max(axis=0), result.effort, "Nm")
    tt, held = _on_ticks(result)
    if tt.size > 1:
        per_ms = np.abs(np.diff(held, axis=0)) / (np.diff(tt)[:, None] * 1e3)
        check("|dtau/dt|", per_ms.max(axis=0), result.rate, "Nm/ms")
    check("|qdot|", np.abs(result.log["v"]).max(axis=0), result.velocity, "rad/s")
    failed = [row for row in rows if row[-1] == "FAIL"]
    if failed:
        raise AssertionError(_table("beyond the limits", failed, result))


def _push_index(result: Result, push) -> int:
    pushes = result.pushes
    if isinstance(push, bool) or not isinstance(push, int | np.integer | PushConfig):
        raise ConfigError("push", push, "a push of the run: its index or its PushConfig")
    if isinstance(push, PushConfig):
        matches = [k for k, p in enumerate(pushes) if p == push]
        if not matches:
            raise ConfigError("push", push, "one of the run's pushes")
        return matches[0]
    if not 0 <= push < len(pushes):
        raise ConfigError("push", push, f"an index of the run's {len(pushes)} pushes")
    return int(push)


def assert_null_space_yields(
    result: Result, push, *, moves: float = 0.01, returns: float = 0.25
) -> None:
    """During `push` (its index in `result.pushes`, or the PushConfig) the joints give way by
    at least `moves` [rad] from where they were before it, and after it they come back to
    within `returns` of that yield — the compliance a far push should meet. The run must go on
    past the push's end, or there is no return to see."""
    __tracebackhide__ = True  # pytest shows the failing test's line, not this one
    k = _push_index(result, push)
    p = result.pushes[k]
    if result.t[-1] <= p.end:
        raise ConfigError("push", k, f"a push that ends before the run does ({result.t[-1]:g} s)")
    entry = result.metrics["nullspace"]["per_push"][k]
    peak, after = entry["peak_yield_rad"], entry["yield_after_rad"]
    rows = [
        ("peak yield", peak, f">= {moves:g}", "rad", "ok" if peak >= moves else "FAIL"),
        (
            f"yield at {entry['time_after_s']:g} s",
            after,
            f"<= {returns * peak:.6g}",
            "rad",
            "ok" if after <= returns * peak else "FAIL",
        ),
    ]
    if any(row[-1] == "FAIL" for row in rows):
        header = f"the null space does not yield to push {k} on {p.body} and return"
        raise AssertionError(_table(header, rows, result))
