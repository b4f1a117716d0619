"""``fleetctl sitl``: one emulated autopilot per scenario vehicle at base+10*i."""

from __future__ import annotations

import argparse
import json
import math
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from drivers.mavlink import LinkState, MavlinkDriver, MavlinkSettings
from fleetctl.commands import sitl
from fleetctl.settings import SettingsError


def _free_base_port(n: int, kinds=(socket.SOCK_DGRAM,)) -> int:
    """A base port whose n ports at stride 10 are all free right now (for each socket kind)."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + 10 * n > 65535:
            continue
        socks = []
        try:
            for i in range(n):
                for kind in kinds:
                    t = socket.socket(socket.AF_INET, kind)
                    socks.append(t)
                    t.bind(("127.0.0.1", base + 10 * i))
            return base
        except OSError:
            continue
        finally:
            for t in socks:
                t.close()
    pytest.skip("no free UDP port range")


def _args(*argv: str):
    p = argparse.ArgumentParser()
    sitl.register(p.add_subparsers(dest="command"))
    return p.parse_args(["sitl", *argv])


def test_sitl_serves_every_vehicle_and_a_driver_takes_control(capsys):
    base = _free_base_port(5)
    settings = MavlinkSettings(heartbeat_period_s=0.1, ack_timeout_s=0.3)
    drivers = [MavlinkDriver(f"udpout:127.0.0.1:{base + 10 * i}", settings=settings) for i in (0, 4)]
    try:
        assert sitl.run(_args("narrowing", "--base-port", str(base), "--duration", "2.5")) == 0  # 5 vehicles with a [sensor]
    finally:
        for d in drivers:
            d.close()
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    lines, status = [x for x in lines if "connect" in x], [x for x in lines if "t" in x]
    assert [line["vehicle"] for line in lines] == list(range(5))
    assert [x["vehicle"] for x in status] == list(range(5))  # the final status, 2.5 s < the 5 s period
    assert status[4]["mode"] == "GUIDED" and status[4]["armed"] and status[4]["GUID_TIMEOUT"] == pytest.approx(0.3)
    assert status[4]["peers"] and status[1]["peers"] == []  # only vehicles 0 and 4 had a driver
    assert lines[0]["role"] == "leader" and lines[4]["connect"] == f"udpout:127.0.0.1:{base + 40}"
    for i, d in zip((0, 4), drivers):
        assert LinkState.ACTIVE in [s for _, s, _ in d.transitions]
        assert d.autopilot.system_id == i + 1
    # every vehicle's autopilot reports the scenario's [sensor] (a promoted sub-fleet leader needs its scans)
    for d in drivers:
        scan = d.scan()
        assert scan is not None and len(scan.ranges_m) == 72 and scan.max_range_m == pytest.approx(60.0)


@pytest.mark.parametrize("argv", [("--base-port", "0"), ("--duration", "-1"), ("--duration", "nan"),
                                  ("--gcs", "udp:localhost:14550"), ("--gcs", "tcp:127.0.0.1:14550"),
                                  ("--gcs", "udp:127.0.0.1:0"), ("--command-sysids", "0"), ("--command-sysids", "245,x"),
                                  ("--status-period", "0")])
def test_sitl_rejects_bad_arguments(argv):
    with pytest.raises(SettingsError):
        sitl.run(_args("formation-keeping", *argv))


def _run_in_thread(argv):
    """sitl.run off the main thread (it then installs no signal handlers); returns (thread, result)."""
    result = {}
    thread = threading.Thread(target=lambda: result.update(rc=sitl.run(_args("formation-keeping", *argv))))
    thread.start()
    return thread, result


def test_sitl_tcp_serves_a_plain_pymavlink_client_like_ardupilot_sitl(monkeypatch, capsys):
    """``mavutil.mavlink_connection('tcp:...')`` as against ArduPilot SITL: heartbeats
    without speaking first, GUIDED, arm, drive; status lines every period."""
    monkeypatch.setenv("MAVLINK20", "1")  # mavutil mutates these; monkeypatch restores them
    monkeypatch.setenv("MAVLINK_DIALECT", "ardupilotmega")
    from pymavlink import mavutil

    mavutil.set_dialect("ardupilotmega")
    base = _free_base_port(5, kinds=(socket.SOCK_DGRAM, socket.SOCK_STREAM))
    thread, result = _run_in_thread(("--base-port", str(base), "--duration", "4", "--tcp", "--status-period", "1"))
    try:
        m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base}", source_system=255, retries=50, reconnect_delay=0.1)
        try:
            hb = m.wait_heartbeat(timeout=5)
            assert hb is not None and hb.autopilot == 3 and hb.type == 10 and m.target_system == 1
            start = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
            m.mav.command_long_send(1, 1, 176, 0, 1, 15, 0, 0, 0, 0, 0)
            assert (m.recv_match(type="COMMAND_ACK", blocking=True, timeout=5).result) == 0
            m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            assert (m.recv_match(type="COMMAND_ACK", blocking=True, timeout=5).result) == 0
            end = time.monotonic() + 0.8
            while time.monotonic() < end:
                m.mav.set_position_target_local_ned_send(0, 1, 1, 8, 0x05E7, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0)
                time.sleep(0.05)

            def moved():  # queued older telemetry is read first; look for the new position
                pos = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1)
                return pos is not None and math.hypot(pos.x - start.x, pos.y - start.y) > 0.4

            assert any(moved() for _ in range(200))
        finally:
            m.close()
    finally:
        thread.join()
    assert result["rc"] == 0
    # mavutil prints its own connection notices on stdout; ours are the JSON lines
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert lines[0]["tcp"] == f"tcp:127.0.0.1:{base}"
    leader = [x for x in lines if "t" in x and x["vehicle"] == 0]
    assert len(leader) >= 4 and leader[-2]["t"] - leader[0]["t"] >= 2.0  # periodic, not only at start
    assert leader[0]["armed"] and leader[0]["mode"] == "GUIDED"  # the client was done within the first period
    assert leader[-1]["counters"]["tcp_clients_accepted"] == 1 and leader[-1]["tcp_clients"] == 0
    assert leader[-1]["counters"]["rx_command_long"] == 2


def test_sitl_gcs_gets_every_vehicles_telemetry_without_speaking(capsys):
    base = _free_base_port(5)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(0.2)
        gcs_url = f"udp:127.0.0.1:{gcs.getsockname()[1]}"
        thread, result = _run_in_thread(("--base-port", str(base), "--duration", "2.5",
                                         "--gcs", gcs_url))
        parser, heard = mavlink2.MAVLink(None), set()
        try:
            end = time.monotonic() + 5.0
            while heard != {1, 2, 3, 4, 5} and time.monotonic() < end:
                try:
                    data = gcs.recv(65535)
                except socket.timeout:
                    continue
                heard |= {m.get_srcSystem() for m in parser.parse_buffer(data) or [] if m.get_type() == "HEARTBEAT"}
        finally:
            thread.join()
    assert heard == {1, 2, 3, 4, 5} and result["rc"] == 0
    status = [json.loads(x) for x in capsys.readouterr().out.splitlines() if '"t"' in x]
    assert len(status) == 5 and all(x["peers"] == [gcs_url] for x in status)
