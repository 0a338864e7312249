"""The LCM path measured: over memq:// in one process against the in-process run with one
tick of command delay, and as three processes over tcpq://127.0.0.1 (slow: CI runs them)."""

import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm

from drake_prioctl.lcm.commands import over_lcm
from drake_prioctl.lcm.hub import hub_answers
from drake_prioctl.lcm.report import joined_metrics
from drake_prioctl.overrides import apply_overrides, for_robot
from drake_prioctl.run import simulate
from drake_prioctl.scenarios import load_scenario


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def iiwa(name: str, duration: float):
    s = for_robot(load_scenario(name), "iiwa14")
    s.duration = duration
    return s


def peaks(metrics: dict) -> dict[str, float]:
    return {t["name"]: t["peak_error_during_pushes"] for t in metrics["tasks"]}


@pytest.mark.slow
def test_over_lcm_is_the_in_process_run_with_one_tick_of_delay():
    """Case III on the iiwa over memq:// against the in-process run with one tick of command
    delay, through the first push: with the simulator's velocity in the status the two are the
    same run (tasks within 2 %, the observer's error within 5 %); with the driver's 40 Hz
    velocity filter each task stays within 25 %."""
    s = apply_overrides(iiwa("case3", 2.0), [("sensing.command_delay_ticks", 1)])
    local, _ = simulate(s, figures=False, replay=False)
    for cutoff, tolerance in ((0.0, 0.02), (40.0, 0.25)):
        station, drive, wall = over_lcm(
            iiwa("case3", 2.0), DrakeLcm("memq://"), velocity_cutoff_hz=cutoff
        )
        lcm, _ = joined_metrics(station, drive, wall)
        for name, peak in peaks(local).items():
            assert peaks(lcm)[name] == pytest.approx(peak, rel=tolerance), (cutoff, name)
        if cutoff == 0.0:
            for key in ("peak_error", "rms_error"):
                a, b = lcm["observer_estimate"][key], local["observer_estimate"][key]
                assert a == pytest.approx(b, rel=0.05), key


@pytest.mark.slow
def test_force_over_lcm_holds_in_a_push():
    """Case I on the iiwa with the F/T sensor over LCM: the force within 0.3 N of 5 N during
    the first push."""
    station, drive, wall = over_lcm(iiwa("case1", 3.0), DrakeLcm("memq://"))
    metrics, _ = joined_metrics(station, drive, wall)
    assert metrics["intervals"][1]["start"] == 2.5  # the first push was run
    assert peaks(metrics)["tip_force_z"] < 0.3


def command(*argv: str) -> list[str]:
    return [sys.executable, "-m", "drake_prioctl.cli", *argv]


@pytest.mark.slow
def test_hub_station_and_drive_as_three_processes(tmp_path):
    """lcm-hub, station and drive over tcpq://127.0.0.1 in real time: every process ends by
    itself, the drive reports its realtime figures, level 1 holds within 1 mm in the push."""
    port = free_port()
    url = f"tcpq://127.0.0.1:{port}"
    hub = subprocess.Popen(command("lcm-hub", "--port", str(port), "--idle-timeout", "60"))
    try:
        deadline = time.monotonic() + 30
        while not hub_answers(port):
            assert time.monotonic() < deadline and hub.poll() is None, "the hub did not start"
            time.sleep(0.1)
        run = ["case3", "--robot", "iiwa14", "--lcm-url", url, "--duration", "1.5"]
        station = subprocess.Popen(command("station", *run, "--out", str(tmp_path / "station")))
        # On a shared CI machine a process can be descheduled for tens of ms: the watchdog's
        # age is widened so that the run measures the path, not the machine's load.
        drive = subprocess.Popen(
            command("drive", *run, "--out", str(tmp_path / "drive"), "--max-status-age-ms", "200")
        )
        assert drive.wait(timeout=240) == 0
        assert station.wait(timeout=60) == 0
        assert hub.wait(timeout=30) == 0
    finally:
        for process in (hub,):
            if process.poll() is None:
                process.kill()
    drive_metrics = json.loads((tmp_path / "drive" / "metrics.json").read_text())
    station_metrics = json.loads((tmp_path / "station" / "metrics.json").read_text())
    realtime = drive_metrics["realtime"]
    # Every cycle of the robot is either answered or counted as skipped (a drive slower than
    # 1 kHz answers the newest status only).
    answered = realtime["ticks"] + realtime["periods_skipped"]
    assert 1400 <= answered <= 1520 and realtime["tick_us_median"] > 0
    assert {"overruns", "tick_us_p99", "tick_us_max", "status_age_ms_max"} <= set(realtime)
    assert {"status_to_command_us_median", "rss_mb_start", "rss_mb_end"} <= set(realtime)
    level_1 = [t for t in station_metrics["tasks"] if t["level"] == 1]
    assert max(t["peak_error_during_pushes"] for t in level_1) < 1e-3
    assert np.isfinite(station_metrics["tasks"][0]["rms_error"])
