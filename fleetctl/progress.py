"""A minimal progress bar on stderr that only appears once a run has taken
longer than ``delay_s`` (short runs stay quiet, long ones show they are alive)."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, label: str, delay_s: float = 2.0, stream=None, width: int = 30):
        self.label = label
        self.delay_s = delay_s
        self.stream = stream or sys.stderr
        self.width = width
        self.t0 = time.monotonic()
        self.shown = False
        # a redrawn bar is for a terminal; in a log it would be thousands of lines
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.t0
        if elapsed < self.delay_s and fraction < 1.0:
            return
        if fraction >= 1.0 and not self.shown:
            return  # finished before the bar was ever needed
        self.shown = True
        filled = int(round(self.width * min(max(fraction, 0.0), 1.0)))
        eta = elapsed / fraction - elapsed if fraction > 0 else float("nan")
        bar = "#" * filled + "-" * (self.width - filled)
        end = "\n" if fraction >= 1.0 else ""
        self.stream.write(f"\r{self.label} [{bar}] {fraction * 100:5.1f}% {elapsed:6.1f}s eta {eta:5.1f}s{end}")
        self.stream.flush()
