"""The drake-prioctl command: run a scenario, export its diagram, benchmark the controller."""

import argparse
import dataclasses
import hashlib
import json
import os
import shutil
import sys
import time
from pathlib import Path

from drake_prioctl import __version__
from drake_prioctl.analysis.comparison import DISPLAY_UNITS
from drake_prioctl.analysis.graphviz import DIAGRAM_DIR, write_diagram
from drake_prioctl.analysis.summary import summary
from drake_prioctl.errors import (
    ConfigError,
    PrioctlError,
    SimulationDiverged,
    caused_by_interrupt,
)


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
    scenario = apply_overrides(scenario, [parse_assignment(a) for a in getattr(args, "set", [])])
    if getattr(args, "controller", None):
        scenario.controller = args.controller
    return scenario


def scenario_folder(name: str, robot: str | None, assignments: list[str]) -> Path:
    """The default output folder of a scenario as the command line changed it.

    out/<scenario>[_<robot>][_set-<hash of the --set assignments>]/: `compare` writes there
    (compare_tasks.png, compare.json) and into its observer/ and no_observer/ subfolders, and
    `run` writes into the subfolder of its observer setting (a baseline's run, `--controller`,
    into the subfolder named after it); `compare --controllers` writes into controllers/, with
    one subfolder per controller — so a run and a compare of the same scenario, robot and
    overrides share one folder and never land in another's.
    """
    folder = name + (f"_{Path(robot).stem}" if robot else "")  # a robot file: its stem
    if assignments:
        digest = hashlib.sha1("\n".join(assignments).encode()).hexdigest()[:8]
        folder += f"_set-{digest}"
    return Path("out") / folder


def _run_one(scenario, out: Path, compensate, args, controller: str | None = None):
    from drake_prioctl.run import simulate

    if getattr(args, "unchecked", False):
        from drake_prioctl.check.command import warn_unchecked

        warn_unchecked(scenario)
    progress = Progress()
    try:
        metrics, log = simulate(
            scenario,
            out_dir=out,
            compensate=compensate,
            duration=args.duration,
            controller=controller,
            live=args.meshcat,
            progress=progress,
            overrides=args.set,
            unchecked=getattr(args, "unchecked", False),
        )
    finally:
        progress.close()
    return metrics, log


def _keep_serving(args) -> None:
    """With --meshcat, keep the page alive until Ctrl-C, unless --no-wait."""
    if not args.meshcat or args.no_wait:
        return
    from drake_prioctl.world.visualization import shared_meshcat

    url = shared_meshcat().web_url()
    print(f"Meshcat still serving at {url}; press Ctrl-C to quit", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass


def cmd_run(args) -> int:
    from drake_prioctl.run import prepare_output

    scenario = _scenario_from_args(args)
    base = scenario_folder(scenario.name, args.robot, args.set)
    if args.over_lcm:  # station and drive in one process over memq:// (drake_prioctl/lcm/)
        from drake_prioctl.lcm.commands import run_over_lcm

        return run_over_lcm(scenario, Path(args.out) if args.out else base / "over_lcm", args)
    if scenario.controller != "prioritized":  # a baseline has no observer to switch
        sub = scenario.controller
    else:
        sub = "no_observer" if args.no_observer else "observer"
    out = Path(args.out) if args.out else base / sub
    prepare_output(out)
    metrics, _ = _run_one(scenario, out, False if args.no_observer else None, args)
    print(summary(metrics))
    print(
        f"wrote {out}/: metrics.json, scenario.yaml, log.npz, tasks.png, torques.png, joints.png"
        + (", force.png" if any(t["kind"] == "force" for t in metrics["tasks"]) else "")
        + ", replay.html"
    )
    _keep_serving(args)
    return 0


def parse_controllers(text: str) -> list[str]:
    """'prioritized,osc' → ['prioritized', 'osc']; unknown or repeated names are a ConfigError."""
    from drake_prioctl.scenarios import CONTROLLERS

    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in CONTROLLERS]
    if not names or bad or len(set(names)) != len(names):
        raise ConfigError(
            "--controllers", text, f"distinct names from {list(CONTROLLERS)}, comma-separated"
        )
    return names


def compare_controllers(scenario, names: list[str], out: Path, args) -> int:
    """Run each controller on the same scenario; print and write the table and the figure."""
    from drake_prioctl.analysis.comparison import controller_table, format_table, plot_controllers
    from drake_prioctl.run import prepare_output

    for name in names:
        prepare_output(out / name)
    runs = {}
    for name in names:
        runs[name] = _run_one(scenario, out / name, None, args, controller=name)
        print(summary(runs[name][0]))
    reference = "prioritized" if "prioritized" in names else names[0]
    table = controller_table({n: m for n, (m, _) in runs.items()}, reference)
    plot_controllers(runs, out / "compare_controllers.png")
    (out / "compare.json").write_text(
        json.dumps({"scenario": scenario.name, "reference": reference, "tasks": table}, indent=2)
        + "\n"
    )
    print(format_table(scenario.name, table, reference))
    print(f"wrote {out}/compare_controllers.png, {out}/compare.json and each run's folder")
    return 0


