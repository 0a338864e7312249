"""The command-line side of the LCM path: `drive`, `station`, `lcm-hub` and `run --over-lcm`.

cli.py registers these with `add_lcm_commands`; each run writes its report as `run` does.
Drake is imported only when a command runs, so `drake-prioctl --help` stays quick.
"""

import sys
import time
from pathlib import Path

from drake_prioctl.errors import ConfigError, PrioctlError

LWR_NOTE = (
    "lwr4plus: the LWR 4+ speaks these messages only in simulation; a real LWR needs an FRI "
    "bridge that publishes lcmt_iiwa_status and takes lcmt_iiwa_command in torque mode"
)


def add_lcm_commands(sub, load_scenario, folder_of) -> None:
    """Add `drive`, `station` and `lcm-hub` to the subparsers `sub`. `load_scenario(args)` and
    `folder_of(name, robot, assignments)` are cli.py's."""

    def common(p, default_sub: str):
        p.add_argument("scenario", help="a shipped scenario (see `list`) or a scenario .yaml file")
        p.add_argument(
            "--lcm-url",
            required=True,
            help="memq:// or tcpq://127.0.0.1:PORT (with `lcm-hub`); no default",
        )
        p.add_argument("--robot", help="run on another robot the scenario maps (e.g. iiwa14)")
        p.add_argument("--set", action="append", default=[], metavar="PATH=VALUE")
        p.add_argument("--duration", type=float, help="override the scenario's time [s]")
        p.add_argument("--out", help=f"output folder (default out/<scenario>…/{default_sub})")
        p.add_argument("--status-channel", default="IIWA_STATUS")
        p.add_argument("--command-channel", default="IIWA_COMMAND")
        p.add_argument("--ft-channel", default="IIWA_FORCE_TORQUE", help="lcmt_force_torque")
        p.set_defaults(load_scenario=load_scenario, folder_of=folder_of, default_sub=default_sub)

    drive = sub.add_parser("drive", help="the controller over Drake's LCM iiwa protocol")
    common(drive, "drive")
    drive.add_argument("--max-status-age-ms", type=float, default=10.0, help="watchdog (10)")
    drive.add_argument(
        "--max-step", type=float, default=0.02, help="watchdog: joint step between statuses [rad]"
    )
    drive.add_argument(
        "--first-status-timeout", type=float, default=10.0, help="wait for a status [s] (10)"
    )
    drive.add_argument(
        "--max-start-offset",
        type=float,
        default=0.05,
        help="start only this close to q_initial [rad] (0.05)",
    )
    drive.set_defaults(func=cmd_drive)
    station = sub.add_parser(
        "station", help="the simulated robot behind the LCM iiwa protocol (drake-iiwa-driver)"
    )
    common(station, "station")
    station.add_argument(
        "--lockstep", action="store_true", help="step when a command arrives, not in real time"
    )
    station.add_argument(
        "--velocity-cutoff-hz", type=float, default=40.0, help="the driver's filter (40; 0: true)"
    )
    station.add_argument(
        "--start-timeout", type=float, default=60.0, help="wait for a first command [s] (60)"
    )
    station.set_defaults(func=cmd_station)
    hub = sub.add_parser("lcm-hub", help="a tcpq hub on 127.0.0.1 for LCM between processes")
    hub.add_argument("--port", type=int, required=True)
    hub.add_argument(
        "--linger", type=float, default=1.0, help="end this long after the last client [s]"
    )
    hub.add_argument(
        "--idle-timeout", type=float, default=60.0, help="end if no client comes [s] (60)"
    )
    hub.set_defaults(func=cmd_hub)


def _prepare(args, *, checked: bool = False):
    """(scenario, output folder, LCM, channels): every check before anything starts; with
    `checked`, the pre-flight check too, which a drive of a robot never skips."""
    from drake_prioctl.lcm.protocol import Channels, check_lcm_url, open_lcm
    from drake_prioctl.run import prepare_output

    check_lcm_url(args.lcm_url)
    scenario = args.load_scenario(args)
    if scenario.controller != "prioritized":
        raise ConfigError("controller", scenario.controller, "prioritized over LCM")
    if args.duration is not None:
        if not 0 < args.duration <= 600:
            raise ConfigError("--duration", args.duration, "a time in (0, 600] s")
        scenario.duration = float(args.duration)
    if checked:
        from drake_prioctl.check import refuse_unchecked
        from drake_prioctl.scenarios import resolved

        refuse_unchecked(resolved(scenario))
    lcm = open_lcm(args.lcm_url)
    base = args.folder_of(scenario.name, args.robot, args.set)
    out = prepare_output(Path(args.out) if args.out else base / args.default_sub)
    channels = Channels(args.status_channel, args.command_channel, args.ft_channel)
    if scenario.robot == "lwr4plus":
        print(LWR_NOTE, flush=True)
    return scenario, out, lcm, channels


