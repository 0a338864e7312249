"""Paper-style figures of a run, from its metrics.json and log.npz alone (matplotlib, PNG).

- tasks.png: per level, each task's error — force in N (Fig 5 top), position in mm per axis
  (Figs 5, 8, 12, 13), orientation as 1 − η on a log axis and ε (Fig 11 top). A force task has a
  second panel zoomed on the pushes, whose errors are far below the approach's.
- torques.png: per joint, the observer's estimate of the external torque beside the ground truth
  Σ JᵀF of the pushes (Fig 6 top vs middle), and on the right the estimate minus the truth.
- force.png: the measured tip force components (Fig 6 bottom), when the run has a sensor, over the
  whole run and zoomed on the pushes.
- joints.png: q − q_d per joint, the null space's yielding (Fig 14 bottom).
Push intervals are shaded and labelled A, B, … and the approach interval "I" (Fig 5). Legends
and panel labels sit outside the axes, so they never hide data.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

_AXIS_COLOURS = {"x": "tab:red", "y": "tab:green", "z": "tab:blue"}
#: 1 − η below this is drawn at this value: the log axis needs a floor (η = 1 to rounding).
ETA_FLOOR = 1e-16


#: Shading of the safety layer's intervals: the §5.4 fallback ("S") and singular levels ("σ").
_SAFETY_COLOURS = {"S": "#f6d5d5", "σ": "#f8e7c4"}


def _intervals(metrics: dict) -> list[dict]:
    """The push intervals, then the fallback's and the singularity events' (safety layer)."""
    out = list(metrics.get("intervals", []))
    events = metrics.get("safety", {}).get("events", [])
    engaged = [e["t"] for e in events if e["kind"] in ("engage", "singular_start")]
    released = [e["t"] for e in events if e["kind"] == "release"]
    end = metrics.get("duration_s", 0.0)
    for i, start in enumerate(engaged):
        out.append({"label": "S", "start": start, "end": released[i] if i < len(released) else end})
    for e in metrics.get("singularity", {}).get("events", []):
        out.append({"label": "σ", "start": e["start"], "end": e["end"]})
    return out


def _shade(ax, intervals, label: bool, within: tuple[float, float]) -> None:
    """Shade the intervals; with `label`, letter those whose middle is `within` the x range
    shown (a letter beyond it would stretch the figure)."""
    for iv in intervals:
        colour = "0.85" if iv["label"] != "I" else "#dfe8f5"
        colour = _SAFETY_COLOURS.get(iv["label"], colour)
        alpha = 0.6 if iv["label"] in _SAFETY_COLOURS else 1.0  # pushes show through
        ax.axvspan(iv["start"], iv["end"], color=colour, zorder=0, lw=0, alpha=alpha)
        middle = 0.5 * (iv["start"] + iv["end"])
        if label and within[0] <= middle <= within[1]:
            ax.text(
                middle,
                1.02,
                iv["label"],
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="bottom",
                fontsize=9,
                fontweight="bold",
            )


def _legend(ax, title: str | None = None, fontsize: int = 7) -> None:
    """The legend (with the panel's label as its title) to the right of the axes."""
    ax.legend(
        fontsize=fontsize,
        title=title,
        title_fontsize=8,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        borderaxespad=0.0,
        alignment="left",
    )


def _new_figure(rows: int, cols: int, height: float, width: float = 11.0, sharex=False):
    return plt.subplots(
        rows, cols, figsize=(width, height), sharex=sharex, squeeze=False, layout="constrained"
    )


def _save(fig: Figure, path: Path) -> None:
    """Write the PNG and free the figure."""
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def push_window(metrics: dict, t: np.ndarray) -> tuple[float, float] | None:
    """From the start of the first push to the end of the last, within the logged times `t`
    (None when no push happens in them) [s]."""
    pushes = [iv for iv in metrics.get("intervals", []) if iv["label"] != "I"]
    a = min((iv["start"] for iv in pushes), default=np.inf)
    b = min(max((iv["end"] for iv in pushes), default=-np.inf), float(t[-1]))
    return (float(a), float(b)) if a < b else None


def _zoom(ax, t: np.ndarray, window: tuple[float, float], margin: float = 0.05) -> None:
    """x limited to `window`, y to the lines' values inside it."""
    a, b = window
    pad = margin * (b - a)
    ax.set_xlim(a - pad, b + pad)
    inside = (t >= a - pad) & (t <= b + pad)
    values = [line.get_ydata()[inside] for line in ax.get_lines() if len(line.get_ydata())]
    values = np.concatenate(values) if values else np.zeros(1)
    lo, hi = float(values.min()), float(values.max())
    half = max(0.55 * (hi - lo), 1e-3)
    mid = 0.5 * (lo + hi)
    ax.set_ylim(mid - half, mid + half)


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
    if metrics.get("controller", "prioritized") != "prioritized":
        observer = metrics["controller"]  # a baseline: no observer
    return f"{metrics['scenario']} ({metrics.get('robot', '')}, {observer}): {what}"


def _task_rows(metrics: dict, window) -> list[tuple[dict, slice, str]]:
    rows = []
    for task, cols in _task_columns(metrics):
        if task["kind"] == "orientation":
            rows.append((task, cols, "eta"))
            rows.append((task, cols, "eps"))
        elif task["kind"] == "force" and window is not None:
            rows.append((task, cols, "force"))
            rows.append((task, cols, "force_pushes"))
        else:
            rows.append((task, cols, task["kind"]))
    return rows


def one_minus_eta(eps: np.ndarray) -> np.ndarray:
    """1 − η from the vector part ε of the unit quaternion error (η ≥ 0), floored at ETA_FLOOR.

    Computed as |ε|² / (1 + η), which keeps its digits where 1 − η itself would round to 0.
    """
    s2 = np.clip(np.sum(eps**2, axis=1), 0.0, 1.0)
    return np.maximum(s2 / (1.0 + np.sqrt(1.0 - s2)), ETA_FLOOR)


def _plot_task(ax, task, cols, what, t, err, style="-", label_suffix="") -> None:
    e = err[:, cols]
    if what in ("force", "force_pushes"):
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
        ax.semilogy(t, one_minus_eta(e), style, color="k", lw=1.0, label=f"1 − η{label_suffix}")
        ax.set_ylabel("1 − η [-]")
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


def _panel_label(task: dict, what: str) -> str:
    kind = {
        "eta": "orientation, 1 − η",
        "eps": "orientation ε",
        "force_pushes": "force, during the pushes",
    }.get(what, what)
    return f"level {task['level']}: {task['name']}\n({kind})"


def tasks_figure(metrics: dict, log: dict, other: tuple[dict, dict] | None = None) -> Figure:
    """The task errors; with `other` = (metrics, log) of a second run, both on the same axes."""
    t = log["t"]
    window = push_window(metrics, t)
    rows = _task_rows(metrics, window)
    fig, axes = _new_figure(len(rows), 1, 1.9 * len(rows) + 0.8)
    for ax, (task, cols, what) in zip(axes[:, 0], rows, strict=True):
        zoomed = what == "force_pushes"
        _shade(
            ax,
            _intervals(metrics),
            label=ax is axes[0, 0] or zoomed,
            within=window if zoomed else (t[0], t[-1]),
        )
        err = log[f"error_level_{task['level']}"]
        on = " (observer on)" if metrics["observer"] else " (observer off)"
        _plot_task(ax, task, cols, what, t, err, "-", on if other else "")
        if other is not None:
            m2, log2 = other
            off = " (observer on)" if m2["observer"] else " (observer off)"
            _plot_task(
                ax, task, cols, what, log2["t"], log2[f"error_level_{task['level']}"], "--", off
            )
        if what == "force_pushes":
            _zoom(ax, t, window)
        else:
            ax.set_xlim(t[0], t[-1])
        ax.grid(alpha=0.3)
        _legend(ax, _panel_label(task, what))
    axes[-1, 0].set_xlabel("time [s]")
    what = "task errors" if other is None else "task errors, with and without the observer"
    fig.suptitle(_title(metrics, what) if other is None else f"{metrics['scenario']}: {what}")
    return fig


def plot_tasks(metrics: dict, log: dict, path: Path, other: tuple[dict, dict] | None = None):
    """tasks.png; with `other` = (metrics, log) of a second run, both on the same axes (dashed)."""
    _save(tasks_figure(metrics, log, other), path)


def torques_figure(metrics: dict, log: dict) -> Figure:
    """Per joint: the estimate r beside the ground truth Σ JᵀF (left), r − Σ JᵀF (right)."""
    t, r, truth = log["t"], log["r"], log["tau_true"]
    n = r.shape[1]
    observed = metrics.get("observer_estimate") is not None
    fig, axes = _new_figure(n, 2, 1.2 * n + 1.6, width=12.0, sharex=True)
    for j in range(n):
        left, right = axes[j]
        for ax in (left, right):
            _shade(ax, _intervals(metrics), label=j == 0, within=(t[0], t[-1]))
            ax.grid(alpha=0.3)
        left.plot(t, truth[:, j], color="0.3", lw=1.6, label="pushes Σ JᵀF (truth)")
        if observed:  # a baseline's run has no observer
            left.plot(t, r[:, j], color="tab:orange", lw=1.0, label="observer r (eq 21)")
            right.plot(t, r[:, j] - truth[:, j], color="tab:purple", lw=1.0, label="r − Σ JᵀF")
        left.set_ylabel(f"joint {j + 1}\n[Nm]", fontsize=8)
        # At least ±0.1 Nm and ±0.01 Nm, so that numerical noise is not blown up.
        for ax, least in ((left, 0.1), (right, 0.01)):
            lo, hi = ax.get_ylim()
            mid = 0.5 * (lo + hi)
            ax.set_ylim(min(lo, mid - least), max(hi, mid + least))
    axes[0, 0].set_xlim(t[0], t[-1])
    axes[0, 0].set_title("estimate and truth", fontsize=9, loc="left", pad=14)
    axes[0, 1].set_title("estimate − truth", fontsize=9, loc="left", pad=14)
    handles = [line for ax in axes[0] for line in ax.get_lines()]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.suptitle(_title(metrics, "external torque, estimate and ground truth"))
    return fig


def force_figure(metrics: dict, log: dict) -> Figure:
    """The measured tip force per world axis; a second axis zoomed on the pushes."""
    t, f = log["t"], log["force"]
    window = push_window(metrics, t)
    panels = 1 if window is None else 2
    fig, axes = _new_figure(panels, 1, 3.0 * panels + 0.6)
    for k, ax in enumerate(axes[:, 0]):
        _shade(ax, _intervals(metrics), label=True, within=window if k else (t[0], t[-1]))
        # The zoom shows the change since the first push began: the pushes' tenths of a newton
        # beside a set point of several.
        at = 0 if k == 0 else int(np.searchsorted(t, window[0]))
        f0 = np.zeros(3) if k == 0 else f[at]
        for j, axis in enumerate("xyz"):
            label = f"f_{axis}" if k == 0 else f"Δf_{axis} (from {f0[j]:+.2f} N)"
            ax.plot(t, f[:, j] - f0[j], color=_AXIS_COLOURS[axis], lw=1.0, label=label)
        ax.set_ylabel("measured force [N]" if k == 0 else f"f − f(t = {t[at]:.2f} s) [N]")
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        if k == 0:
            ax.set_xlim(t[0], t[-1])
            _legend(ax, "whole run", fontsize=8)
        else:
            _zoom(ax, t, window)
            _legend(ax, "during the pushes", fontsize=8)
    fig.suptitle(_title(metrics, "tip force f_f (F/T sensor)"))
    return fig


def joints_figure(metrics: dict, log: dict) -> Figure:
    """q − q_d per joint in degrees: how far the null space yields and whether it comes back."""
    t, q = log["t"], log["q"]
    q_d = np.asarray(metrics["nullspace"].get("q_desired", q[0]))
    fig, axes = _new_figure(1, 1, 3.6)
    ax = axes[0, 0]
    _shade(ax, _intervals(metrics), label=True, within=(t[0], t[-1]))
    for j in range(q.shape[1]):
        ax.plot(t, np.degrees(q[:, j] - q_d[j]), lw=1.0, label=f"q{j + 1} − q_d{j + 1}")
    ax.set_xlim(t[0], t[-1])
    ax.set_xlabel("time [s]")
    ax.set_ylabel("q − q_d [deg]")
    ax.grid(alpha=0.3)
    _legend(ax)
    fig.suptitle(_title(metrics, "joint deflection from q_d (null space)"))
    return fig


FIGURES = {
    "tasks.png": tasks_figure,
    "torques.png": torques_figure,
    "joints.png": joints_figure,
    "force.png": force_figure,
}


def write_figures(metrics: dict, log: dict, out_dir: Path) -> list[Path]:
    """Every figure of one run into out_dir (force.png when the run has a sensor); the paths."""
    out_dir = Path(out_dir)
    paths = []
    for name, make in FIGURES.items():
        if name == "force.png" and "force" not in log:
            continue
        paths.append(out_dir / name)
        _save(make(metrics, log), paths[-1])
    if (metrics.get("contact_estimation") or {}).get("events"):
        from drake_prioctl.analysis.contact_metrics import contact_figure

        paths.append(out_dir / "contact_forces.png")
        _save(contact_figure(metrics["contact_estimation"]["events"]), paths[-1])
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
