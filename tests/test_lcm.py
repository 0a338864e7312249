"""The controller over Drake's LCM iiwa protocol (drake_prioctl/lcm/): the gravity rule, the
watchdogs on both sides, the hub, and that nothing here speaks to a network.

Everything runs in one process over memq://, the station and the drive in lockstep, except the
hub test (plain sockets on 127.0.0.1)."""

import socket
import struct
import subprocess
import threading
from pathlib import Path

import drake
import numpy as np
import pytest
from pydrake.lcm import DrakeLcm

from drake_prioctl.cli import main
from drake_prioctl.errors import ConfigError
from drake_prioctl.lcm import hub as hub_module
from drake_prioctl.lcm import systems
from drake_prioctl.lcm.commands import over_lcm
from drake_prioctl.lcm.drive import DriveLoop
from drake_prioctl.lcm.protocol import HOLD_KD, check_lcm_url
from drake_prioctl.lcm.station import StartGuardAbort, StationLoop
from drake_prioctl.overrides import for_robot
from drake_prioctl.scenario_world import PushConfig
from drake_prioctl.scenarios import load_scenario

ROOT = Path(__file__).resolve().parent.parent


def case3_iiwa(duration: float, pushes=()):
    s = for_robot(load_scenario("case3"), "iiwa14")
    s.duration = duration
    s.pushes = list(pushes)
    return s


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


# --- nothing here speaks to a network ---------------------------------------------------------


def test_multicast_lcm_appears_only_in_the_readme_sentence():
    """No code, test, CI step, scenario, example or page names LCM's multicast transport: the
    README's one sentence on a robot's LAN is the only line that does."""
    needle = "udp" + "m"  # spelled apart, so that this file does not match itself
    files = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    hits = []
    for name in files:
        path = ROOT / name
        if not path.is_file():
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue  # images
        hits += [f"{name}: {line}" for line in text.splitlines() if needle in line.lower()]
    assert len(hits) == 1 and hits[0].startswith("README.md: "), hits


def test_lcm_urls_are_explicit_and_local():
    """--lcm-url has no default, and a tcpq URL must name 127.0.0.1 and a port."""
    for bad in (
        None,
        "",
        "IIWA",
        "tcpq://10.0.0.2:7700",
        "tcpq://127.0.0.1",
        "tcpq://127.0.0.1:80",
    ):
        with pytest.raises(ConfigError, match="--lcm-url"):
            check_lcm_url(bad)
    assert check_lcm_url("memq://") == "memq://"
    assert check_lcm_url("tcpq://127.0.0.1:7700") == "tcpq://127.0.0.1:7700"


def test_a_missing_hub_is_one_line_before_anything_starts(tmp_path, capsys):
    """With no hub at the tcpq port, `drive` and `station` stop with one line that names the
    URL and the command that starts the hub (LCM itself would fall back silently)."""
    url = f"tcpq://127.0.0.1:{free_port()}"
    for command in ("drive", "station"):
        argv = [command, "case3", "--robot", "iiwa14", "--lcm-url", url, "--out", str(tmp_path)]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1
        assert f"--lcm-url: got '{url}'" in err[0] and "lcm-hub --port" in err[0]


def _client(port: int) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    sock.sendall(struct.pack(">II", hub_module.MAGIC_CLIENT, hub_module.VERSION))
    assert struct.unpack(">II", _read(sock, 8)) == (hub_module.MAGIC_SERVER, hub_module.VERSION)
    return sock


def _read(sock: socket.socket, size: int) -> bytes:
    data = b""
    while len(data) < size:
        data += sock.recv(size - len(data))
    return data


def _frame(kind: int, channel: str, payload: bytes | None = None) -> bytes:
    out = struct.pack(">II", kind, len(channel)) + channel.encode()
    return out if payload is None else out + struct.pack(">I", len(payload)) + payload


def test_hub_relays_to_subscribers_and_ends_when_they_are_gone():
    """The hub answers LCM's tcpq handshake, relays a publish to the clients subscribed to its
    channel (regular expressions), not to others, and ends by itself once they have left."""
    port = free_port()
    hub = hub_module.LcmHub(port, linger=0.2, idle_timeout=10.0)
    thread = threading.Thread(target=hub.serve)
    thread.start()
    try:
        assert hub_module.hub_answers(port)
        a, b, c = _client(port), _client(port), _client(port)
        b.sendall(_frame(hub_module.SUBSCRIBE, "IIWA_.*"))
        c.sendall(_frame(hub_module.SUBSCRIBE, "OTHER"))
        a.sendall(_frame(hub_module.PUBLISH, "IIWA_STATUS", b"\x01\x02\x03"))
        expected = _frame(hub_module.PUBLISH, "IIWA_STATUS", b"\x01\x02\x03")
        assert _read(b, len(expected)) == expected
        c.settimeout(0.2)
        with pytest.raises(TimeoutError):
            c.recv(1)
        for sock in (a, b, c):
            sock.close()
        thread.join(5.0)
        assert not thread.is_alive() and hub.reason == "its clients are gone"
    finally:
        hub.stop()
        thread.join(5.0)


