"""A fixed-rate loop that ticks a node, on its own thread, with a clean stop.

The loop never dies of its node: an exception from ``tick`` is counted,
logged (first one, then every 100th) and followed by ``on_error`` (the node's
best-effort stop), and the loop goes on.  After a stall it skips the missed
ticks instead of bursting to catch up: a burst of setpoints is not control.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import Callable

log = logging.getLogger(__name__)


class RateLoop:
    def __init__(
        self,
        tick: Callable[[], object],
        rate_hz: float,
        *,
        on_error: Callable[[], None] | None = None,
        on_exit: Callable[[], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        name: str = "node-loop",
    ):
        if not 0.0 < rate_hz <= 1000.0:
            raise ValueError(f"rate_hz {rate_hz}: must be in (0, 1000]")
        self.period_s = 1.0 / rate_hz
        self._tick, self._on_error, self._on_exit = tick, on_error, on_exit
        self._clock = clock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.run, name=name, daemon=True)
        self.counters: Counter[str] = Counter()

    def start(self) -> "RateLoop":
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Ask the loop to end and wait for it (``on_exit`` runs on the loop's thread)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def run(self) -> None:
        next_t = self._clock()
        try:
            while not self._stop.is_set():
                self._once()
                next_t += self.period_s
                now = self._clock()
                if now > next_t + self.period_s:  # overran by more than a period: skip, don't burst
                    self.counters["skipped_ticks"] += int((now - next_t) / self.period_s)
                    next_t = now
                self._stop.wait(max(0.0, next_t - now))
        finally:
            if self._on_exit is not None:
                self._guard(self._on_exit, "exit")

    def _once(self) -> None:
        self.counters["ticks"] += 1
        if not self._guard(self._tick, "tick") and self._on_error is not None:
            self._guard(self._on_error, "on_error")

    def _guard(self, fn: Callable[[], object], what: str) -> bool:
        try:
            fn()
            return True
        except Exception:
            self.counters[f"{what}_errors"] += 1
            n = self.counters[f"{what}_errors"]
            if n == 1 or n % 100 == 0:
                log.exception("%s: %s raised (%d so far)", self._thread.name, what, n)
            return False
