"""Several controllers on one scenario: the table of peak errors and ratios, and one figure.

`drake-prioctl compare SCENARIO --controllers a,b,...` runs each controller on the same scene
and pushes (`run.simulate(..., controller=...)`) and hands the runs here.
"""

import numpy as np

#: How task errors are printed: SI unit of metrics.json → (scale, printed unit).
DISPLAY_UNITS = {"m": (1e3, "mm"), "rad": (180 / np.pi, "deg"), "N": (1.0, "N")}


def controller_table(runs: dict[str, dict], reference: str) -> list[dict]:
    """Per task: each controller's peak error during the pushes, and its ratio to `reference`'s.

    `runs` maps a controller name to its metrics; the ratio is peak / reference peak (so a
    baseline's ratio is how many times worse than the reference it is).
    """
    ref = runs[reference]["tasks"]
    rows = []
    for k, task in enumerate(ref):
        peaks = {name: m["tasks"][k]["peak_error_during_pushes"] for name, m in runs.items()}
        base = peaks[reference]
        rows.append(
            {
                "task": task["name"],
                "level": task["level"],
                "units": task["units"],
                "peak_error_during_pushes": peaks,
                "ratio_to_reference": {
                    name: (p / base if base > 0 else float("inf")) for name, p in peaks.items()
                },
            }
        )
    return rows


def format_table(scenario: str, rows: list[dict], reference: str) -> str:
    """The printed table: each controller's peak, then each other controller's ratio."""
    names = list(rows[0]["peak_error_during_pushes"]) if rows else []
    others = [n for n in names if n != reference]
    peak_w = {n: max(12, len(n) + 2) for n in names}
    ratio_w = {n: max(8, len(n) + 2) for n in others}
    head = "".join(f"{n:>{peak_w[n]}}" for n in names)
    lines = [
        f"{scenario}: peak task error during the pushes; ratio = controller / {reference}",
        f"  {'':<18}{'peak':<{len(head)}}  ratio",
        f"  {'task':<12}{'level':>6}{head}  " + "".join(f"{n:>{ratio_w[n]}}" for n in others),
    ]
    for row in rows:
        scale, unit = DISPLAY_UNITS[row["units"]]
        peaks, ratios = row["peak_error_during_pushes"], row["ratio_to_reference"]
        lines.append(
            f"  {row['task']:<12}{row['level']:>6}"
            + "".join(f"{peaks[n] * scale:>{peak_w[n] - 3}.3f} {unit:<2}" for n in names)
            + "  "
            + "".join(f"{ratios[n]:>{ratio_w[n] - 1}.1f}x" for n in others)
        )
    return "\n".join(lines)


def plot_controllers(runs: dict[str, tuple[dict, dict]], path) -> None:
    """compare_controllers.png: per task, the error norm of every controller (log scale), with
    the legends outside the data like every figure of figures.py."""
    from drake_prioctl.analysis import figures

    first, first_log = next(iter(runs.values()))
    columns = figures._task_columns(first)
    fig, axes = figures._new_figure(len(columns), 1, 2.4 * len(columns) + 0.8, sharex=True)
    within = (first_log["t"][0], first_log["t"][-1])
    for ax, (task, cols) in zip(axes[:, 0], columns, strict=True):
        figures._shade(ax, figures._intervals(first), label=ax is axes[0, 0], within=within)
        scale, unit = DISPLAY_UNITS[task["units"]]
        for name, (_, log) in runs.items():
            e = np.linalg.norm(log[f"error_level_{task['level']}"][:, cols], axis=1) * scale
            ax.semilogy(log["t"], np.maximum(e, 1e-6), lw=1.0, label=name)
        ax.set_ylabel(f"|error| [{unit}]", fontsize=8)
        ax.grid(alpha=0.3, which="both")
        figures._legend(ax, title=f"level {task['level']}: {task['name']}")
    axes[0, 0].set_xlim(*within)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"{first['scenario']}: task errors of each controller, same pushes")
    figures._save(fig, path)


__all__ = ["DISPLAY_UNITS", "controller_table", "format_table", "plot_controllers"]