# --- the gravity rule ------------------------------------------------------------------------


def peak_residual_at_rest(duration: float = 0.3) -> tuple[float, float]:
    """(the largest |r| [Nm], the largest flange error [m]) of Case III on the iiwa, held
    without pushes over memq:// — what the observer makes of the torque it is told was applied."""
    station, drive, wall = over_lcm(case3_iiwa(duration), DrakeLcm("memq://"))
    assert drive.state == "done", drive.tripped
    log, _ = drive.result()
    return float(np.abs(log["r"]).max()), float(np.abs(log["error_level_1"]).max())


def test_gravity_is_counted_once():
    """The drive sends τ − g_model(q) and the station adds the true g(q): at rest with no push
    (the nominal model is the true one) the flange does not move and the observer sees
    nothing."""
    r, error = peak_residual_at_rest()
    assert r < 1e-6 and error < 1e-6


def test_a_double_count_of_gravity_would_fail_the_test_above(monkeypatch):
    """Were τ sent whole, gravity would be added twice and g(q) itself would lift the arm: the
    flange leaves its target by centimetres and the test above fails. (The observer does not
    see it: the status echoes what was sent, so the torque it integrates is the one applied.)"""
    monkeypatch.setattr(systems, "torque_to_send", lambda tau, gravity: tau)
    _, error = peak_residual_at_rest(0.3)
    assert error > 0.01


# --- the watchdogs ---------------------------------------------------------------------------


def test_the_drive_stops_sending_when_the_station_stops():
    """When statuses stop, the drive's watchdog trips once the newest is older than its age
    (10 ms), and no command is sent after it."""
    lcm = DrakeLcm("memq://")
    commands = []
    lcm.Subscribe("IIWA_COMMAND", commands.append)
    station, drive, _ = over_lcm(case3_iiwa(1.0), lcm, until=lambda st, dr: st.k >= 50)
    drive.max_status_age = 0.010
    lcm.HandleSubscriptions(0)
    sent = len(commands)
    assert sent > 50 and not drive.poll(0.5)
    lcm.HandleSubscriptions(0)
    assert drive.state == "tripped" and drive.tripped["reason"] == "status_age"
    assert drive.tripped["value"] >= 10.0 and len(commands) == sent
    assert "sent nothing more" in drive.trip_line()


def test_the_station_holds_with_its_pd_when_the_controller_stops():
    """When commands stop, the station applies the last one until it is 50 ms old, then holds
    the arm where it is with the driver's joint PD, through a push."""
    push = PushConfig(
        body="iiwa_link_4", point=[0, 0.1, 0], force=[0, 15, 0], start=0.3, end=0.6, ramp=0.1
    )
    lcm = DrakeLcm("memq://")
    station, drive, _ = over_lcm(case3_iiwa(0.8, [push]), lcm, until=lambda st, dr: st.k >= 150)
    stopped = station.k * 1e-3
    while not station.done:
        station.tick(station.first_status_utime + station.statuses * 1000)
    modes = station.mode_changes
    assert [m["mode"] for m in modes] == ["commanded", "holding"]
    assert modes[1]["t"] == pytest.approx(stopped + 0.050, abs=0.003)
    log = station.log.result()
    hold = log["t"] >= modes[1]["t"]
    q_hold = log["q"][hold][0]
    moved = np.abs(log["q"][hold] - q_hold).max(axis=0)
    assert moved.max() < 0.02  # rad: 15 N on the forearm against Kp = 500–1000 N m/rad
    # What the status echoes while holding is the PD's torque, not the controller's.
    last = log["echo"][hold][-1]
    assert np.allclose(last, -np.asarray(HOLD_KD) * log["v"][hold][-1], atol=5.0)


