"""The Zenoh transport with real sessions on 127.0.0.1: a router (the stand-in
for zenohd), peers and a client; configs built in code and from deploy/zenoh."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import pytest
import zenoh

from fleetctl.transport.keys import FleetKeys
from fleetctl.transport.zenoh_bus import MAX_PAYLOAD_BYTES, ZenohBus, ZenohConfigError, check_config, config_from_file, session_config

DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"


def _endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _until(pred, what: str, timeout_s: float = 10.0) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.02)


def _json(cfg: zenoh.Config, key: str):
    return json.loads(cfg.get_json(key))


@pytest.mark.parametrize("name", ["router", "vehicle"])
def test_deploy_configs_load_with_multicast_off_and_explicit_endpoints(name):
    cfg = zenoh.Config.from_file(str(DEPLOY / f"{name}.json5"))
    assert _json(cfg, "scouting/multicast/enabled") is False
    assert _json(cfg, "scouting/gossip/enabled") is True
    eps = _json(cfg, "listen/endpoints") + _json(cfg, "connect/endpoints")
    assert eps and all(e.startswith("tcp/127.0.0.1:") for e in eps)
    assert config_from_file(DEPLOY / f"{name}.json5") is not None  # our own check accepts them too


def test_built_configs_never_scout_by_multicast():
    cfg = session_config("client", connect=["tcp/127.0.0.1:7447"])
    assert _json(cfg, "scouting/multicast/enabled") is False
    assert _json(cfg, "listen/endpoints") == []  # not Zenoh's default of every interface
    assert _json(cfg, "mode") == "client"


@pytest.mark.parametrize(
    "mode, kw",
    [
        ("bogus", {"connect": ["tcp/127.0.0.1:7447"]}),
        ("peer", {}),  # without scouting, nothing to connect to
        ("peer", {"connect": ["tcp/127.0.0.1:7447"]}),  # other peers could never reach it
        ("client", {"connect": ["tcp/127.0.0.1:7447"], "listen": ["tcp/127.0.0.1:0"]}),
        ("peer", {"connect": ["127.0.0.1:7447"]}),
        ("router", {"listen": ["tcp/127.0.0.1:7447 ; rm"]}),
    ],
)
def test_bad_session_configs_are_refused(mode, kw):
    with pytest.raises(ZenohConfigError):
        session_config(mode, **kw)


def test_configs_from_elsewhere_must_disable_multicast(tmp_path):
    with pytest.raises(ZenohConfigError, match="multicast"):
        check_config(zenoh.Config.from_json5('{mode: "peer", connect: {endpoints: ["tcp/127.0.0.1:7447"]}}'))
    off = "scouting: {multicast: {enabled: false}}"
    with pytest.raises(ZenohConfigError, match="endpoints"):
        check_config(zenoh.Config.from_json5(f'{{mode: "client", {off}}}'))
    with pytest.raises(ZenohConfigError, match="every interface"):  # Zenoh's default listen for a peer
        check_config(zenoh.Config.from_json5(f'{{mode: "peer", connect: {{endpoints: ["tcp/127.0.0.1:7447"]}}, {off}}}'))
    bad = tmp_path / "bad.json5"
    bad.write_text("{mode: ")
    with pytest.raises(ZenohConfigError):
        config_from_file(bad)


def test_fleet_names_cannot_be_wildcards():
    assert FleetKeys("alpha-1").state(3) == "fleet/alpha-1/vehicle/3/state"
    for name in ("", "a/b", "**", "a*", "x$y", "a b"):
        with pytest.raises(ValueError):
            FleetKeys(name)


def test_router_peers_and_client_carry_bytes_and_survive_bad_subscribers():
    ep = _endpoint()
    keys = FleetKeys("test")
    router = ZenohBus.open("router", listen=[ep])
    a = ZenohBus.open("peer", connect=[ep], listen=["tcp/127.0.0.1:0"])
    b = ZenohBus.open("peer", connect=[ep], listen=["tcp/127.0.0.1:0"])
    c = ZenohBus.open("client", connect=[ep])
    try:
        got_b, got_c = [], []
        b.subscribe(keys.state(0), got_b.append)
        c.subscribe(keys.state(0), got_c.append)
        c.subscribe(keys.state(0), lambda _: 1 / 0)  # a broken callback: counted, the others still get data
        _until(lambda: (a.publish(keys.state(0), b"ping") or True) and got_b and got_c, "first delivery")
        assert got_b[0] == b"ping" and isinstance(got_c[0], bytes)
        assert c.counters["rx_callback_errors"] >= 1
        a.publish(keys.state(0), b"x" * (MAX_PAYLOAD_BYTES + 1))
        _until(lambda: b.counters["rx_oversized"] >= 1, "the oversized sample to be dropped")
        assert all(len(p) <= MAX_PAYLOAD_BYTES for p in got_b)
        # gossip: the peers learnt each other through the router and keep talking without it
        router.close()
        got_b.clear()
        _until(lambda: (a.publish(keys.state(0), b"direct") or True) and b"direct" in got_b, "peer-to-peer delivery")
    finally:
        for bus in (a, b, c, router):
            bus.close()
    a.publish(keys.state(0), b"late")  # after close: counted, never raised
    assert a.counters["tx_after_close"] == 1
