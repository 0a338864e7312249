"""The drake-prioctl command: run a scenario, export its diagram, benchmark the controller."""

import argparse
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from drake_prioctl.errors import PrioctlError, SimulationDiverged

DIAGRAM_DIR = Path(__file__).resolve().parent.parent / "diagrams"
#: How task errors are printed: SI unit of metrics.json → (scale, printed unit).
DISPLAY_UNITS = {"m": (1e3, "mm"), "rad": (180 / np.pi, "deg"), "N": (1.0, "N")}


def _summary(metrics: dict) -> str:
    lines = [
        f"{metrics['scenario']}: observer compensation {'on' if metrics['observer'] else 'off'}, "
        f"{metrics['duration_s']:.2f} s simulated in {metrics['wall_s']:.1f} s "
        f"(real-time factor {metrics['real_time_factor']:.2f}, "
        f"controller tick {metrics['controller_tick_us_median']:.0f} us median)",
        f"  {'task':<14}{'level':>6}{'peak':>12}{'peak in pushes':>16}{'rms':>12}",
    ]
    for t in metrics["tasks"]:
        scale, unit = DISPLAY_UNITS[t["units"]]
        lines.append(
            f"  {t['name']:<14}{t['level']:>6}{t['peak_error'] * scale:>9.3f} {unit:<3}"
            f"{t['peak_error_during_pushes'] * scale:>12.3f} {unit:<3}"
            f"{t['rms_error'] * scale:>8.3f} {unit}"
        )
    for t in metrics["tasks"]:
        if t["kind"] == "force":
            first, settle = t["time_to_first_contact_s"], t["force_settling_time_s"]
            lines.append(
                f"  {t['name']}: first contact at "
                + (f"{first:.2f} s" if first is not None else "never")
                + ", settled to 0.1 N "
                + (f"{settle:.2f} s after" if settle is not None else "not before the pushes")
            )
        if t["kind"] == "orientation":
            lines.append(f"  {t['name']}: min eta {t['min_eta']:.5f}")
    o, ns, a = metrics["observer_estimate"], metrics["nullspace"], metrics["priority_audit"]
    lines.append(
        f"  observer estimate error: peak {o['peak_error']:.3f} Nm, rms {o['rms_error']:.3f} Nm "
        f"(peak push torque {o['peak_true']:.2f} Nm)"
    )
    lines.append(
        f"  null space: peak deflection {ns['peak_joint_deflection']:.4f} rad, "
        f"final error {ns['final_joint_error']:.4f} rad"
    )
    lines.append(
        f"  priority audit: eq 13 residual {a['eq13_max_residual']:.1e}, "
        f"eq 14 residual {a['eq14_max_residual']:.1e}"
    )
    if "limits" in metrics:
        lim, sing, safe = metrics["limits"], metrics["singularity"], metrics["safety"]
        lines.append(
            f"  safety: torque demand peak {lim['peak_demand_ratio']:.2f} and applied "
            f"{lim['peak_applied_ratio']:.2f} of the limits, {lim['saturated_fraction']:.1%} "
            f"of ticks limited; {len(sing['events'])} singular-level events; "
            f"{sum(e['kind'] == 'engage' for e in safe['events'])} fallbacks "
            f"({safe['fallback_s']:.2f} s)"
        )
    return "\n".join(lines)


class Progress:
    """A one-line progress bar on a terminal: simulated time, real-time factor, ETA."""

    def __init__(self, stream=None, width: int = 30):
        self.stream = stream or sys.stderr
        self.width = width
        self.enabled = self.stream.isatty()

    def __call__(self, t: float, duration: float, wall: float) -> None:
        if not self.enabled or duration <= 0 or wall < 2.0:  # quiet on short runs
            return
        done = min(t / duration, 1.0)
        rtf = t / wall if wall > 0 else 0.0
        eta = (duration - t) / rtf if rtf > 0 else float("inf")
        bar = "#" * int(done * self.width) + "-" * (self.width - int(done * self.width))
        self.stream.write(
            f"\r[{bar}] {t:6.2f}/{duration:.2f} s  real-time factor {rtf:4.2f}  ETA {eta:5.1f} s"
        )
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\r" + " " * (self.width + 60) + "\r")
            self.stream.flush()


def _scenario_from_args(args):
    from drake_prioctl.overrides import apply_overrides, for_robot, parse_assignment
    from drake_prioctl.scenarios import load_scenario

    scenario = load_scenario(args.scenario)
    scenario = for_robot(scenario, getattr(args, "robot", None))
    return apply_overrides(scenario, [parse_assignment(a) for a in getattr(args, "set", [])])


def _run_one(scenario, out: str, compensate, args):
    from drake_prioctl.run import simulate

    progress = Progress()
    try:
        metrics, log = simulate(
            scenario,
            out_dir=out,
            compensate=compensate,
            duration=args.duration,
            live=getattr(args, "meshcat", False),
            progress=progress,
        )
    finally:
        progress.close()
    return metrics, log