def test_the_drive_does_not_start_away_from_q_initial():
    """A robot standing 0.1 rad from the scenario's q_initial (whence the tasks' targets): the
    drive refuses to start after the guard, and nothing is sent."""
    lcm = DrakeLcm("memq://")
    commands = []
    lcm.Subscribe("IIWA_COMMAND", commands.append)
    elsewhere = case3_iiwa(0.1)
    elsewhere.q_initial = list(np.asarray(elsewhere.q_initial) + [0.1, 0, 0, 0, 0, 0, 0])
    station, drive = StationLoop(elsewhere, lcm), DriveLoop(case3_iiwa(0.1), lcm)
    for k in range(300):
        station.tick(10**15 + 1000 * k)
        if drive.poll(0.0):
            drive.tick()
    lcm.HandleSubscriptions(0)
    assert drive.tripped["reason"] == "start_pose" and not commands
    assert "nothing was sent" in drive.trip_line()


def test_a_command_within_the_start_guard_aborts_the_station():
    """A command within 250 ms of the first status makes the station abort, as
    drake-iiwa-driver does (a controller left running from an earlier run)."""
    lcm = DrakeLcm("memq://")
    station = StationLoop(case3_iiwa(0.1), lcm)
    station.tick(10**15)
    command = drake.lcmt_iiwa_command()
    command.utime, command.num_torques, command.joint_torque = 10**15, 7, [0.0] * 7
    lcm.Publish("IIWA_COMMAND", command.encode())
    with pytest.raises(StartGuardAbort, match="250 ms start guard"):
        station.tick(10**15 + 100_000)


def test_the_drive_sends_nothing_without_a_status(tmp_path, capsys):
    """No status within the timeout: one line, exit 1, nothing sent."""
    code = main(
        [
            "drive",
            "case3",
            "--robot",
            "iiwa14",
            "--lcm-url",
            "memq://",
            "--first-status-timeout",
            "0.2",
            "--out",
            str(tmp_path),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "nothing was sent" in err[0]


def test_the_drive_refuses_a_scenario_the_check_fails_and_has_no_unchecked(tmp_path, capsys):
    """A level-1 kp past its sampled bound is refused before the drive opens LCM (exit 2, the
    field named on stderr); `drive --unchecked` is not an option at all."""
    argv = ["drive", "case3", "--lcm-url", "memq://", "--out", str(tmp_path)]
    code = main([*argv, "--set", "levels[0].tasks[0].kp=[1e7]"])
    err = capsys.readouterr().err
    assert code == 2 and "levels[0].tasks[0].kp" in err and "waiting for" not in err
    with pytest.raises(SystemExit):
        main([*argv, "--unchecked"])


# --- the systems -----------------------------------------------------------------------------


def test_port_names():
    """The LCM path's own systems keep their port names (port names are API)."""

    def names(system):
        ins = [system.get_input_port(i).get_name() for i in range(system.num_input_ports())]
        outs = [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]
        return ins, outs

    assert names(systems.TorqueOnlyDriver(effort=np.ones(7))) == (
        [
            "torque_received",
            "command_time",
            "position_measured",
            "velocity_estimated",
            "gravity_estimated",
        ],
        ["torque_commanded", "actuation_commanded", "mode_estimated"],
    )
    assert names(systems.GravityRule(num_velocities=7, time_step=1e-3)) == (
        ["torque_desired", "gravity_estimated", "echo_measured"],
        ["torque_commanded", "torque_applied"],
    )
    latch = list(systems.StatusLatch.NAMES)
    assert names(systems.StatusLatch(num_velocities=7)) == (latch, latch)


def test_the_driver_applies_a_fresh_command_with_gravity_and_clips_it():
    """A fresh command reaches the motors with the robot's gravity added, clipped to the
    effort limits; before any command the driver holds with its PD."""
    driver = systems.TorqueOnlyDriver(effort=np.full(7, 10.0))
    ctx = driver.CreateDefaultContext()
    q, v, g = np.full(7, 0.1), np.full(7, 0.2), np.arange(7.0)
    for name, value in (
        ("position_measured", q),
        ("velocity_estimated", v),
        ("gravity_estimated", g),
    ):
        driver.GetInputPort(name).FixValue(ctx, value)
    driver.GetInputPort("torque_received").FixValue(ctx, np.full(7, 5.0))
    driver.GetInputPort("command_time").FixValue(ctx, [0.0])
    driver.ExecuteInitializationEvents(ctx)
    held = driver.GetOutputPort("torque_commanded").Eval(ctx)
    assert np.allclose(held, -np.asarray(HOLD_KD) * v)
    driver.GetInputPort("command_time").FixValue(ctx, [1.5])
    applied = driver.GetOutputPort("actuation_commanded").Eval(ctx)
    assert np.allclose(applied, np.minimum(5.0 + g, 10.0))
