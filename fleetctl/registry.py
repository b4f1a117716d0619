"""Drivers found by name, python-can style.

Drivers register as entry points in the ``fleetctl.drivers`` group (see
pyproject.toml), so a third-party package can add one without touching
fleetctl, and nothing is imported until a config asks for it by name.  Every
driver has one constructor shape, ``Driver.from_table(table, *, source=,
clock=)``: its validated config table, the file it came from (for errors),
and the clock it stamps poses with.  :func:`build` is the one call that makes
any of them.
"""

from __future__ import annotations

import time
from importlib.metadata import entry_points
from typing import Any, Callable

GROUP = "fleetctl.drivers"


class UnknownDriverError(LookupError):
    pass


def available() -> list[str]:
    return sorted(ep.name for ep in entry_points(group=GROUP))


def load(name: str) -> Any:
    """The driver class registered as ``name``."""
    for ep in entry_points(group=GROUP):
        if ep.name == name:
            return ep.load()
    raise UnknownDriverError(f"no driver named {name!r}; available: {', '.join(available()) or 'none'}")


def build(name: str, table: dict, *, source: str = "", clock: Callable[[], float] = time.monotonic) -> Any:
    """The driver ``name`` built from its config ``table`` (a MotionDriver and PoseSource)."""
    return load(name).from_table(table, source=source, clock=clock)
