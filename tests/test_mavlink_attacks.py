"""Attacks on a MAVLink vehicle by an outsider on the same network, each of
which must fail to move it.  The attacker is plain pymavlink on its own UDP
sockets; the vehicle is the emulated autopilot driven by the real driver,
over real UDP on 127.0.0.1."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from drivers.mavlink import LinkState
from mavlink_rig import KEY, drive, driver, vehicle, wait_for

FUTURE = int((time.time() - 1420070400 + 10 * 365 * 86400) * 100_000)  # ten years ahead, in 10 us
REPO = Path(__file__).resolve().parents[1]


class Attacker:
    """One socket and one pymavlink encoder, claiming ``sysid`` (and signing with ``key``)."""

    def __init__(self, port: int, sysid: int, compid: int = 190, key: bytes | None = None, timestamp: int | None = None):
        self.port = port
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = timestamp or int((time.time() - 1420070400) * 100_000)
        self.parser = mavlink2.MAVLink(None)

    def send(self, msg) -> None:
        self.sock.sendto(bytes(msg.pack(self.mav)), ("127.0.0.1", self.port))

    def heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(6, 8, 0, 0, 0))  # a GCS

    def command(self, command: int, *params: float) -> None:
        p = (list(params) + [0.0] * 7)[:7]
        self.send(self.mav.command_long_encode(1, 1, command, 0, *p))

    def setpoint(self, vx: float) -> None:
        self.send(self.mav.set_position_target_local_ned_encode(0, 1, 1, 8, 0x05E7, 0, 0, 0, vx, 0, 0, 0, 0, 0, 0, 0))

    def received(self) -> list:
        out = []
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return out
            out += self.parser.parse_buffer(data) or []

    def close(self) -> None:
        self.sock.close()


def _hijack(a: Attacker) -> None:
    """Everything an attacker would send to take the vehicle: mode, arm, a new timeout, motion."""
    a.heartbeat()
    a.command(176, 1, 15)  # DO_SET_MODE GUIDED
    a.command(400, 1)  # ARM
    a.send(a.mav.param_set_encode(1, 1, b"GUID_TIMEOUT", 5.0, 9))
    for _ in range(10):
        a.setpoint(-3.0)


def test_foreign_system_id_can_neither_take_an_idle_vehicle_nor_disturb_a_driven_one():
    with vehicle(pose=(0.0, 0.0, 0.0)) as (runner, ap):
        a = Attacker(ap.port, sysid=66)
        try:
            for _ in range(5):
                _hijack(a)
                time.sleep(0.05)
            assert wait_for(lambda: ap.counters["rejected_foreign_system"] >= 5 * 14)
            assert not ap.armed and ap.mode_name == "MANUAL" and ap.timeout_s == 3.0
            assert np.allclose(runner.physics.pose[0], 0.0)
            with driver(ap.port) as d:
                assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
                end = time.monotonic() + 0.5
                while time.monotonic() < end:  # the real peer drives forward, the attacker says disarm / back up
                    d.command(1.0, 0.0, time.monotonic())
                    a.command(400, 0)
                    a.command(176, 1, 4)  # HOLD
                    a.setpoint(-3.0)
                    time.sleep(0.02)
                assert ap.armed and ap.mode_name == "GUIDED" and ap.timeout_s == pytest.approx(0.3)
                assert runner.physics.v_cmd[0] == 1.0 and runner.physics.pose[0, 0] > 0.2
                assert d.link_state is LinkState.ACTIVE
            assert a.received() == []  # never answered, never sent telemetry
        finally:
            a.close()


def test_forged_signature_with_a_future_timestamp_locks_nobody_out():
    """pymavlink records a stream's timestamp before checking the HMAC; the
    emulator must not.  The forger claims the driver's own stream (sysid 245,
    compid 191, link 0) with a timestamp ten years ahead."""
    with vehicle(pose=(0.0, 0.0, 0.0), key=KEY) as (runner, ap):
        forger = Attacker(ap.port, sysid=245, compid=191, key=bytes(32), timestamp=FUTURE)
        try:
            _hijack(forger)
            assert wait_for(lambda: ap.counters["rejected_signature"] >= 14)
            with driver(ap.port, key=KEY) as d:
                assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
                _hijack(forger)  # again, mid-session
                before = ap.counters["rx_set_position_target_local_ned"]
                drive(d, 1.0, 0.0, 0.4)
                assert ap.counters["rx_set_position_target_local_ned"] >= before + 5  # still believed
                assert runner.physics.pose[0, 0] > 0.1 and ap.counters["rejected_replay"] == 0
            assert not any(m.get_type() == "COMMAND_ACK" for m in forger.received())
        finally:
            forger.close()


def test_forged_future_heartbeat_does_not_lock_the_driver_out():
    """The same attack on the driver: a hand-made 'autopilot' socket sends a
    wrong-key heartbeat from the future, then genuine ones."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    with driver(sock.getsockname()[1], key=KEY) as d:
        _, addr = sock.recvfrom(2048)  # the driver's heartbeat says where it is
        forger = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        forger.signing.secret_key, forger.signing.sign_outgoing, forger.signing.timestamp = bytes(32), True, FUTURE
        sock.sendto(bytes(forger.heartbeat_encode(10, 3, 1, 0, 3).pack(forger)), addr)
        assert wait_for(lambda: d.health().counters.get("rejected_bad_signature", 0) == 1)
        real = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        real.signing.secret_key, real.signing.sign_outgoing = KEY, True
        real.signing.timestamp = int((time.time() - 1420070400) * 100_000)
        for _ in range(2):
            sock.sendto(bytes(real.heartbeat_encode(10, 3, 1, 0, 3).pack(real)), addr)
        assert wait_for(lambda: d.health().counters.get("rx_frames", 0) == 2)
        assert d.autopilot is not None and d.health().counters.get("rejected_replay", 0) == 0
    sock.close()


