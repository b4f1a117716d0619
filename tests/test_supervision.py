"""systemd supervision (READY=1 / WATCHDOG=1 / STATUS= over a real unix
datagram socket) and the clock-offset check, from the pure monitor to a
`fleetctl vehicle` process fed states from a clock half a second ahead."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleetctl.clock_offset import ClockOffsetMonitor, ClockWatch
from fleetctl.commands.vehicle import _supervised_tick
from fleetctl.core.messages import VehicleState, encode_vehicle_state
from fleetctl.node.loop import RateLoop
from fleetctl.sdnotify import SdNotifier
from fleetctl.transport.inproc import InProcBus
from fleetctl.transport.zenoh_bus import ZenohBus

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def notify_socket(tmp_path):
    path = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(0.05)
    yield path, sock
    sock.close()


def _drain(sock, seconds: float = 0.0) -> list[str]:
    end = time.monotonic() + seconds
    out = []
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except (TimeoutError, socket.timeout):
            if time.monotonic() >= end:
                return out


# ------------------------------------------------------------------ sd_notify
def test_notifier_speaks_the_protocol_on_a_real_socket(notify_socket):
    path, sock = notify_socket
    now = [0.0]
    n = SdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"}, clock=lambda: now[0])
    assert n.enabled and n.watchdog_period_s == 2.0
    assert n.ready("driving\nnow")
    assert n.watchdog()
    assert not n.watchdog()  # 0.5 s between pings (4 per WatchdogSec)
    now[0] = 0.5
    assert n.watchdog()
    n.stopping()
    now[0] = 5.0
    assert not n.watchdog()  # no pings once shutdown has begun
    assert _drain(sock) == ["READY=1\nSTATUS=driving now", "WATCHDOG=1", "WATCHDOG=1", "STOPPING=1"]
    assert n.counters["notify_sent"] == 4


def test_abstract_socket_address(tmp_path):
    name = f"fleetctl-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(1.0)
    try:
        assert SdNotifier({"NOTIFY_SOCKET": "@" + name}).notify("READY=1")
        assert sock.recv(64) == b"READY=1"
    finally:
        sock.close()


@pytest.mark.parametrize("env", [{}, {"NOTIFY_SOCKET": "relative/path"}])
def test_without_systemd_nothing_is_sent(env):
    n = SdNotifier(env)
    assert not n.enabled and not n.ready() and not n.watchdog() and not n.counters


def test_watchdog_of_another_pid_or_off_is_not_pinged(notify_socket):
    path, sock = notify_socket
    assert SdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"}).watchdog_period_s is None
    assert SdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "junk"}).watchdog_period_s is None
    assert not SdNotifier({"NOTIFY_SOCKET": path}).watchdog()
    assert _drain(sock) == []


def test_a_vanished_supervisor_is_counted_not_raised(tmp_path):
    n = SdNotifier({"NOTIFY_SOCKET": str(tmp_path / "gone"), "WATCHDOG_USEC": "1000"})
    assert not n.ready() and not n.watchdog()
    assert n.counters["notify_errors"] == 2


class _HangingNode:
    """Ticks normally until told to hang, then blocks inside tick() like a stuck driver call."""

    def __init__(self):
        self.hang = threading.Event()
        self.release = threading.Event()

    def tick(self):
        if self.hang.is_set():
            self.release.wait(5.0)


def test_a_hung_control_loop_stops_the_watchdog_pings(notify_socket):
    path, sock = notify_socket
    node = _HangingNode()
    notifier = SdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000"})  # a ping every 50 ms
    watch = ClockWatch(InProcBus(), "fleet/t/vehicle/*/state", 0, time.monotonic)
    loop = RateLoop(_supervised_tick(node.tick, watch, notifier), 100.0).start()
    try:
        alive = _drain(sock, 0.6)
        node.hang.set()
        time.sleep(0.1)  # the tick in flight
        _drain(sock)
        hung = _drain(sock, 0.6)
    finally:
        node.release.set()
        loop.stop()
    assert alive.count("WATCHDOG=1") >= 5, alive
    assert hung == []


# ------------------------------------------------------------------ clock offset
def test_synchronised_clocks_raise_nothing():
    m = ClockOffsetMonitor(tolerance_s=0.05)
    for k in range(100):
        t = k * 0.05
        m.observe(1, t - 0.01 - 0.03 * (k % 3), t)  # 10-70 ms old: latency and pose age
    assert m.changes(5.0) == [] and m.beyond == []
    assert m.offset(1, 5.0) == pytest.approx(0.01)


@pytest.mark.parametrize("skew, sign", [(0.4, -1), (-0.4, 1)])
def test_a_skewed_sender_is_reported_once_then_its_recovery(skew, sign):
    m = ClockOffsetMonitor(tolerance_s=0.05, window_s=2.0)
    for k in range(40):  # the sender's clock is `skew` ahead of ours
        t = k * 0.05
        m.observe(3, t + skew - 0.005, t)
    (v,) = m.changes(2.0)
    assert v.sender == 3 and v.beyond and v.offset_s == pytest.approx(-skew + 0.005)
    assert ("ahead of ours" in v.describe(0.05)) == (sign < 0)
    assert m.changes(2.0) == [] and m.beyond == [3]
    for k in range(40, 120):  # chrony stepped it back
        t = k * 0.05
        m.observe(3, t - 0.005, t)
    (back,) = m.changes(6.0)
    assert not back.beyond and m.beyond == [] and "back within" in back.describe(0.05)


@given(st.lists(st.tuples(st.floats(0.0, 0.5), st.floats(-1.0, 1.0)), min_size=1, max_size=60))
def test_the_offset_is_the_smallest_age_in_the_window(steps):
    m = ClockOffsetMonitor(window_s=1.0)
    t, seen = 0.0, []
    for dt, age in steps:
        t += dt
        m.observe(0, t - age, t)
        seen.append((t, t - (t - age)))
        expect = min(a for (r, a) in seen if r >= t - 1.0)
        assert m.offset(0, t) == pytest.approx(expect)


def _state(sender: int, stamp: float, seq: int = 0) -> bytes:
    return encode_vehicle_state(VehicleState(sender, seq, stamp, 0.0, 0.0, 0.0, 0.0, 0.0, leader=0))


def test_clock_watch_reads_states_from_the_bus_and_reports():
    bus, now, told = InProcBus(), [10.0], []
    watch = ClockWatch(bus, "fleet/t/vehicle/*/state", 0, lambda: now[0], report=told.append)
    for k in range(20):
        bus.publish("fleet/t/vehicle/0/state", _state(0, now[0] + 9.0, k))  # its own state: never a verdict
        bus.publish("fleet/t/vehicle/2/state", _state(2, now[0] + 0.3, k))
        bus.publish("fleet/t/vehicle/2/state", b"FC garbage")
        bus.deliver(now[0])
        now[0] += 0.05
    changes = watch.poll()
    assert [c.sender for c in changes] == [2] and watch.counters["clock_offset_beyond_tolerance"] == 1
    assert len(told) == 1 and "vehicle 2" in told[0] and "chrony" in told[0]
    assert watch.poll() == []  # rate-limited, and nothing changed
    watch.close()


# ------------------------------------------------------------------ the vehicle program under "systemd"
def test_vehicle_process_notifies_pings_and_reports_a_skewed_clock(notify_socket, tmp_path):
    path, sock = notify_socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    fleet = f"sd{os.getpid()}"
    cfg = tmp_path / "leader.toml"
    cfg.write_text(f'vehicle_id = 0\nfleet = "{fleet}"\nrole = "leader"\nmission = "formation-keeping"\nclock = "wall"\n'
                   f'[zenoh]\nmode = "client"\nconnect = ["tcp/127.0.0.1:{port}"]\n'
                   '[driver]\ntype = "sim"\nstart_pose = [0.0, 0.0, 0.0]\n')
    router = ZenohBus.open("router", listen=[f"tcp/127.0.0.1:{port}"])
    env = {**os.environ, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "fleetctl.cli", "vehicle", "--config", str(cfg), "--duration", "4"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        got, seq = [], 0
        end = time.monotonic() + 30.0
        while proc.poll() is None and time.monotonic() < end:
            # vehicle 1 on a clock 0.5 s ahead (through the router, as a peer vehicle would)
            router.publish(f"fleet/{fleet}/vehicle/1/state", _state(1, time.time() + 0.5, seq))
            seq += 1
            got += _drain(sock)
        out, err = proc.communicate(timeout=20)
        got += _drain(sock)
    finally:
        if proc.poll() is None:
            proc.kill()
        router.close()
    assert proc.returncode == 0, err
    assert got[0].startswith("READY=1\nSTATUS=vehicle 0 (leader)"), got
    assert got.count("WATCHDOG=1") >= 6, got  # 4 per second for ~4 s
    skew = [g for g in got if g.startswith("STATUS=clock offset to vehicle 1 beyond")]
    assert skew, got
    ahead = float(re.search(r"ahead of ours by at least ([0-9.]+) s", skew[0]).group(1))
    assert 0.4 <= ahead <= 0.5, skew  # 0.5 s less the best delivery delay
    assert got[-1] == "STOPPING=1"
    report = json.loads(out.splitlines()[-1])
    assert report["clock"]["beyond_tolerance"] == [1] and report["clock"]["clock_offset_beyond_tolerance"] == 1
    assert "clock offset to vehicle 1 beyond" in err  # the log line on stderr (journald)