def cmd_drive(args) -> int:
    from drake_prioctl.lcm.drive import DriveLoop, NoStatus
    from drake_prioctl.lcm.report import drive_metrics, write_report

    scenario, out, lcm, channels = _prepare(args, checked=True)
    drive = DriveLoop(
        scenario,
        lcm,
        channels=channels,
        max_status_age=args.max_status_age_ms * 1e-3,
        max_step=args.max_step,
        max_start_offset=args.max_start_offset,
    )
    print(f"drive {scenario.name}: waiting for {channels.status} on {args.lcm_url}", flush=True)
    wall0 = time.perf_counter()
    try:
        run_drive(drive, args.first_status_timeout, args.lcm_url)
    except NoStatus as e:
        print(f"drake-prioctl: error: {e}", file=sys.stderr)
        return 1
    if drive.tripped and drive.tripped["during"] != "running":  # nothing ran: no report
        print(f"drake-prioctl: {drive.trip_line()}", file=sys.stderr)
        return 1
    metrics, log = drive_metrics(drive, time.perf_counter() - wall0)
    names = write_report(
        out, metrics, log, drive.scenario, ("tasks.png", "joints.png", "force.png")
    )
    print(drive_summary(metrics))
    print(f"wrote {out}/: {', '.join(names)}")
    if drive.tripped:
        print(f"drake-prioctl: {drive.trip_line()}", file=sys.stderr)
        return 1
    return 0


def run_drive(drive, first_status_timeout: float, url: str) -> None:
    """Run `drive` to its end (done or tripped), paced by the statuses."""
    from drake_prioctl.lcm.drive import NoStatus

    if not drive.poll(first_status_timeout):
        hint = " (is its hub still up?)" if url.startswith("tcpq://") else ""
        raise NoStatus(
            f"no status on {drive.channels.status} at {url}{hint} within "
            f"{first_status_timeout:g} s: nothing was sent (is the station or the robot's "
            "driver running?)"
        )
    drive.tick()
    while drive.state not in ("done", "tripped"):
        if drive.poll(1.0):
            drive.tick()


def cmd_station(args) -> int:
    from drake_prioctl.lcm.report import station_metrics, write_report
    from drake_prioctl.lcm.station import StationLoop

    scenario, out, lcm, channels = _prepare(args)
    loop = StationLoop(scenario, lcm, channels=channels, velocity_cutoff_hz=args.velocity_cutoff_hz)
    how = "in lockstep" if args.lockstep else "in real time"
    print(f"station {scenario.name} {how}: {channels.status} on {args.lcm_url}", flush=True)
    wall0 = time.perf_counter()
    try:
        run_station(loop, lockstep=args.lockstep, start_timeout=args.start_timeout)
    except PrioctlError as e:  # no command came, or the start guard
        print(f"drake-prioctl: error: {e}", file=sys.stderr)
        return 1
    metrics, log = station_metrics(loop, time.perf_counter() - wall0)
    names = write_report(out, metrics, log, loop.scenario, ("tasks.png", "joints.png", "force.png"))
    from drake_prioctl.analysis.summary import summary

    print(summary(metrics))
    modes = ", ".join(f"{m['mode']} at {m['t']:.3f} s" for m in metrics["station"]["driver_modes"])
    st = metrics["station"]
    print(
        f"  driver: {modes or 'commanded throughout'}; {st['late_ticks']} ticks started late; "
        f"tick {st.get('tick_us_median', 0):.0f} us median, {st.get('tick_us_max', 0):.0f} max"
    )
    print(f"wrote {out}/: {', '.join(names)}")
    return 0


class NoCommand(PrioctlError):
    """No controller took over."""


def run_station(loop, *, lockstep: bool, start_timeout: float, lockstep_timeout: float = 1.0):
    """Tick `loop` to its end: every 1 ms of wall time, or in lockstep once started (each step
    waits up to `lockstep_timeout` for the command answering the last status). The garbage
    collector's set-up objects are frozen first: a full collection of them took longer than
    a drive's watchdog waits."""
    import numpy as np

    from drake_prioctl.lcm.protocol import PERIOD
    from drake_prioctl.lcm.timing import GcWatch

    loop.gc = GcWatch()
    loop.tick_s = np.zeros(loop.steps + 1)
    loop.gc.start()
    begun = t0 = time.monotonic()
    k = 0
    # The status time is the robot's cycle clock, as FRI's is: one period a tick from the wall
    # time of the first. A station slower than real time would otherwise stamp two statuses of
    # consecutive cycles several periods apart, and a drive counting cycles would run ahead.
    utime = int(time.time() * 1e6)
    try:
        while not loop.done:
            if lockstep and loop.started:
                loop.wait_for_command(lockstep_timeout)
            else:
                late = time.monotonic() - (t0 + k * PERIOD)
                if late < 0:
                    time.sleep(-late)
                elif late > PERIOD:
                    loop.overruns += 1
                    if late > 10 * PERIOD:  # a stall: start the schedule again from now
                        t0, k = time.monotonic(), 0
            start = time.perf_counter()
            loop.tick(utime)
            utime += 1000
            if loop.started:
                loop.tick_s[min(loop.k, loop.steps)] = time.perf_counter() - start
            k += 1
            if not loop.started and time.monotonic() - begun > start_timeout:
                raise NoCommand(
                    f"no command on {loop.channels.command} within {start_timeout:g} s of the "
                    "first status: is the drive running on the same URL?"
                )
    finally:
        loop.gc.stop()


