"""The pre-flight check's report as text: a table per level and task, and the verdict."""

from __future__ import annotations

from drake_prioctl.check.report import Report

COLUMNS = ("item", "what", "continuous", "|z|", "margin", "ζ", "bound", "status")


def _number(x, digits: int) -> str:
    if x is None:
        return ""
    return f"{x:.{digits}f}" if abs(x) < 10 else f"{x:.3g}"  # a diverging loop: its order


def rows(report: Report) -> list[tuple[str, ...]]:
    """Each item as the table's cells."""
    out = []
    for item in report.items:
        out.append(
            (
                f"{item.section}: {item.name}",
                item.what,
                item.continuous,
                _number(item.radius, 4),
                _number(item.margin, 4),
                _number(item.damping, 2),
                item.bound,
                item.status,
            )
        )
    return out


def verdict(report: Report) -> str:
    """One line: passes or fails, with the counts."""
    counts = report.counts()
    tally = ", ".join(f"{n} {s}" for s, n in counts.items() if n)
    if report.passed:
        return f"{report.scenario}: passes the pre-flight check ({tally})"
    return (
        f"{report.scenario}: FAILS the pre-flight check ({tally}); run, drive and sweep refuse it"
    )


def format_report(report: Report) -> str:
    """The whole report: header, table, verdict."""
    cells = [COLUMNS, *rows(report)]
    widths = [max(len(row[k]) for row in cells) for k in range(len(COLUMNS))]
    lines = [f"{report.scenario}: pre-flight check ({report.sampling})"]
    section = None
    for n, row in enumerate(cells):
        this = row[0].split(":")[0]
        if n > 1 and this != section:
            lines.append("")
        section = this if n else None
        cells_text = "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True))
        lines.append("  " + cells_text.rstrip())
    lines.append(verdict(report))
    return "\n".join(lines)