def test_heartbeat_spam_from_many_sockets_does_not_cut_the_real_peers_telemetry():
    """8 sockets with an unknown system id and 10 more claiming the GCS id 255
    (unsigned, so believed, but the peer table is full) spam heartbeats while
    the real driver drives: it keeps hearing its vehicle."""
    with vehicle(pose=(0.0, 0.0, 0.0), max_peers=4) as (runner, ap), driver(ap.port) as d:
        assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
        spammers = [Attacker(ap.port, sysid=66) for _ in range(8)] + [Attacker(ap.port, sysid=255) for _ in range(10)]
        try:
            heard = d.health().counters["rx_frames"]
            end = time.monotonic() + 1.5
            while time.monotonic() < end:
                for s in spammers:
                    s.heartbeat()
                d.command(0.5, 0.0, time.monotonic())
                time.sleep(0.02)
            assert d.health().counters["rx_frames"] - heard >= 30  # ~100 frames/s arrive at 50 Hz + 50 Hz
            assert d.link_state is LinkState.ACTIVE and runner.physics.pose[0, 0] > 0.3
            assert abs(d.pose().x - runner.physics.pose[0, 0]) < 0.1  # and its pose is current
            assert ap.counters["rejected_peer_table_full"] > 0
            assert all(s.received() == [] for s in spammers[:8])  # unknown ids get nothing
        finally:
            for s in spammers:
                s.close()


def test_every_command_long_is_answered_and_bad_parameters_are_denied():
    with vehicle(pose=(0.0, 0.0, 0.0)) as (runner, ap):
        gcs = Attacker(ap.port, sysid=255)
        try:
            cases = [((176, math.nan, 15), 2), ((176, 1, math.nan), 2), ((176, 1, math.inf), 2), ((176, 1, 15.5), 2),
                     ((400, math.nan), 2), ((400, 0.5), 2), ((31010,), 3), ((183, 1, 1500), 3)]
            for params, _ in cases:
                gcs.command(*params)
            acks = []
            assert wait_for(lambda: len(acks.__iadd__([m for m in gcs.received() if m.get_type() == "COMMAND_ACK"])) >= len(cases))
            assert [(a.command, a.result) for a in acks] == [(p[0], want) for p, want in cases]
            assert not ap.armed and ap.mode_name == "MANUAL" and ap.counters["commands_denied"] == 6
            assert np.allclose(runner.physics.pose[0], 0.0)
        finally:
            gcs.close()


_DEAD_DRIVER = """
import sys, time
from drivers.mavlink import LinkState, MavlinkDriver
d = MavlinkDriver("udpout:127.0.0.1:" + sys.argv[1])
while d.link_state is not LinkState.ACTIVE:
    time.sleep(0.01)
print("active", flush=True)
while True:
    d.command(1.0, 0.0, time.monotonic())
    time.sleep(0.05)  # the fleet's 20 Hz control period
"""


def test_a_killed_driver_process_leaves_its_vehicle_stopped_within_half_a_second():
    """The driver sets GUID_TIMEOUT to 0.3 s on connect (default 3 s); SIGKILL its process mid-drive."""
    with vehicle(pose=(0.0, 0.0, 0.0)) as (runner, ap):
        proc = subprocess.Popen([sys.executable, "-c", _DEAD_DRIVER, str(ap.port)], cwd=REPO, stdout=subprocess.PIPE,
                                text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
        try:
            assert proc.stdout.readline().strip() == "active"
            assert wait_for(lambda: runner.physics.v[0] > 0.9)
            assert ap.timeout_s == pytest.approx(0.3)
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            assert wait_for(lambda: ap.timeout_stops == 1 and runner.physics.v[0] == 0.0)
            last, stopped = ap.stop_events[0]
            assert 0.3 <= stopped - last <= 0.5  # on the emulator's clock: GUID_TIMEOUT plus a few ticks
            x = runner.physics.pose[0, 0]
            time.sleep(0.3)
            assert runner.physics.pose[0, 0] == x  # and it stays stopped
        finally:
            proc.kill()
            proc.wait()