def cmd_hub(args) -> int:
    from drake_prioctl.lcm.hub import LcmHub, stop_on_signals

    hub = LcmHub(args.port, linger=args.linger, idle_timeout=args.idle_timeout)
    print(f"lcm-hub: tcpq://127.0.0.1:{args.port}", flush=True)
    with stop_on_signals(hub):
        reason = hub.serve()
    print(f"lcm-hub: ended ({reason}); relayed {hub.relayed} messages")
    return 0


def run_over_lcm(scenario, out: Path, args) -> int:
    """`run SCENARIO --over-lcm`: the station and the drive in one process over memq://, in
    lockstep, reported as `run` reports."""
    from drake_prioctl.analysis.summary import summary
    from drake_prioctl.lcm.protocol import open_lcm
    from drake_prioctl.lcm.report import joined_metrics, write_report
    from drake_prioctl.run import prepare_output

    if args.no_observer:
        scenario.observer.compensate = False
    if args.duration is not None:
        scenario.duration = float(args.duration)
    if scenario.controller != "prioritized":
        raise ConfigError("controller", scenario.controller, "prioritized over LCM")
    if not getattr(args, "unchecked", False):  # as `run` does
        from drake_prioctl.check import refuse_unchecked
        from drake_prioctl.scenarios import resolved

        refuse_unchecked(resolved(scenario))
    prepare_output(out)
    station, drive, wall = over_lcm(scenario, open_lcm("memq://"))
    metrics, log = joined_metrics(station, drive, wall)
    names = write_report(out, metrics, log, drive.scenario)
    print(summary(metrics))
    print(realtime_line(metrics["realtime"]))
    print(f"wrote {out}/: {', '.join(names)}")
    return 0


def over_lcm(scenario, lcm, *, velocity_cutoff_hz: float = 40.0, until=None):
    """A station and a drive of `scenario` on `lcm`, one process, in lockstep: the station
    sends a status, the drive answers it, the station applies the answer from the next tick.
    `until(station, drive)`, if given, ends the run early when it returns True. Returns
    (station, drive, wall seconds)."""
    from drake_prioctl.lcm.drive import DriveLoop
    from drake_prioctl.lcm.station import StationLoop

    station = StationLoop(scenario, lcm, velocity_cutoff_hz=velocity_cutoff_hz)
    drive = DriveLoop(scenario, lcm, max_status_age=1.0)
    # A clock of its own, one period a tick and far from the wall clock's: in lockstep the
    # status age is the gap between statuses, not wall time minus a time stamp.
    utime = 10**12
    wall0 = time.perf_counter()
    while not station.done and drive.state not in ("done", "tripped"):
        station.tick(utime)
        if drive.poll(0.0):
            drive.tick()
        utime += 1000
        if not station.started and station.statuses > 10_000:  # 10 s of statuses, no command
            raise NoCommand(f"the drive sent no command in 10 s of statuses ({drive.state})")
        if until is not None and until(station, drive):
            break
    return station, drive, time.perf_counter() - wall0


def realtime_line(r: dict) -> str:
    """The `realtime` section in one line of the summary."""
    return (
        f"  realtime: {r['ticks']} ticks, {r['overruns']} over {r['period_ms']:g} ms; tick "
        f"{r['tick_us_median']:.0f} us median, {r['tick_us_p99']:.0f} p99, "
        f"{r['tick_us_max']:.0f} max (own CPU {r.get('cpu_us_per_tick', 0):.0f} us a tick); "
        f"status age up to {r['status_age_ms_max']:.1f} ms; status to command "
        f"{r['status_to_command_us_median']:.0f} us median; memory {r['rss_mb_start']:.0f} → "
        f"{r['rss_mb_end']:.0f} MB (log {r['log_mb']:.0f} MB); gc {sum(r['gc_collections'])} "
        f"runs, longest {r['gc_pause_us_max']:.0f} us"
    )


def drive_summary(metrics: dict) -> str:
    from drake_prioctl.analysis.summary import summary

    estimate = metrics.pop("observer_estimate")
    try:
        text = summary(dict(metrics, observer_estimate=None))
    finally:
        metrics["observer_estimate"] = estimate
    return text + "\n" + realtime_line(metrics["realtime"])
