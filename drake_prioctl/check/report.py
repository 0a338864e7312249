"""The report of the pre-flight check: one item per loop and per set-up measure, and the
refusal that names every failing field.

Each item says what it checks, its continuous-time result, the sampled loop's pole radius,
stability margin and smallest damping ratio, the bound of the gain that limits it, and a
status: "ok", "warn" (worth knowing; not refused), "note" (a reading, no bound) or "FAIL"
(refused: unstable or unsafe), with the field to change and a value that would pass.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drake_prioctl.errors import ConfigError, plain

STATUSES = ("ok", "warn", "note", "FAIL")


@dataclasses.dataclass
class Item:
    """One line of the report.

    Args:
        section: "level 1" … "level l-1", "null space", "observer" or "set-up".
        name: the task's name, or what is measured.
        what: the loop or the measure, with what it was computed from.
        continuous: the continuous-time result (Hurwitz conditions, ω_n and ζ), or "".
        radius: the sampled loop's largest |z|, or None for a measure that is no loop.
        margin: 1 − radius.
        damping: the sampled loop's smallest damping ratio ζ.
        bound: the limit that applies, as text ("kp < 5.64e+04").
        status: one of STATUSES.
        field: the scenario field a FAIL names; value: its value; expected: the bound and why;
        passing: a value of the field that passes.
        omega: the continuous loop's fastest natural frequency [rad/s] (0: none).
        limit: the boundary of the gain `bound` names, in the field's units (None: none).
    """

    section: str
    name: str
    what: str
    continuous: str = ""
    radius: float | None = None
    margin: float | None = None
    damping: float | None = None
    bound: str = ""
    status: str = "ok"
    field: str = ""
    value: object = None
    expected: str = ""
    passing: object = None
    omega: float = 0.0
    limit: float | None = None

    def refusal(self) -> str:
        """The item's one line: field, value, bound and a value that would pass."""
        line = f"{self.field}: got {plain(self.value)!r}, expected {self.expected}"
        if self.passing is not None:
            line += f", e.g. {plain(self.passing)!r}"
        return " ".join(line.split())


@dataclasses.dataclass
class Report:
    """The check of one scenario: its items, and how the loops were sampled."""

    scenario: str
    sampling: str
    items: list[Item]
    seconds: float = 0.0

    @property
    def failures(self) -> list[Item]:
        """The failing items, one per field (the first, tightest, of each)."""
        seen, out = set(), []
        for item in self.items:
            if item.status == "FAIL" and item.field not in seen:
                seen.add(item.field)
                out.append(item)
        return out

    @property
    def passed(self) -> bool:
        return not self.failures

    def counts(self) -> dict[str, int]:
        return {s: sum(i.status == s for i in self.items) for s in STATUSES}


class CheckFailed(ConfigError):
    """The scenario fails the pre-flight check: its loops are unstable or its set-up unsafe.

    `lines` holds one line per failing field (field, value, bound, a value that would pass);
    the exception's message joins them. `report` is the whole check.
    """

    def __init__(self, report: Report):
        self.report = report
        self.lines = [item.refusal() for item in report.failures]
        first = report.failures[0]
        super().__init__(first.field, first.value, first.expected)
        self.args = ("; ".join(self.lines),)

    def __str__(self) -> str:
        return "; ".join(self.lines)


def significant(x: float, digits: int = 3) -> float:
    """`x` rounded to `digits` significant digits (a value to write in a scenario)."""
    if x == 0 or not math.isfinite(x):
        return float(x)
    return float(round(x, digits - 1 - int(math.floor(math.log10(abs(x))))))


def fmt(x: float) -> str:
    """A number as the report writes it: three significant digits."""
    return f"{x:.3g}"


def per_axis(values, k: int) -> np.ndarray:
    """A gain as written (one value, or one per axis or joint) as k values."""
    return np.broadcast_to(np.asarray(values, dtype=float).reshape(-1), (k,)).copy()


def replaced(values, indices, new: float) -> list[float]:
    """`values` (as written: one value or one per axis) with the entries `indices` set to
    `new`; a single value stays a single value."""
    out = [float(v) for v in values]
    if len(out) == 1:
        return [new]
    for i in indices:
        out[i] = new
    return out
