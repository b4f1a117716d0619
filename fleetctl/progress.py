"""Progress of a long run on stderr, shown only once it has taken longer than
``delay_s`` (short runs stay quiet, long ones show they are alive).

On a terminal it is a redrawn bar.  In a log (stderr not a terminal) a redrawn
bar would be thousands of lines, so it is one plain line every
``log_period_s`` instead, and one when the run ends.  Inside a worker process
(Monte Carlo) it is silent: the parent shows the progress of the whole batch.
"""

from __future__ import annotations

import multiprocessing
import sys
import time


class Progress:
    def __init__(self, label: str, delay_s: float = 2.0, stream=None, width: int = 30, log_period_s: float = 10.0):
        self.label = label
        self.delay_s = delay_s
        self.stream = stream or sys.stderr
        self.width = width
        self.log_period_s = log_period_s
        self.t0 = time.monotonic()
        self.shown = False
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.enabled = multiprocessing.parent_process() is None
        self._next_log = delay_s

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.t0
        done = fraction >= 1.0
        if elapsed < self.delay_s and not done:
            return
        if done and not self.shown:
            return  # finished before progress was ever needed
        fraction = min(max(fraction, 0.0), 1.0)
        eta = elapsed / fraction - elapsed if fraction > 0 else float("nan")
        if self.tty:
            filled = int(round(self.width * fraction))
            bar = "#" * filled + "-" * (self.width - filled)
            end = "\n" if done else ""
            self.stream.write(f"\r{self.label} [{bar}] {fraction * 100:5.1f}% {elapsed:6.1f}s eta {eta:5.1f}s{end}")
        else:
            if not done and elapsed < self._next_log:
                return
            self._next_log = elapsed + self.log_period_s
            tail = f"done in {elapsed:.1f} s" if done else f"{elapsed:.1f} s, about {eta:.0f} s left"
            self.stream.write(f"{self.label}: {fraction * 100:5.1f}% ({tail})\n")
        self.shown = True
        self.stream.flush()