def cmd_compare(args) -> int:
    from drake_prioctl.analysis.figures import comparison_table, plot_tasks
    from drake_prioctl.run import prepare_output

    scenario = _scenario_from_args(args)
    base = Path(args.out) if args.out else scenario_folder(scenario.name, args.robot, args.set)
    if args.controller and not args.controllers and args.controller != "prioritized":
        raise ConfigError(
            "--controller",
            args.controller,
            "prioritized when comparing with and without the observer (the baselines have no "
            "observer); to compare controllers use --controllers",
        )
    if args.controllers:
        names = parse_controllers(args.controllers)
        out = Path(args.out) if args.out else base / "controllers"
        return compare_controllers(scenario, names, out, args)
    out = base
    prepare_output(out / "observer")
    prepare_output(out / "no_observer")
    on, log_on = _run_one(scenario, str(out / "observer"), True, args)
    print(summary(on))
    off, log_off = _run_one(scenario, str(out / "no_observer"), False, args)
    print(summary(off))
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
    _keep_serving(args)
    return 0


def cmd_sweep(args) -> int:
    from drake_prioctl.sweep import load_sweep, run_sweep

    sweep = load_sweep(args.sweep)
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", args.workers, "at least 1")
    total = len(sweep.points())
    print(
        f"sweep {args.sweep}: {total} points ({total // len(sweep.controllers)} combinations x "
        f"{len(sweep.controllers)} controllers) of {sweep.scenario.name}, into {args.out}/"
    )
    summary = run_sweep(sweep, args.out, scheduler=args.scheduler, workers=args.workers)
    print(
        f"{summary['run']} points run, {summary['skipped']} already in results.csv, "
        f"{summary['errors']} errors"
    )
    if summary["run"]:
        print(
            f"{summary['points_per_minute']:.1f} points per minute on "
            f"{summary.get('workers', '?')} workers ({summary['wall_s']:.1f} s)"
        )
    if "outcomes" in summary:
        counts = summary["outcomes"]
        print("outcomes: " + ", ".join(f"{n} {k}" for k, n in sorted(counts.items())))
    print(f"wrote {args.out}/results.csv" + "".join(f", {m}" for m in summary["maps"]))
    return 0


def cmd_check(args) -> int:
    from drake_prioctl.check.command import print_check

    return print_check(_scenario_from_args(args))


def cmd_list(args) -> int:
    from drake_prioctl.scenarios import load_scenario, scenario_names

    names = scenario_names()
    width = max((len(name) for name in names), default=0)
    for name in names:
        s = load_scenario(name)
        robots = ", ".join([s.robot, *sorted(s.robot_variants)])
        print(f"{name:<{width}}  {s.description}  [robots: {robots}]")
    return 0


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


def cmd_bench(args) -> int:
    from drake_prioctl.bench import (
        bench_case,
        contact_estimator_cost,
        format_case,
        format_contact,
        levels_benchmark,
        write_json,
    )
    from drake_prioctl.scenarios import scenario_names

    out: dict = {"machine": _machine()}
    if args.levels:
        result = levels_benchmark(args.levels)
        for row in result["levels"]:
            print(
                f"{row['levels']} level(s): tick median {row['tick_us_median']:.0f} us, "
                f"p99 {row['tick_us_p99']:.0f} us"
            )
        print(f"cost per added one-dimensional level: {result['us_per_level']:.0f} us")
        out["levels"] = result
    else:
        names = args.scenario or [n for n in scenario_names() if n in ("case1", "case2", "case3")]
        out["cases"] = []
        for name in names:
            b = bench_case(name, duration=args.duration, repeats=args.repeats)
            print(format_case(b), flush=True)
            out["cases"].append(dataclasses.asdict(b))
        print("targets: cpu_ratio_vs_idc <= 2.5 (case3), <= 1.5 (case1); p99 <= 2 x median")
        out["contact_estimator"] = contact_estimator_cost()
        print(format_contact(out["contact_estimator"]))
    if args.json:
        write_json(args.json, out)
    return 0


def cmd_robot_describe(args) -> int:
    from drake_prioctl.robots.describe import describe

    print(describe(args.robot))
    return 0


