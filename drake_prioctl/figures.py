"""Paper-style figures of a run, from its metrics.json and log.npz alone (matplotlib, PNG).

- tasks.png: per level, each task's error — force in N (Fig 5 top), position in mm per axis
  (Figs 5, 8, 12, 13), orientation as η and ε (Fig 11 top).
- torques.png: the observer's estimate of the external torque per joint beside the ground truth
  Σ JᵀF of the pushes (Fig 6 top vs middle).
- force.png: the measured tip force components (Fig 6 bottom), when the run has a sensor.
- joints.png: the joint trajectories (Fig 14 bottom).
Push intervals are shaded and labelled A, B, … and the approach interval "I" (Fig 5).
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

_AXIS_COLOURS = {"x": "tab:red", "y": "tab:green", "z": "tab:blue"}


#: Shading of the safety layer's intervals: the §5.4 fallback ("S") and singular levels ("σ").
_SAFETY_COLOURS = {"S": "#f6d5d5", "σ": "#f8e7c4"}


def _intervals(metrics: dict) -> list[dict]:
    """The push intervals, then the fallback's and the singularity events' (safety layer)."""
    out = list(metrics.get("intervals", []))
    events = metrics.get("safety", {}).get("events", [])
    engaged = [e["t"] for e in events if e["kind"] == "engage"]
    released = [e["t"] for e in events if e["kind"] == "release"]
    end = metrics.get("duration_s", 0.0)
    for i, start in enumerate(engaged):
        out.append({"label": "S", "start": start, "end": released[i] if i < len(released) else end})
    for e in metrics.get("singularity", {}).get("events", []):
        out.append({"label": "σ", "start": e["start"], "end": e["end"]})
    return out


def _shade(ax, intervals, label: bool) -> None:
    for iv in intervals:
        colour = "0.85" if iv["label"] != "I" else "#dfe8f5"
        colour = _SAFETY_COLOURS.get(iv["label"], colour)
        alpha = 0.6 if iv["label"] in _SAFETY_COLOURS else 1.0  # pushes show through
        ax.axvspan(iv["start"], iv["end"], color=colour, zorder=0, lw=0, alpha=alpha)
        if label:
            ax.text(
                0.5 * (iv["start"] + iv["end"]),
                1.02,
                iv["label"],
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="bottom",
                fontsize=9,
                fontweight="bold",
            )


def _save(fig, path: Path, title: str) -> None:
    """Title, lay out, write the PNG and free the figure."""
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _task_columns(metrics: dict) -> list[tuple[dict, slice]]:
    """Each task with its columns in error_level_<k>."""
    out, start = [], {}
    for task in metrics["tasks"]:
        k = task["level"]
        a = start.get(k, 0)
        out.append((task, slice(a, a + task["dim"])))
        start[k] = a + task["dim"]
    return out


def _title(metrics: dict, what: str) -> str:
    observer = "observer on" if metrics["observer"] else "observer off"
    return f"{metrics['scenario']} ({metrics.get('robot', '')}, {observer}): {what}"


def _task_rows(metrics: dict) -> list[tuple[dict, slice, str]]:
    rows = []
    for task, cols in _task_columns(metrics):
        if task["kind"] == "orientation":
            rows.append((task, cols, "eta"))
            rows.append((task, cols, "eps"))
        else:
            rows.append((task, cols, task["kind"]))
    return rows


def _plot_task(ax, task, cols, what, t, err, style="-", label_suffix="") -> None:
    e = err[:, cols]
    if what == "force":
        for j, axis in enumerate(task["axes"]):
            ax.plot(
                t,
                e[:, j],
                style,
                color=_AXIS_COLOURS[axis],
                lw=1.0,
                label=f"f̃_{axis}{label_suffix}",
            )
        ax.set_ylabel("force error [N]")
    elif what == "position":
        for j, axis in enumerate(task["axes"]):
            ax.plot(
                t,
                1e3 * e[:, j],
                style,
                color=_AXIS_COLOURS[axis],
                lw=1.0,
                label=f"{axis}{label_suffix}",
            )
        ax.set_ylabel("error [mm]")
    elif what == "eta":
        eta = np.sqrt(np.clip(1.0 - np.sum(e**2, axis=1), 0.0, 1.0))
        ax.plot(t, eta, style, color="k", lw=1.0, label=f"η{label_suffix}")
        ax.set_ylabel("η [-]")
        # Plain numbers from 0.999 (or lower) to 1: an offset axis is unreadable here.
        low = min(0.999, float(eta.min()) - 1e-4, ax.get_ylim()[0])
        ax.set_ylim(low, 1.0 + 0.05 * (1.0 - low))
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
    else:
        for j, axis in enumerate("xyz"):
            ax.plot(
                t,
                e[:, j],
                style,
                color=_AXIS_COLOURS[axis],
                lw=1.0,
                label=f"ε_{axis}{label_suffix}",
            )
        ax.set_ylabel("ε [-]")
    kind = {"eta": "orientation η", "eps": "orientation ε"}.get(what, what)
    ax.text(
        0.01,
        0.94,
        f"level {task['level']}: {task['name']} ({kind})",
        transform=ax.transAxes,
        fontsize=9,
        va="top",
        ha="left",
        bbox={"facecolor": "white", "edgecolor": "0.7", "alpha": 0.9, "pad": 2},
    )


def plot_tasks(metrics: dict, log: dict, path: Path, other: tuple[dict, dict] | None = None):
    """tasks.png; with `other` = (metrics, log) of a second run, both on the same axes (dashed)."""
    rows = _task_rows(metrics)
    t = log["t"]
    fig, axes = plt.subplots(
        len(rows), 1, figsize=(9, 1.9 * len(rows) + 0.8), sharex=True, squeeze=False
    )
    for ax, (task, cols, what) in zip(axes[:, 0], rows, strict=True):
        _shade(ax, _intervals(metrics), label=ax is axes[0, 0])
        err = log[f"error_level_{task['level']}"]
        on = " (observer on)" if metrics["observer"] else " (observer off)"
        _plot_task(ax, task, cols, what, t, err, "-", on if other else "")
        if other is not None:
            m2, log2 = other
            off = " (observer on)" if m2["observer"] else " (observer off)"
            _plot_task(
                ax, task, cols, what, log2["t"], log2[f"error_level_{task['level']}"], "--", off
            )
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=2, framealpha=0.8)
    axes[-1, 0].set_xlabel("time [s]")
    what = "task errors" if other is None else "task errors, with and without the observer"
    _save(fig, path, _title(metrics, what) if other is None else f"{metrics['scenario']}: {what}")


def plot_torques(metrics: dict, log: dict, path: Path) -> None:
    """torques.png: the estimate r per joint beside the ground truth Σ JᵀF."""
    t, r, truth = log["t"], log["r"], log["tau_true"]
    n = r.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.2 * n + 1.0), sharex=True)
    for j, ax in enumerate(axes):
        _shade(ax, _intervals(metrics), label=j == 0)
        ax.plot(t, truth[:, j], color="0.3", lw=1.6, label="pushes Σ JᵀF (truth)")
        ax.plot(t, r[:, j], color="tab:orange", lw=1.0, label="observer r (eq 21)")
        ax.set_ylabel(f"joint {j + 1}\n[Nm]", fontsize=8)
        lo, hi = ax.get_ylim()  # at least ±0.1 Nm, so numerical noise is not blown up
        mid = 0.5 * (lo + hi)
        ax.set_ylim(min(lo, mid - 0.1), max(hi, mid + 0.1))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right", ncol=2)
    axes[-1].set_xlabel("time [s]")
    _save(fig, path, _title(metrics, "external torque, estimate and ground truth"))


def plot_force(metrics: dict, log: dict, path: Path) -> None:
    """force.png: the measured force of the tool on the environment, per world axis."""
    t, f = log["t"], log["force"]
    fig, ax = plt.subplots(figsize=(9, 3.2))
    _shade(ax, _intervals(metrics), label=True)
    for j, axis in enumerate("xyz"):
        ax.plot(t, f[:, j], color=_AXIS_COLOURS[axis], lw=1.0, label=f"f_{axis}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("measured force [N]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right", ncol=3)
    _save(fig, path, _title(metrics, "tip force f_f (F/T sensor)"))


def plot_joints(metrics: dict, log: dict, path: Path) -> None:
    """joints.png: the joint trajectories, in degrees."""
    t, q = log["t"], log["q"]
    fig, ax = plt.subplots(figsize=(9, 3.6))
    _shade(ax, _intervals(metrics), label=True)
    for j in range(q.shape[1]):
        ax.plot(t, np.degrees(q[:, j]), lw=1.0, label=f"q{j + 1}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("joint angle [deg]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    _save(fig, path, _title(metrics, "joint trajectories"))


def write_figures(metrics: dict, log: dict, out_dir: Path) -> list[Path]:
    """Every figure of one run into out_dir; returns the paths."""
    out_dir = Path(out_dir)
    paths = [out_dir / "tasks.png", out_dir / "torques.png", out_dir / "joints.png"]
    plot_tasks(metrics, log, paths[0])
    plot_torques(metrics, log, paths[1])
    plot_joints(metrics, log, paths[2])
    if "force" in log:
        paths.append(out_dir / "force.png")
        plot_force(metrics, log, paths[-1])
    return paths


def comparison_table(on: dict, off: dict) -> list[dict]:
    """Peak errors during the pushes with and without the observer, and their ratio."""
    rows = []
    for a, b in zip(on["tasks"], off["tasks"], strict=True):
        ratio = (
            b["peak_error_during_pushes"] / a["peak_error_during_pushes"]
            if a["peak_error_during_pushes"] > 0
            else float("inf")
        )
        rows.append(
            {
                "task": a["name"],
                "level": a["level"],
                "units": a["units"],
                "peak_with_observer": a["peak_error_during_pushes"],
                "peak_without_observer": b["peak_error_during_pushes"],
                "ratio": ratio,
            }
        )
    return rows
