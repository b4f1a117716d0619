"""``fleetctl sitl``: one emulated autopilot per scenario vehicle at base+10*i."""

from __future__ import annotations

import argparse
import json
import socket

import pytest

from drivers.mavlink import LinkState, MavlinkDriver, MavlinkSettings
from fleetctl.commands import sitl
from fleetctl.settings import SettingsError


def _free_base_port(n: int) -> int:
    """A base port whose n ports at stride 10 are all free right now."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + 10 * n > 65535:
            continue
        socks = []
        try:
            for i in range(n):
                t = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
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
        assert sitl.run(_args("formation-keeping", "--base-port", str(base), "--duration", "2.5")) == 0
    finally:
        for d in drivers:
            d.close()
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["vehicle"] for line in lines] == list(range(5))
    assert lines[0]["role"] == "leader" and lines[4]["connect"] == f"udpout:127.0.0.1:{base + 40}"
    for i, d in zip((0, 4), drivers):
        assert LinkState.ACTIVE in [s for _, s, _ in d.transitions]
        assert d.autopilot.system_id == i + 1
    assert drivers[0].scan() is not None  # the leader carries the range sensor


@pytest.mark.parametrize("argv", [("--base-port", "0"), ("--duration", "-1"), ("--duration", "nan")])
def test_sitl_rejects_bad_arguments(argv):
    with pytest.raises(SettingsError):
        sitl.run(_args("formation-keeping", *argv))
