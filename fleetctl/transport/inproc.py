"""An in-process bus on a virtual clock: the transport of the lockstep harness.

The same node objects that talk over Zenoh on a vehicle talk through this bus
in ``fleetctl sim``.  A payload published at virtual time t is delivered at
``t + latency_s`` (the scenario's ``sim.command_latency_s``), when the harness
calls :meth:`InProcBus.deliver`; deliveries keep publication order, so a run
is deterministic.  Payloads are bytes, exactly what goes on the wire, and the
same size limit applies as on Zenoh.
"""

from __future__ import annotations

import logging
from collections import Counter, deque
from typing import Callable

from fleetctl.core.messages import MAX_MESSAGE_BYTES
from fleetctl.transport.base import key_matches

log = logging.getLogger(__name__)


class _Subscription:
    def __init__(self, bus: "InProcBus", key_expr: str, callback: Callable[[bytes], None], link: "Link | None" = None):
        self.bus, self.key_expr, self.callback, self.link = bus, key_expr, callback, link
        self.open = True

    def close(self) -> None:
        if self.open:
            self.open = False
            self.bus._remove(self)


class Link:
    """One vehicle's connection to the bus, as a Zenoh session is: a harness cuts
    it (``up = False``: nothing in or out) or deafens it (``receiving = False``:
    a frozen process hears nothing) to inject faults."""

    def __init__(self, bus: "InProcBus", name: str):
        self.bus, self.name = bus, name
        self.up = True
        self.receiving = True
        self.dropped = 0

    def publish(self, key: str, payload: bytes) -> None:
        if self.up:
            self.bus.publish(key, payload)
        else:
            self.dropped += 1

    def subscribe(self, key_expr: str, callback: Callable[[bytes], None]) -> _Subscription:
        return self.bus.subscribe(key_expr, callback, link=self)


class InProcBus:
    def __init__(self, latency_s: float = 0.0):
        if not latency_s >= 0.0:
            raise ValueError(f"latency_s {latency_s}: must be >= 0")
        self.latency_s = latency_s
        self.now = 0.0
        self._counters: Counter[str] = Counter()
        self._tx = 0  # payloads queued and not yet in _counters: an int, as a Counter's item write costs three of a dict's
        self._rx: int | None = None  # the same for deliveries; None: no deliver() since counters were last read
        self._subs: list[_Subscription] = []
        # key -> its matching subscriptions in subscription order, as [s for s in _subs if matches]: built on a
        # key's first delivery and kept so on (un)subscribe, as new lists (a delivery in progress keeps its own)
        self._routes: dict[str, list[_Subscription]] = {}
        self._queue: deque[tuple[float, str, bytes]] = deque()

    def publish(self, key: str, payload: bytes) -> None:
        if len(payload) > MAX_MESSAGE_BYTES:
            self._counters["tx_oversized"] += 1
            return
        self._tx += 1
        self._queue.append((self.now + self.latency_s, key, payload if type(payload) is bytes else bytes(payload)))

    def link(self, name: str) -> Link:
        """A vehicle's own connection (fault injection cuts it)."""
        return Link(self, name)

    def subscribe(self, key_expr: str, callback: Callable[[bytes], None], *, link: Link | None = None) -> _Subscription:
        sub = _Subscription(self, key_expr, callback, link)
        self._subs.append(sub)
        routes = self._routes
        for key in self._routed_keys(key_expr):  # the newest subscription comes last, as in _subs
            routes[key] = routes[key] + [sub]
        return sub

    def _remove(self, sub: _Subscription) -> None:
        self._subs.remove(sub)
        routes = self._routes
        for key in self._routed_keys(sub.key_expr):
            routes[key] = [s for s in routes[key] if s is not sub]

    def _routed_keys(self, key_expr: str) -> list[str]:
        """The keys with a route that ``key_expr`` matches (a fleet re-subscribes
        vehicle by vehicle when its roles change: a wildcard-free expression is one key)."""
        if "*" not in key_expr:
            return [key_expr] if key_expr in self._routes else []
        return [key for key in self._routes if key_matches(key_expr, key)]

    def deliver(self, now: float) -> None:
        """Advance the clock to ``now`` and deliver every payload due by then."""
        self.now = now
        queue = self._queue
        delivered = 0
        while queue and queue[0][0] <= now + 1e-9:
            _, key, payload = queue.popleft()
            subs = self._routes.get(key)
            if subs is None:
                subs = self._routes[key] = [s for s in self._subs if key_matches(s.key_expr, key)]
            for sub in subs:  # a callback that (un)subscribes replaces the routes' lists but never changes this one
                if not sub.open:
                    continue
                link = sub.link
                if link is not None and not (link.up and link.receiving):
                    link.dropped += 1
                    continue
                delivered += 1
                try:
                    sub.callback(payload)
                except Exception:  # a node's bug must not stop the others' delivery
                    self._counters["rx_callback_errors"] += 1
                    log.exception("inproc: subscriber callback on %s failed", key)
        self._rx = delivered if self._rx is None else self._rx + delivered

    @property
    def counters(self) -> Counter[str]:
        """What the bus counted: tx (payloads queued), tx_oversized, rx (deliveries), rx_callback_errors."""
        if self._tx:
            self._counters["tx"] += self._tx
            self._tx = 0
        if self._rx is not None:  # rx is there (0 too) from the first deliver() on, as a count at every delivery would be
            self._counters["rx"] += self._rx
            self._rx = None
        return self._counters
