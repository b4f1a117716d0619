"""A fixed-rate loop that ticks a node, on its own thread, with a clean stop.

The loop never dies of its node: an exception from ``tick`` is counted,
logged (first one, then every 100th) and followed by ``on_error`` (the node's
best-effort stop), and the loop goes on.  After a stall it skips the missed
ticks instead of bursting to catch up: a burst of setpoints is not control.

:meth:`RateLoop.wake` ticks early: a follower's loop is woken by each new
state of its leader, so the control law runs on that state as it arrives
instead of up to a period later (the lockstep harness has the same order:
every vehicle publishes, then every vehicle acts).  A woken loop never ticks
sooner than ``min_gap`` periods after the last tick, and falls back to its
own clock ``fallback`` periods after a woken tick, so a leader that falls
silent still leaves a loop that ticks (and stops its vehicle on the watchdog).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import Callable

log = logging.getLogger(__name__)

WAKE_MIN_GAP = 0.8  # periods: a faster leader (or a burst after a stall) never drives the loop above 1.25x its rate
WAKE_FALLBACK = 1.5  # periods after a woken tick: a leader as fast as this loop, jittering, keeps waking it first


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
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self.run, name=name, daemon=True)
        self.counters: Counter[str] = Counter()

    def start(self) -> "RateLoop":
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Ask the loop to end and wait for it (``on_exit`` runs on the loop's thread)."""
        self._stop.set()
        self._wake.set()  # a loop waiting for a wake is waiting on this event
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def wake(self) -> None:
        """Tick as soon as the minimum gap allows (thread-safe: a transport callback calls it)."""
        self._wake.set()

    def run(self) -> None:
        next_t = self._clock()
        woken = False
        try:
            while not self._stop.is_set():
                started = self._clock()
                self._wake.clear()  # what woke us (or arrived since the last tick) is what this tick uses
                self._once()
                if woken:  # in step with the waker from here: its next one is a period away
                    self.counters["woken_ticks"] += 1
                    next_t = started + WAKE_FALLBACK * self.period_s
                else:
                    next_t += self.period_s
                now = self._clock()
                if now > next_t + self.period_s:  # overran by more than a period: skip, don't burst
                    self.counters["skipped_ticks"] += int((now - next_t) / self.period_s)
                    next_t = now
                woken = self._sleep(next_t, started + WAKE_MIN_GAP * self.period_s)
        finally:
            if self._on_exit is not None:
                self._guard(self._on_exit, "exit")

    def _sleep(self, deadline: float, earliest_wake: float) -> bool:
        """Wait until ``deadline`` or a wake (not before ``earliest_wake``); True when woken."""
        while not self._stop.is_set():
            now = self._clock()
            if now >= deadline:
                return False
            if not self._wake.is_set():
                self._wake.wait(deadline - now)
            elif now >= earliest_wake:
                return True
            else:  # woken too soon after the last tick: hold the wake until the gap is up
                self._stop.wait(min(earliest_wake, deadline) - now)
        return False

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
