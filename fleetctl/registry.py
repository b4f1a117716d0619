"""Drivers found by name, python-can style.

Drivers register as entry points in the ``fleetctl.drivers`` group (see
pyproject.toml), so a third-party package can add one without touching
fleetctl, and nothing is imported until a config asks for it by name.
"""

from __future__ import annotations

from importlib.metadata import entry_points
from typing import Any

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
