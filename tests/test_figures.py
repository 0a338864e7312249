"""The figures: no legend hides data, and each shows the quantity a reader needs to see."""

import numpy as np
import pytest
from matplotlib.legend import Legend
from matplotlib.transforms import Bbox

from drake_prioctl.analysis import figures
from drake_prioctl.run import simulate
from drake_prioctl.scenario_world import PushConfig
from drake_prioctl.scenarios import load_scenario


def _with_early_push(name: str, start: float, end: float):
    """A shipped case with one push on link 4 in [start, end], the rest dropped."""
    scenario = load_scenario(name)
    scenario.pushes = [
        PushConfig(
            body="lwr_4_link",
            point=[0.0, 0.0, 0.1],
            force=[0.0, 15.0, 0.0],
            start=start,
            end=end,
            ramp=0.1,
        )
    ]
    return scenario


@pytest.fixture(scope="module")
def runs():
    """Short runs of Case I (approach, contact, one push) and Case II (one push)."""
    out = {}
    for name, start, end, duration in (("case1", 1.5, 1.9, 2.0), ("case2", 0.1, 0.4, 0.5)):
        out[name] = simulate(_with_early_push(name, start, end), duration=duration, replay=False)
    return out


def _legends(fig) -> list[Legend]:
    found = list(fig.legends)
    for ax in fig.axes:
        if ax.get_legend() is not None:
            found.append(ax.get_legend())
    return found


def _overlaps(fig) -> list[str]:
    """Each (legend, line) pair where a drawn point of the line lies inside the legend box."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    found = []
    for legend in _legends(fig):
        box: Bbox = legend.get_window_extent(renderer)
        for ax in fig.axes:
            clip = ax.get_window_extent(renderer)
            for line in ax.get_lines():
                xy = line.get_transform().transform(line.get_xydata())
                xy = xy[np.all(np.isfinite(xy), axis=1)]
                shown = (
                    (xy[:, 0] >= clip.x0)
                    & (xy[:, 0] <= clip.x1)
                    & (xy[:, 1] >= clip.y0)
                    & (xy[:, 1] <= clip.y1)
                )
                visible = xy[shown]
                inside = (
                    (visible[:, 0] > box.x0)
                    & (visible[:, 0] < box.x1)
                    & (visible[:, 1] > box.y0)
                    & (visible[:, 1] < box.y1)
                )
                if inside.any():
                    title = legend.get_title().get_text() or "legend"
                    found.append(f"{title!r} covers {line.get_label()!r}")
    return found


@pytest.mark.parametrize("name", ["case1", "case2"])
def test_no_legend_overlaps_a_plotted_line(runs, name):
    """In every figure of a run, and in the compare figure, no legend box (with the panel
    label it carries as its title) covers a point of any plotted line."""
    metrics, log = runs[name]
    makers = dict(figures.FIGURES)
    if "force" not in log:
        makers.pop("force.png")
    off_metrics = dict(metrics, observer=False)
    makers["compare_tasks.png"] = lambda m, lg: figures.tasks_figure(m, lg, (off_metrics, lg))
    for figure_name, make in makers.items():
        fig = make(metrics, log)
        assert _legends(fig), f"{figure_name} has no legend"
        assert not _overlaps(fig), f"{figure_name}: {_overlaps(fig)}"
        figures.plt.close(fig)


def test_overlap_check_sees_a_covered_line():
    """The overlap check itself fails on a legend drawn over data (so the test above can fail)."""
    fig, ax = figures.plt.subplots()
    ax.plot(np.linspace(0, 1, 50), np.full(50, 0.95), label="top line")
    ax.set_ylim(0, 1)
    ax.legend(loc="upper right")
    assert _overlaps(fig)
    figures.plt.close(fig)


def test_force_panels(runs):
    """Case I's tasks.png has a force panel zoomed on the push, scaled to the push's errors; the
    first logged force (t = 0) is not the tool's weight; force.png has a push-window axis."""
    metrics, log = runs["case1"]
    assert np.allclose(log["force"][0], 0.0), log["force"][0]
    fig = figures.tasks_figure(metrics, log)
    full, zoom = fig.axes[0], fig.axes[1]
    assert zoom.get_xlim()[0] > 1.4 and zoom.get_xlim()[1] < 2.1
    in_push = (log["t"] >= 1.5) & (log["t"] <= 1.9)
    peak = np.abs(log["error_level_1"][in_push, 0]).max()
    span = np.diff(zoom.get_ylim())[0]
    assert span < 0.2 * np.diff(full.get_ylim())[0]
    assert span < 4 * max(peak, 1e-3)
    figures.plt.close(fig)
    fig = figures.force_figure(metrics, log)
    assert len(fig.axes) == 2 and fig.axes[1].get_xlim()[0] > 1.4
    figures.plt.close(fig)


def test_eta_on_a_log_axis(runs):
    """Case II's η row shows 1 − η on a log axis, equal to 1 − sqrt(1 − |ε|²)."""
    metrics, log = runs["case2"]
    fig = figures.tasks_figure(metrics, log)
    eta_axes = [ax for ax in fig.axes if ax.get_ylabel().startswith("1 − η")]
    assert len(eta_axes) == 1 and eta_axes[0].get_yscale() == "log"
    task = next(t for t in metrics["tasks"] if t["kind"] == "orientation")
    cols = figures._task_columns(metrics)[metrics["tasks"].index(task)][1]
    eps = log[f"error_level_{task['level']}"][:, cols]
    expected = 1.0 - np.sqrt(1.0 - np.sum(eps**2, axis=1))
    big = expected > 1e-12
    plotted = eta_axes[0].get_lines()[0].get_ydata()
    assert np.allclose(plotted[big], expected[big], rtol=1e-6)
    figures.plt.close(fig)


def test_torque_residual_and_joint_deflection(runs):
    """torques.png plots r − Σ JᵀF per joint; joints.png plots q − q_d in degrees."""
    metrics, log = runs["case1"]
    fig = figures.torques_figure(metrics, log)
    n = log["r"].shape[1]
    residuals = [ax.get_lines()[0].get_ydata() for ax in fig.axes[1::2]]
    assert len(residuals) == n
    assert np.allclose(np.array(residuals).T, log["r"] - log["tau_true"])
    figures.plt.close(fig)
    fig = figures.joints_figure(metrics, log)
    q_d = np.asarray(metrics["nullspace"]["q_desired"])
    lines = [line.get_ydata() for line in fig.axes[0].get_lines()]
    assert np.allclose(np.array(lines).T, np.degrees(log["q"] - q_d))
    figures.plt.close(fig)
