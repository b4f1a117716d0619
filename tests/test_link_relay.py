"""The launcher's cuttable link (``drop-link`` faults): a real Zenoh router and
two real client sessions, one of them through a :class:`LinkRelay`."""

from __future__ import annotations

import json
import threading
import time

import zenoh

from fleetctl.launch import free_tcp_port
from fleetctl.link_relay import LinkRelay
from fleetctl.transport.security import RECONNECT


def _config(mode: str, connect=(), listen=(), retry=None) -> zenoh.Config:
    cfg = {"mode": mode, "connect": {"endpoints": list(connect)}, "listen": {"endpoints": list(listen)},
           "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}}}
    if retry:
        cfg["connect"]["retry"] = retry
    return zenoh.Config.from_json5(json.dumps(cfg))


def test_a_cut_link_carries_nothing_and_the_session_comes_back_by_itself():
    port = free_tcp_port()
    router = zenoh.open(_config("router", listen=[f"tcp/127.0.0.1:{port}"]))
    relay = LinkRelay(port).start()
    cut_off = zenoh.open(_config("client", connect=[f"tcp/127.0.0.1:{relay.port}"], retry=RECONNECT))
    listener = zenoh.open(_config("client", connect=[f"tcp/127.0.0.1:{port}"]))
    got, lock = [], threading.Lock()

    def heard(sample):
        with lock:
            got.append(time.monotonic())

    try:
        listener.declare_subscriber("relay/test", heard)
        pub = cut_off.declare_publisher("relay/test")

        def publish_for(seconds: float) -> tuple[float, float]:
            start = time.monotonic()
            while time.monotonic() - start < seconds:
                pub.put(b"x")
                time.sleep(0.02)
            return start, time.monotonic()

        before = publish_for(1.0)
        relay.cut()
        during = publish_for(1.5)
        relay.restore()
        after = publish_for(2.0)
        with lock:
            heard_at = list(got)
        assert any(before[0] <= t <= before[1] + 0.1 for t in heard_at)
        assert not any(during[0] + 0.1 <= t <= during[1] for t in heard_at)  # nothing through a cut link
        back = [t for t in heard_at if t >= after[0]]
        assert back and back[0] - after[0] <= 1.0  # reconnected within RECONNECT's 0.5 s period, and some
        assert relay.counters["cuts"] == 1 and relay.counters["refused"] >= 1 and relay.counters["connections"] >= 2
    finally:
        for s in (cut_off, listener, router):
            s.close()
        relay.close()
