"""systemd's notify protocol, written out: a ``Type=notify`` unit learns that
the vehicle program is up (``READY=1``), that its control loop still turns
(``WATCHDOG=1``, from the loop itself, so a hung loop stops the pings and
systemd restarts the service) and what it is doing (``STATUS=...``).

The protocol is one datagram per message to the unix socket named by
``NOTIFY_SOCKET`` (a path, or ``@name`` for the abstract namespace); see
sd_notify(3).  Without ``NOTIFY_SOCKET`` (not started by systemd) every call
does nothing.  A failed send is counted, never raised: the control loop must
not die of its supervisor going away.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from collections import Counter
from typing import Callable, Mapping

WATCHDOG_PINGS_PER_PERIOD = 4  # ping 4 times per WatchdogSec: one late tick is not a restart


class SdNotifier:
    def __init__(self, environ: Mapping[str, str] | None = None, clock: Callable[[], float] = time.monotonic):
        env = os.environ if environ is None else environ
        self.address = _address(env.get("NOTIFY_SOCKET", ""))
        self.watchdog_period_s = _watchdog_period(env)
        self._clock = clock
        self._next_ping_s = -float("inf")
        self._sock: socket.socket | None = None
        self._stopping = False
        self._lock = threading.RLock()  # re-entered: watchdog() and stopping() send while holding it
        self.counters: Counter[str] = Counter()

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, message: str) -> bool:
        """Send one notify message (e.g. ``"READY=1"``); False if not sent."""
        if self.address is None:
            return False
        try:
            with self._lock:  # made once: the loop's thread and the main thread both send
                if self._sock is None:
                    self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                    self._sock.setblocking(False)  # a supervisor that does not read must not stall the control loop
                sock = self._sock
            sock.sendto(message.encode("utf-8", "replace"), self.address)
        except OSError:
            self.counters["notify_errors"] += 1
            return False
        self.counters["notify_sent"] += 1
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={_one_line(status)}" if status else ""))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={_one_line(text)}")

    def stopping(self) -> bool:
        """Shutdown has begun: systemd stops watching, and the loop's last ticks ping no more."""
        with self._lock:
            self._stopping = True
            return self.notify("STOPPING=1")

    def watchdog(self) -> bool:
        """Call from every control tick: pings ``WATCHDOG=1`` a few times per ``WATCHDOG_USEC``."""
        if self.watchdog_period_s is None:
            return False
        now = self._clock()
        with self._lock:  # the loop's thread pings, the main thread says STOPPING: never a ping after it
            if self._stopping or now < self._next_ping_s:
                return False
            self._next_ping_s = now + self.watchdog_period_s / WATCHDOG_PINGS_PER_PERIOD
            return self.notify("WATCHDOG=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _address(value: str) -> str | bytes | None:
    if value.startswith("@"):  # abstract namespace: a leading NUL byte instead of the @
        return b"\0" + value[1:].encode()
    return value if value.startswith("/") else None  # anything else (vsock:, empty) is not ours to speak


def _watchdog_period(env: Mapping[str, str]) -> float | None:
    """WATCHDOG_USEC in seconds, if the watchdog is on and meant for this process (WATCHDOG_PID)."""
    pid = env.get("WATCHDOG_PID")
    if pid and pid != str(os.getpid()):
        return None
    try:
        usec = int(env.get("WATCHDOG_USEC", "0"))
    except ValueError:
        return None
    return usec / 1e6 if usec > 0 else None


def _one_line(text: str) -> str:
    return " ".join(str(text).split())
