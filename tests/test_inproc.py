"""The lockstep bus: latency on the virtual clock, publication order, and
subscriptions that change while a payload is being delivered."""

from fleetctl.transport.base import key_matches
from fleetctl.transport.inproc import InProcBus


def test_delivery_waits_for_the_latency_and_keeps_order():
    bus = InProcBus(latency_s=0.1)
    got = []
    bus.subscribe("fleet/a/*", lambda p: got.append(p))
    bus.publish("fleet/a/x", b"1")
    bus.publish("fleet/a/y", b"2")
    bus.deliver(0.05)
    assert got == []
    bus.deliver(0.1)
    assert got == [b"1", b"2"]


def test_subscriptions_changed_by_a_callback_apply_from_the_next_payload():
    bus = InProcBus()
    got: list[tuple[str, bytes]] = []
    late = []

    def first(payload: bytes) -> None:
        got.append(("first", payload))
        if payload == b"1":
            second.close()  # closed before its turn: it must not get this payload
            late.append(bus.subscribe("k", lambda p: got.append(("late", p))))  # new: only from the next payload

    bus.subscribe("k", first)
    second = bus.subscribe("k", lambda p: got.append(("second", p)))
    bus.publish("k", b"1")
    bus.publish("k", b"2")
    bus.deliver(0.0)
    assert got == [("first", b"1"), ("first", b"2"), ("late", b"2")]



def test_routes_kept_across_subscription_changes_are_those_a_fresh_bus_would_build():
    """Routes are built on a key's first delivery and then kept up to date on
    (un)subscribe: every key reaches exactly the open matching subscriptions,
    in the order they subscribed, as on a bus that never cached a route."""
    keys = ["fleet/f/vehicle/0/state", "fleet/f/vehicle/1/state", "fleet/f/vehicle/1/formation"]
    exprs = ["fleet/f/vehicle/*/state", "fleet/f/vehicle/1/**", "fleet/f/vehicle/0/state", "fleet/f/**"]
    bus = InProcBus()
    got: list[int] = []
    live: list[tuple[int, str, object]] = []  # (id, key expression, subscription), in subscription order
    for step in range(12):
        expr = exprs[step % len(exprs)]
        live.append((step, expr, bus.subscribe(expr, lambda p, i=step: got.append(i))))
        if step % 3 == 2:
            live.pop(step % len(live))[2].close()
        for key in keys:
            got.clear()
            bus.publish(key, b"x")
            bus.deliver(0.0)
            assert got == [i for i, e, _ in live if key_matches(e, key)], (step, key)


def test_counters_count_every_payload_whenever_they_are_read():
    """tx is kept as an int while payloads are queued and put into the Counter on each read."""
    bus = InProcBus(latency_s=0.1)
    bus.subscribe("k", lambda p: None)
    assert "tx" not in bus.counters and "rx" not in bus.counters
    bus.deliver(0.0)
    assert bus.counters["rx"] == 0 and "rx" in bus.counters  # a deliver() with nothing due counts 0 deliveries
    bus.publish("k", b"1")
    assert bus.counters["tx"] == 1 and bus.counters["tx"] == 1  # read twice: counted once
    bus.publish("k", b"2")
    bus.publish("k", b"x" * 100_000)  # oversized: refused, not sent
    bus.deliver(0.1)
    assert (bus.counters["tx"], bus.counters["tx_oversized"], bus.counters["rx"]) == (2, 1, 2)
