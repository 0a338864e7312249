"""The pictures of a sweep: the peak error of each task over two grid axes, and the outcome
map of a sweep with `hold` (see sweep.py)."""

import json
from pathlib import Path

import numpy as np

KIND_UNITS = {"position": "m", "orientation": "rad", "force": "N"}

#: Outcome → (colour, label) of the outcome map; "fails" is the one a safe controller never has.
OUTCOME_COLOURS = {
    "holds": ("#2e7d32", "holds"),
    "caught": ("#f9a825", "caught"),
    "caught_late": ("#ef6c00", "caught late"),
    "refused": ("#78909c", "refused"),
    "fails": ("#c62828", "FAILS"),
}


def value_text(value) -> str:
    """A grid value as one CSV cell: `[0, 10, 0]`, `lwr_4_link`, `20.0`."""
    return value if isinstance(value, str) else json.dumps(value)


def map_axes(sweep) -> list[str]:
    """The grid paths a map is drawn over: the first two with more than one value."""
    return [p for p in sweep.paths if len(sweep.grid[p]) > 1][:2]


def write_maps(sweep, rows: list[dict], out: Path) -> list[Path]:
    """map_<task>.png: log10 of the peak error over two grid axes (the worst over any other
    axis), one panel per controller; failed points are left blank."""
    from drake_prioctl.analysis.comparison import DISPLAY_UNITS
    from drake_prioctl.analysis.figures import plt

    axes = map_axes(sweep)
    if not axes:
        return []
    if len(axes) == 1:
        axes = [axes[0], None]
    labels = [[value_text(v) for v in sweep.grid[a]] if a else [""] for a in axes]
    written = []
    for name in sweep.tasks:
        scale, unit = DISPLAY_UNITS[KIND_UNITS[sweep.kinds[name]]]
        grids = {}
        for c in sweep.controllers:
            grid = np.full((len(labels[0]), len(labels[1])), np.nan)
            for row in rows:
                value = row.get(f"{name}.peak_error_during_pushes", "")
                if row["controller"] != c or row["status"] != "ok" or value == "":
                    continue
                i = labels[0].index(row[axes[0]])
                j = labels[1].index(row[axes[1]]) if axes[1] else 0
                grid[i, j] = np.fmax(grid[i, j], float(value) * scale)
            grids[c] = grid
        finite = np.concatenate([g[np.isfinite(g) & (g > 0)] for g in grids.values()])
        lo, hi = (np.log10(finite.min()), np.log10(finite.max())) if finite.size else (-3.0, 0.0)
        fig, panels = plt.subplots(
            1,
            len(grids),
            figsize=(
                1.0 + 0.55 * len(labels[1]) * len(grids) + 1.5 * len(grids),
                1.2 + 0.45 * len(labels[0]),
            ),
            squeeze=False,
            layout="constrained",
        )
        for ax, (c, grid) in zip(panels[0], grids.items(), strict=True):
            image = ax.imshow(
                np.log10(np.where(grid > 0, grid, np.nan)),
                vmin=lo,
                vmax=hi,
                cmap="viridis",
                aspect="auto",
            )
            for (i, j), value in np.ndenumerate(grid):
                if np.isfinite(value):
                    bright = hi > lo and (np.log10(value) - lo) / (hi - lo) > 0.6
                    colour = "k" if bright else "w"
                    ax.text(
                        j, i, f"{value:.2g}", ha="center", va="center", fontsize=6, color=colour
                    )
            ax.set_title(c, fontsize=9)
            ax.set_yticks(range(len(labels[0])), labels[0], fontsize=7)
            ax.set_xticks(range(len(labels[1])), labels[1], fontsize=6, rotation=60)
            ax.set_ylabel(axes[0], fontsize=8)
            ax.set_xlabel(axes[1] or "", fontsize=8)
        fig.colorbar(image, ax=panels[0].tolist(), label=f"log10 peak error [{unit}]")
        path = out / f"map_{name}.png"
        fig.suptitle(f"{sweep.scenario.name}: {name}, peak error during the pushes")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def outcome_counts(rows: list[dict]) -> dict[str, int]:
    """How many points had each outcome."""
    counts: dict[str, int] = {}
    for row in rows:
        outcome = row.get("outcome") or "error"
        counts[outcome] = counts.get(outcome, 0) + 1
    return counts


def write_outcome_map(sweep, rows: list[dict], out: Path) -> Path:
    """map_outcome.png: each point's outcome over two grid axes (the worst over any other
    axis), one panel per controller, with its peak error after `hold.after` in mm."""
    from drake_prioctl.analysis.figures import plt

    axes = map_axes(sweep) or [sweep.paths[0]]
    if len(axes) == 1:
        axes = [axes[0], None]
    labels = [[value_text(v) for v in sweep.grid[a]] if a else [""] for a in axes]
    order = list(OUTCOME_COLOURS)
    fig, panels = plt.subplots(
        1,
        len(sweep.controllers),
        figsize=(1.5 + 1.1 * len(labels[1]) * len(sweep.controllers), 1.4 + 0.5 * len(labels[0])),
        squeeze=False,
        layout="constrained",
    )
    for ax, c in zip(panels[0], sweep.controllers, strict=True):
        worst = np.full((len(labels[0]), len(labels[1])), -1)
        text = np.full(worst.shape, "", dtype=object)
        for row in rows:
            if row["controller"] != c or row.get("outcome", "") not in OUTCOME_COLOURS:
                continue
            i = labels[0].index(row[axes[0]])
            j = labels[1].index(row[axes[1]]) if axes[1] else 0
            rank = order.index(row["outcome"])
            if rank > worst[i, j]:
                worst[i, j] = rank
                # A caught point's error after the catch is the fallback's, not the loop's.
                peak, engaged = row.get("peak_error_after", ""), row.get("engaged_s", "")
                if row["outcome"].startswith("caught") and engaged:
                    detail = f"\nat {float(engaged):.2f} s"
                else:
                    detail = f"\n{1e3 * float(peak):.2g} mm" if peak else ""
                text[i, j] = OUTCOME_COLOURS[row["outcome"]][1] + detail
        image = np.ones((*worst.shape, 3))
        for (i, j), rank in np.ndenumerate(worst):
            if rank >= 0:
                colour = OUTCOME_COLOURS[order[rank]][0].lstrip("#")
                image[i, j] = [int(colour[k : k + 2], 16) / 255.0 for k in (0, 2, 4)]
                ax.text(j, i, text[i, j], ha="center", va="center", fontsize=6, color="k")
        ax.imshow(image, aspect="auto")
        ax.set_title(c, fontsize=9)
        ax.set_yticks(range(len(labels[0])), labels[0], fontsize=7)
        ax.set_xticks(range(len(labels[1])), labels[1], fontsize=7)
        ax.set_ylabel(axes[0], fontsize=8)
        ax.set_xlabel(axes[1] or "", fontsize=8)
    hold = sweep.hold
    fig.suptitle(
        f"{sweep.scenario.name}: level {hold['level']} within {1e3 * hold['tolerance']:g} mm "
        f"from {hold['after']:g} s, or caught within {1e3 * hold['catch_within']:g} ms",
        fontsize=9,
    )
    path = out / "map_outcome.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
