"""The Zenoh transport with real sessions on 127.0.0.1: a router (the stand-in
for zenohd), peers and a client; configs built in code and from deploy/zenoh."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from fleetctl.transport.keys import FleetKeys
from fleetctl.transport.zenoh_bus import (DEFAULT_BURST, DEFAULT_MAX_RATE_HZ, MAX_PAYLOAD_BYTES, KeyRateLimit, ZenohBus,
                                          ZenohConfigError, check_config, config_from_file, session_config)
from zenoh_sessions import free_endpoint, wait_until

DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"


def _json(cfg: zenoh.Config, key: str):
    return json.loads(cfg.get_json(key))


@pytest.mark.parametrize("name", ["router", "vehicle"])
def test_deploy_configs_load_with_multicast_off_and_explicit_endpoints(name):
    cfg = zenoh.Config.from_file(str(DEPLOY / f"{name}.json5"))
    assert _json(cfg, "scouting/multicast/enabled") is False
    assert _json(cfg, "scouting/gossip/enabled") is True
    eps = _json(cfg, "listen/endpoints") + _json(cfg, "connect/endpoints")
    assert eps and all(e.startswith("tls/127.0.0.1:") for e in eps)
    if name == "router":  # the vehicle's placeholder credentials: tests/test_zenoh_security.py
        assert config_from_file(DEPLOY / f"{name}.json5") is not None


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
    ep = free_endpoint()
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
        wait_until(lambda: (a.publish(keys.state(0), b"ping") or True) and got_b and got_c, "first delivery")
        assert got_b[0] == b"ping" and isinstance(got_c[0], bytes)
        assert c.counters["rx_callback_errors"] >= 1
        a.publish(keys.state(0), b"x" * (MAX_PAYLOAD_BYTES + 1))
        wait_until(lambda: b.counters["rx_oversized"] >= 1, "the oversized sample to be dropped")
        assert all(len(p) <= MAX_PAYLOAD_BYTES for p in got_b)
        # gossip: the peers learnt each other through the router and keep talking without it
        router.close()
        got_b.clear()
        wait_until(lambda: (a.publish(keys.state(0), b"direct") or True) and b"direct" in got_b, "peer-to-peer delivery")
    finally:
        for bus in (a, b, c, router):
            bus.close()
    a.publish(keys.state(0), b"late")  # after close: counted, never raised
    assert a.counters["tx_after_close"] == 1


@given(st.lists(st.floats(0.0, 0.5), min_size=1, max_size=300), st.floats(1.0, 500.0), st.integers(1, 30))
def test_rate_limit_never_lets_more_than_burst_plus_rate_times_time(gaps, rate, burst):
    limit, now, allowed = KeyRateLimit(rate, burst), 0.0, 0
    for gap in gaps:
        now += gap
        allowed += limit.allow("k", now)
    assert allowed <= burst + rate * (now - gaps[0]) + 1e-9
    # a stream at the rate, spaced evenly, is never cut
    steady = KeyRateLimit(rate, burst)
    assert all(steady.allow("k", 100.0 + n / rate) for n in range(50))


def test_rate_limit_is_per_key_and_bounded_in_keys():
    limit = KeyRateLimit(10.0, 2, max_keys=3)
    assert [limit.allow("a", 0.0) for _ in range(3)] == [True, True, False]
    assert limit.allow("b", 0.0)  # another key keeps its own budget
    for n in range(100):  # forged keys beyond max_keys share one bucket
        limit.allow(f"x{n}", 0.0)
    assert len(limit._buckets) <= 4 and limit.allow("b", 0.0)
    for bad in ((0.0, 1), (float("nan"), 1), (10.0, 0)):
        with pytest.raises(ValueError):
            KeyRateLimit(*bad)


def test_a_flood_is_dropped_before_the_callback_within_each_senders_budget():
    """No router limits here (an unauthenticated loopback bench). Another ZenohBus floods
    the leader's key at ~4 kHz, 16 times the budget (a faster flood congests the link
    itself, which only the router's limits prevent, tests/test_zenoh_security.py): it has
    its own budget, so all 60 of the leader's states reach the callback; with one budget
    per key the leader would get about one in 16. A bare Zenoh session (no source_info)
    floods too: its samples share one budget. The callback never sees more than the
    budgets, and the rest is counted."""
    ep = free_endpoint()
    keys = FleetKeys("test")
    router = ZenohBus.open("router", listen=[ep])
    leader, victim, flooder = (ZenohBus.open("client", connect=[ep]) for _ in range(3))
    bare = zenoh.open(session_config("client", connect=[ep]))
    stop = threading.Event()

    def flood() -> None:
        while not stop.is_set():
            for _ in range(40):
                flooder.publish(keys.state(0), b"\xff" * 100)
            time.sleep(0.01)

    thread = threading.Thread(target=flood, daemon=True)
    try:
        got = []
        victim.subscribe(keys.state(0), got.append)
        wait_until(lambda: (leader.publish(keys.state(0), b"warm") or True) and b"warm" in got, "first delivery")
        got.clear()
        start = time.monotonic()
        thread.start()
        for n in range(60):
            leader.publish(keys.state(0), b"L%02d" % n)
            time.sleep(0.05)
        time.sleep(0.3)
        stop.set()
        thread.join()
        elapsed = time.monotonic() - start
        assert [p for p in got if p.startswith(b"L")] == [b"L%02d" % n for n in range(60)]
        flood_in = len(got) - 60
        assert victim.counters["rx_rate_limited"] > 5 * flood_in > 0
        assert flood_in <= DEFAULT_BURST + DEFAULT_MAX_RATE_HZ * elapsed
        got.clear()
        limited = victim.counters["rx_rate_limited"]
        start = time.monotonic()
        for _ in range(20000):
            bare.put(keys.state(0), b"\xfe")
        time.sleep(0.3)
        elapsed = time.monotonic() - start
        assert 0 < len(got) <= DEFAULT_BURST + DEFAULT_MAX_RATE_HZ * elapsed
        assert victim.counters["rx_rate_limited"] > limited
    finally:
        stop.set()
        bare.close()
        for bus in (flooder, victim, leader, router):
            bus.close()