def cmd_run(args) -> int:
    from drake_prioctl.run import prepare_output

    scenario = _scenario_from_args(args)
    robot = f"_{args.robot}" if args.robot else ""
    out = args.out or f"out/{scenario.name}{robot}{'_no_observer' if args.no_observer else ''}"
    prepare_output(out)
    metrics, _ = _run_one(scenario, out, False if args.no_observer else None, args)
    print(_summary(metrics))
    print(
        f"wrote {out}/: metrics.json, log.npz, tasks.png, torques.png, joints.png"
        + (", force.png" if any(t["kind"] == "force" for t in metrics["tasks"]) else "")
        + ", replay.html"
    )
    return 0


def cmd_compare(args) -> int:
    from drake_prioctl.figures import comparison_table, plot_tasks
    from drake_prioctl.run import prepare_output

    scenario = _scenario_from_args(args)
    out = Path(args.out or f"out/{scenario.name}_compare")
    prepare_output(out / "observer")
    prepare_output(out / "no_observer")
    on, log_on = _run_one(scenario, str(out / "observer"), True, args)
    print(_summary(on))
    off, log_off = _run_one(scenario, str(out / "no_observer"), False, args)
    print(_summary(off))
    plot_tasks(on, log_on, out / "compare_tasks.png", other=(off, log_off))
    table = comparison_table(on, off)
    (out / "compare.json").write_text(json.dumps(table, indent=2) + "\n")
    print(f"{scenario.name}: peak task error during the pushes, with and without the observer")
    print(f"  {'task':<16}{'level':>6}{'with':>14}{'without':>14}{'ratio':>9}")
    for row in table:
        scale, unit = DISPLAY_UNITS[row["units"]]
        print(
            f"  {row['task']:<16}{row['level']:>6}{row['peak_with_observer'] * scale:>10.3f} "
            f"{unit:<3}{row['peak_without_observer'] * scale:>10.3f} {unit:<3}"
            f"{row['ratio']:>8.1f}x"
        )
    print(f"wrote {out}/compare_tasks.png, {out}/compare.json and both runs' folders")
    return 0


def cmd_list(args) -> int:
    from drake_prioctl.scenarios import load_scenario, scenario_names

    for name in scenario_names():
        s = load_scenario(name)
        robots = ", ".join([s.robot, *sorted(s.robot_variants)])
        print(f"{name:<8} {s.description}  [robots: {robots}]")
    return 0


def stable_graphviz(dot: str) -> str:
    """`dot` with Drake's system ids renumbered by first appearance.

    GetGraphvizString names nodes and clusters after system ids, which depend on how many systems
    the process created before, and lists edges in an order that varies between processes;
    renumbering and sorting the edges make the file a function of the diagram alone.
    """
    ids: dict[str, str] = {}

    def renumber(match: re.Match) -> str:
        key = match.group(2)
        ids.setdefault(key, str(len(ids)))
        return match.group(1) + ids[key]

    lines = re.sub(r"(digraph _|cluster|\bs)(\d+)", renumber, dot).split("\n")
    # Edges come in an order that varies between processes: sort each run of edge lines.
    out: list[str] = []
    run: list[str] = []
    for line in lines + [""]:
        if " -> " in line:
            run.append(line)
            continue
        out += sorted(run)
        run = []
        out.append(line)
    return "\n".join(out[:-1])


def write_diagram(name: str, out_dir: Path = DIAGRAM_DIR) -> list[Path]:
    """Write <out_dir>/<name>.dot, and .svg when graphviz's `dot` is installed."""
    from drake_prioctl.builder import build_scenario
    from drake_prioctl.scenarios import load_scenario

    built = build_scenario(load_scenario(name))
    out_dir.mkdir(parents=True, exist_ok=True)
    dot = out_dir / f"{built.scenario.name}.dot"
    dot.write_text(stable_graphviz(built.diagram.GetGraphvizString(max_depth=1)))
    written = [dot]
    if shutil.which("dot"):
        svg = dot.with_suffix(".svg")
        subprocess.run(["dot", "-Tsvg", str(dot), "-o", str(svg)], check=True)
        written.append(svg)
    return written


def cmd_diagram(args) -> int:
    from drake_prioctl.scenarios import scenario_names

    if args.all == bool(args.scenario):
        print("drake-prioctl: error: give a scenario or --all", file=sys.stderr)
        return 2
    for name in scenario_names() if args.all else [args.scenario]:
        for path in write_diagram(name, Path(args.out) if args.out else DIAGRAM_DIR):
            print(f"wrote {path}")
    if not shutil.which("dot"):
        print("graphviz `dot` not found: .svg skipped (apt-get install graphviz)")
    return 0