def _machine() -> str:
    import platform

    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="drake-prioctl",
        description="Prioritized, observer-compensated, null-space-compliant control on Drake.",
    )
    parser.add_argument("--version", action="version", version=f"drake-prioctl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    def scenario_args(p):
        p.add_argument("scenario", help="a shipped scenario (see `list`) or a scenario .yaml file")
        p.add_argument(
            "--out",
            help="output folder (default out/<scenario>[_<robot>][_set-<hash>]/, see README)",
        )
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
        p.add_argument(
            "--controller",
            help="prioritized (default), osc, osc_strict, impedance or joint_pd_id",
        )
        p.add_argument(
            "--no-wait",
            action="store_true",
            help="with --meshcat, exit when the run ends (default: serve until Ctrl-C)",
        )
        p.add_argument(
            "--unchecked",
            action="store_true",
            help="simulate even if the pre-flight check fails (experiments; says what fails)",
        )

    run = sub.add_parser("run", help="simulate a scenario: metrics, log, figures, replay.html")
    scenario_args(run)
    run.add_argument("--no-observer", action="store_true", help="switch the compensation off")
    run.add_argument(
        "--over-lcm", action="store_true", help="station and controller over LCM (memq://)"
    )
    run.set_defaults(func=cmd_run)
    compare = sub.add_parser(
        "compare",
        help="run with and without the observer, or several controllers, on one figure",
    )
    scenario_args(compare)
    compare.add_argument(
        "--controllers",
        metavar="A,B,...",
        help="compare these controllers instead, e.g. prioritized,osc,osc_strict",
    )
    compare.set_defaults(func=cmd_compare)
    sweep = sub.add_parser("sweep", help="run a grid of scenario variants on Dask")
    sweep.add_argument("sweep", help="a SWEEP.yaml: scenario, grid, controllers, duration")
    sweep.add_argument("--out", required=True, help="folder for results.csv and map_<task>.png")
    sweep.add_argument(
        "--scheduler", help="a running Dask scheduler, tcp://HOST:PORT (default: a LocalCluster)"
    )
    sweep.add_argument(
        "--workers", type=int, help="LocalCluster worker processes (default: one per core)"
    )
    sweep.set_defaults(func=cmd_sweep)
    check = sub.add_parser("check", help="pre-flight check: the sampled loops and the set-up")
    check.add_argument("scenario", help="a shipped scenario (see `list`) or a scenario .yaml file")
    check.add_argument("--set", action="append", default=[], metavar="PATH=VALUE")
    check.add_argument("--robot", help="check it on another robot the scenario maps")
    check.set_defaults(func=cmd_check)
    listing = sub.add_parser("list", help="the shipped scenarios")
    listing.set_defaults(func=cmd_list)
    diagram = sub.add_parser("diagram", help="write diagrams/<scenario>.dot (and .svg)")
    diagram.add_argument(
        "scenario", nargs="?", help="a shipped scenario (see `list`) or a scenario .yaml file"
    )
    diagram.add_argument("--all", action="store_true", help="every shipped scenario")
    diagram.add_argument("--out", help="folder (default: the checkout's diagrams/)")
    diagram.set_defaults(func=cmd_diagram)
    bench = sub.add_parser(
        "bench", help="CPU against Drake's C++ InverseDynamicsController, tick, real-time factor"
    )
    bench.add_argument("scenario", nargs="*", help="scenarios (default: case1, case2, case3)")
    bench.add_argument("--duration", type=float, help="override the simulated time [s]")
    bench.add_argument("--repeats", type=int, default=2, help="alternating runs of each (2)")
    bench.add_argument("--levels", type=int, help="instead: 1..N one-dimensional levels")
    bench.add_argument("--json", help="also write the numbers to this file")
    bench.set_defaults(func=cmd_bench)
    robot = sub.add_parser("robot", help="robot descriptions").add_subparsers(
        dest="robot_command", required=True
    )
    describe = robot.add_parser("describe", help="joints, limits, links, frames, reach, mass")
    describe.add_argument("robot", help="a shipped robot, a description .yaml or a .urdf/.sdf")
    describe.set_defaults(func=cmd_robot_describe)
    from drake_prioctl.lcm.commands import add_lcm_commands

    add_lcm_commands(sub, _scenario_from_args, scenario_folder)  # drive, station, lcm-hub
    args = parser.parse_args(argv)
    try:
        code = args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's final flush
        return code
    except SimulationDiverged as e:
        out = getattr(args, "out", None)
        print(
            f"drake-prioctl: error: {e} (log, metrics and figures up to it were written"
            + (f" to {out})" if out else ")"),
            file=sys.stderr,
        )
        return 1
    except PrioctlError as e:  # a failed pre-flight check has one line per failing field
        for line in getattr(e, "lines", None) or [str(e)]:
            print(f"drake-prioctl: error: {line}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, SystemError) as e:  # Ctrl-C: the outputs written so far are kept
        if not caused_by_interrupt(e):  # a SystemError of its own, not a wrapped Ctrl-C
            raise
        print("\ndrake-prioctl: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `drake-prioctl list | head -1`: the reader has gone
        # Point stdout at /dev/null so that the interpreter's final flush does not fail again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
