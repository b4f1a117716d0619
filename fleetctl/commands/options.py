"""What every program of the runtime shares: opening its Zenoh session, and
running until SIGINT/SIGTERM or a duration."""

from __future__ import annotations

import math
import signal
import threading
import time
from pathlib import Path
from typing import Iterable

import zenoh

from fleetctl.settings import SettingsError
from fleetctl.transport.zenoh_bus import ZenohBus, ZenohConfigError, config_from_file, session_config


def zenoh_bus(config_file: Path | None, mode: str, connect: Iterable[str], listen: Iterable[str], *, where: str) -> ZenohBus:
    """A session from ``config_file``, else from ``mode`` and explicit endpoints; errors name ``where``."""
    try:
        if config_file is not None:
            return ZenohBus(config_from_file(config_file))
        return ZenohBus(session_config(mode, connect=connect, listen=listen))
    except (ZenohConfigError, zenoh.ZError) as exc:  # ZError: e.g. the router is not reachable
        raise SettingsError(where, "zenoh", str(exc)) from None


def run_until_signalled(duration_s: float | None) -> None:
    """Block until SIGINT/SIGTERM, or ``duration_s`` (None: no limit); handlers restored after."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        end = math.inf if duration_s is None else time.monotonic() + duration_s
        while not stop.wait(min(0.5, max(0.0, end - time.monotonic()))) and time.monotonic() < end:
            pass  # short waits: the signal handler runs between them
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