def tick_benchmark(name: str = "case3", samples: int = 500, seed: int = 0) -> dict:
    """Median and 90th-percentile time of one controller tick — every controller system evaluated
    once at a fresh state, the observer's update and the sensor included — over states near the
    scenario's q_initial."""
    from drake_prioctl.builder import build_scenario
    from drake_prioctl.scenarios import load_scenario

    built = build_scenario(load_scenario(name))
    ctx = built.diagram.CreateDefaultContext()
    plant_ctx = built.plant.GetMyMutableContextFromRoot(ctx)
    total = built.systems["torque_sum"]
    total_ctx = total.GetMyContextFromRoot(ctx)
    obs = built.systems["observer"]
    obs_ctx = obs.GetMyContextFromRoot(ctx)
    rng = np.random.default_rng(seed)
    q0 = np.asarray(built.scenario.q_initial)
    times = []
    for _ in range(samples):
        x = np.r_[q0 + 0.05 * rng.standard_normal(q0.size), 0.2 * rng.standard_normal(q0.size)]
        built.plant.SetPositionsAndVelocities(plant_ctx, x)
        t0 = time.perf_counter()
        total.get_output_port().Eval(total_ctx)
        obs.EvalUniquePeriodicDiscreteUpdate(obs_ctx)
        times.append(time.perf_counter() - t0)
    times = np.asarray(times[10:]) * 1e6
    return {"median_us": float(np.median(times)), "p90_us": float(np.percentile(times, 90))}


def cmd_bench(args) -> int:
    from drake_prioctl.run import simulate
    from drake_prioctl.scenarios import load_scenario, scenario_names

    names = args.scenario or scenario_names()
    results = []
    for name in names:
        tick = tick_benchmark(name)
        metrics, _ = simulate(load_scenario(name), duration=args.duration)
        result = {
            "scenario": name,
            "tick_median_us": round(tick["median_us"], 1),
            "tick_p90_us": round(tick["p90_us"], 1),
            "in_run_tick_median_us": round(metrics["controller_tick_us_median"], 1),
            "real_time_factor": round(metrics["real_time_factor"], 3),
            "simulated_s": metrics["duration_s"],
            "wall_s": round(metrics["wall_s"], 2),
        }
        results.append(result)
        print(
            f"{name}: controller tick median {tick['median_us']:.0f} us (p90 "
            f"{tick['p90_us']:.0f}, in run {metrics['controller_tick_us_median']:.0f}), "
            f"real-time factor {metrics['real_time_factor']:.2f} "
            f"({metrics['duration_s']:.1f} s in {metrics['wall_s']:.1f} s)"
        )
    print("targets: tick <= 150 us; real-time factor >= 2 (case3), >= 1 (case1, contact)")
    print(json.dumps(results))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="drake-prioctl",
        description="Prioritized, observer-compensated, null-space-compliant control on Drake.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    def scenario_args(p):
        p.add_argument("scenario", help="a shipped scenario (see `list`) or a scenario .yaml file")
        p.add_argument("--out", help="output folder (default out/<scenario>...)")
        p.add_argument("--duration", type=float, help="override the simulated time [s]")
        p.add_argument(
            "--set",
            action="append",
            default=[],
            metavar="PATH=VALUE",
            help="override a field, e.g. observer.gain=50 or pushes[0].force=[0,30,0]",
        )
        p.add_argument("--robot", help="run on another robot the scenario maps (e.g. iiwa14)")
        p.add_argument("--meshcat", action="store_true", help="show the run live in Meshcat")

    run = sub.add_parser("run", help="simulate a scenario: metrics, log, figures, replay.html")
    scenario_args(run)
    run.add_argument("--no-observer", action="store_true", help="switch the compensation off")
    run.set_defaults(func=cmd_run)
    compare = sub.add_parser("compare", help="run with and without the observer, on one figure")
    scenario_args(compare)
    compare.set_defaults(func=cmd_compare)
    listing = sub.add_parser("list", help="the shipped scenarios")
    listing.set_defaults(func=cmd_list)
    diagram = sub.add_parser("diagram", help="write diagrams/<scenario>.dot (and .svg)")
    diagram.add_argument("scenario", nargs="?")
    diagram.add_argument("--all", action="store_true", help="every shipped scenario")
    diagram.add_argument("--out", help="folder (default diagrams/)")
    diagram.set_defaults(func=cmd_diagram)
    bench = sub.add_parser("bench", help="print the controller tick and the real-time factor")
    bench.add_argument("scenario", nargs="*", help="scenarios (default: every shipped one)")
    bench.add_argument("--duration", type=float, help="override the simulated time [s]")
    bench.set_defaults(func=cmd_bench)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except SimulationDiverged as e:
        out = getattr(args, "out", None)
        print(
            f"drake-prioctl: error: {e} (log, metrics and figures up to it were written"
            + (f" to {out})" if out else ")"),
            file=sys.stderr,
        )
        return 1
    except PrioctlError as e:
        print(f"drake-prioctl: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
