"""Fault injection on the emulated autopilot's outgoing frames.

A :class:`FaultInjector` sits between the emulator and its socket: it can
swallow heartbeats (to look like a dead autopilot while telemetry goes on),
drop or delay any frame, and emit garbage: random bytes, truncated copies of
real frames and frames with a flipped payload bit (bad CRC).  Seeded, so a
failing test replays exactly.
"""

from __future__ import annotations

import heapq
import random
from dataclasses import dataclass

from fleetctl.settings import field


@dataclass(frozen=True)
class FaultSettings:
    drop_heartbeats: bool = field(False, doc="send no HEARTBEAT (telemetry continues)")
    drop_probability: float = field(0.0, ge=0.0, le=1.0, doc="probability a frame is dropped")
    delay_s: float = field(0.0, ge=0.0, le=10.0, doc="every frame is delivered this late")
    garbage_probability: float = field(0.0, ge=0.0, le=1.0, doc="probability a sent frame is followed by a garbage datagram")
    seed: int = field(0, ge=0, doc="random seed")


class FaultInjector:
    def __init__(self, settings: FaultSettings | None = None):
        self.settings = settings or FaultSettings()
        self._rng = random.Random(self.settings.seed)
        self._queue: list[tuple[float, int, bytes]] = []
        self._n = 0
        self.dropped = 0
        self.garbage_sent = 0

    def configure(self, settings: FaultSettings) -> None:
        """Change faults at run time (tests switch heartbeats off and on)."""
        self.settings = settings
        self._rng = random.Random(settings.seed)

    def outgoing(self, frame: bytes, is_heartbeat: bool, now: float) -> list[bytes]:
        """Datagrams to send now for ``frame`` (plus anything whose delay expired)."""
        s = self.settings
        out: list[bytes] = []
        if is_heartbeat and s.drop_heartbeats:
            self.dropped += 1
        elif s.drop_probability and self._rng.random() < s.drop_probability:
            self.dropped += 1
        elif s.delay_s > 0.0:
            self._n += 1
            heapq.heappush(self._queue, (now + s.delay_s, self._n, frame))
        else:
            out.append(frame)
        if s.garbage_probability and self._rng.random() < s.garbage_probability:
            out.append(self._garbage(frame))
            self.garbage_sent += 1
        return out + self.due(now)

    def due(self, now: float) -> list[bytes]:
        out = []
        while self._queue and self._queue[0][0] <= now:
            out.append(heapq.heappop(self._queue)[2])
        return out

    def _garbage(self, frame: bytes) -> bytes:
        kind = self._rng.randrange(3)
        if kind == 0:
            return bytes(self._rng.randrange(256) for _ in range(self._rng.randrange(1, 300)))
        if kind == 1:
            return frame[: self._rng.randrange(1, max(len(frame), 2))]
        corrupt = bytearray(frame)
        i = self._rng.randrange(10, len(corrupt)) if len(corrupt) > 10 else 0
        corrupt[i] ^= 1 << self._rng.randrange(8)
        return bytes(corrupt)
