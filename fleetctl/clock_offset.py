"""Is this vehicle's clock on the fleet's clock?  Told by received stamps.

Every message carries the sender's stamp, and a follower trusts its leader's
state only while ``now - stamp`` is under 300 ms (docs/protocol.md), so the
vehicles' clocks must agree to well under that (chrony or PTP, docs/deploy.md).
Nothing in a stamp says how far off a clock is, but its lower bound does:

    age = received - stamp = latency + pose age + (our clock - sender's clock)

Latency and pose age are never negative, so the smallest age seen over a few
seconds is the clock difference plus the best-case delay.  Below
``-tolerance`` the sender's clock is ahead of ours by at least that much
(certain); above ``+tolerance`` every state arrived at least that old: our
clock is ahead, or the link is that slow, and either way the 300 ms watchdog
budget is being eaten.  Both are reported.

:class:`ClockOffsetMonitor` is pure (stamps and times in, verdicts out).
:class:`ClockWatch` wires it to a bus: ``fleetctl vehicle`` subscribes it to
the decision-maker's state (every vehicle's, on the decision-maker) and polls
it from the control loop, which logs a warning and sets the systemd status
when a clock goes beyond tolerance and again when it is back.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter, deque
from dataclasses import dataclass
from typing import Callable

from fleetctl.core.messages import MessageError, VehicleState, decode
from fleetctl.transport.base import Bus, Subscription

log = logging.getLogger(__name__)

CLOCK_OFFSET_TOLERANCE_S = 0.05  # a sixth of the 300 ms leader-state watchdog; chrony on a LAN keeps well under 1 ms
CLOCK_WINDOW_S = 5.0  # the smallest age over this long: 100 states at 20 Hz, some of them with a near-zero delay
POLL_PERIOD_S = 1.0


@dataclass(frozen=True)
class ClockVerdict:
    sender: int
    offset_s: float  # smallest (received - stamp) over the window: > 0 states arrive old, < 0 from the future
    beyond: bool

    def describe(self, tolerance_s: float) -> str:
        if not self.beyond:
            return f"clock offset to vehicle {self.sender} back within {tolerance_s:g} s ({self.offset_s:+.3f} s)"
        if self.offset_s < 0:
            what = f"its clock is ahead of ours by at least {-self.offset_s:.3f} s"
        else:
            what = f"its states arrive at least {self.offset_s:.3f} s old (our clock ahead, or a slow link)"
        return f"clock offset to vehicle {self.sender} beyond {tolerance_s:g} s: {what}; check chrony (chronyc tracking)"


class ClockOffsetMonitor:
    def __init__(self, tolerance_s: float = CLOCK_OFFSET_TOLERANCE_S, window_s: float = CLOCK_WINDOW_S):
        if not (tolerance_s > 0.0 and window_s > 0.0):
            raise ValueError("tolerance_s and window_s must be positive")
        self.tolerance_s = tolerance_s
        self.window_s = window_s
        self._ages: dict[int, deque[tuple[float, float]]] = {}  # per sender: (received, age), ages increasing
        self._beyond: dict[int, bool] = {}

    def observe(self, sender: int, stamp_s: float, received_s: float) -> None:
        """One message of ``sender`` stamped ``stamp_s`` (its clock) received at ``received_s`` (ours)."""
        age = received_s - stamp_s
        window = self._ages.setdefault(sender, deque())
        while window and window[-1][1] >= age:  # a sliding-window minimum: older, larger ages can never be it
            window.pop()
        window.append((received_s, age))

    def offset(self, sender: int, now_s: float) -> float | None:
        """The smallest age of ``sender``'s messages over the last ``window_s`` (None: none heard)."""
        window = self._ages.get(sender)
        while window and window[0][0] < now_s - self.window_s:
            window.popleft()
        return window[0][1] if window else None

    def changes(self, now_s: float) -> list[ClockVerdict]:
        """The senders whose verdict (beyond tolerance or not) changed since the last call."""
        out = []
        for sender in sorted(self._ages):
            offset = self.offset(sender, now_s)
            if offset is None:
                continue  # not heard lately: the follower's watchdog speaks for that
            beyond = abs(offset) > self.tolerance_s
            if beyond != self._beyond.get(sender, False):
                self._beyond[sender] = beyond
                out.append(ClockVerdict(sender, offset, beyond))
        return out

    @property
    def beyond(self) -> list[int]:
        return sorted(s for s, b in self._beyond.items() if b)


class ClockWatch:
    """A :class:`ClockOffsetMonitor` fed by VehicleState payloads from ``key_expr`` on ``bus``."""

    def __init__(self, bus: Bus, key_expr: str, own_id: int, clock: Callable[[], float],
                 monitor: ClockOffsetMonitor | None = None, report: Callable[[str], object] | None = None):
        self.monitor = monitor or ClockOffsetMonitor()
        self.own_id = own_id
        self.clock = clock
        self.report = report
        self.counters: Counter[str] = Counter()
        self._lock = threading.Lock()  # payloads arrive on the transport's threads, polls on the loop's
        self._next_poll_s = -float("inf")
        self._sub: Subscription = bus.subscribe(key_expr, self.on_payload)

    def on_payload(self, payload: bytes) -> None:
        received = self.clock()
        try:
            msg = decode(payload)
        except MessageError:
            return  # the node counts bad payloads under their field; a clock has nothing to learn from them
        if isinstance(msg, VehicleState) and msg.sender != self.own_id:
            with self._lock:
                self.monitor.observe(msg.sender, msg.stamp_s, received)

    def poll(self) -> list[ClockVerdict]:
        """From the control loop: log (and ``report``) every change, at most once per POLL_PERIOD_S."""
        now = self.clock()
        if now < self._next_poll_s:
            return []
        self._next_poll_s = now + POLL_PERIOD_S
        with self._lock:
            changes = self.monitor.changes(now)
        for verdict in changes:
            text = verdict.describe(self.monitor.tolerance_s)
            self.counters["clock_offset_beyond_tolerance" if verdict.beyond else "clock_offset_recovered"] += 1
            (log.warning if verdict.beyond else log.info)("%s", text)
            if self.report is not None:
                self.report(text)
        return changes

    def close(self) -> None:
        self._sub.close()
