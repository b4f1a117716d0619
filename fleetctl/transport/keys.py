"""The key space of one fleet (docs/protocol.md), written once for every program.

A fleet name becomes one chunk of a Zenoh key expression, so it is restricted
to characters that can never be a wildcard or a separator (``*``, ``$``,
``/``, ``?``, ``#``): a typo in a config must not subscribe a vehicle to
another fleet's commands.  Everything a fleet says lives under
``fleet/<fleet>/``, so one access-control rule covers it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")


@dataclass(frozen=True)
class FleetKeys:
    fleet: str

    def __post_init__(self) -> None:
        if not _NAME.fullmatch(self.fleet):
            raise ValueError(f"fleet name {self.fleet!r}: use 1-64 letters, digits, '_' or '-'")

    @property
    def prefix(self) -> str:
        return f"fleet/{self.fleet}"

    @property
    def all(self) -> str:
        """Every key of the fleet (access control, recorders)."""
        return f"{self.prefix}/**"

    def vehicle_prefix(self, vehicle: int) -> str:
        """The subtree of vehicle ``vehicle``'s keys, without the trailing ``/**``."""
        return f"{self.prefix}/vehicle/{check_vehicle_id(vehicle)}"

    def state(self, vehicle: int) -> str:
        return f"{self.prefix}/vehicle/{vehicle}/state"

    @property
    def states(self) -> str:
        return f"{self.prefix}/vehicle/*/state"

    def scan(self, vehicle: int) -> str:
        return f"{self.prefix}/vehicle/{vehicle}/scan"

    def formation(self, vehicle: int) -> str:
        return f"{self.prefix}/vehicle/{vehicle}/formation"

    def order(self, vehicle: int) -> str:
        return f"{self.prefix}/vehicle/{vehicle}/order"

    def report(self, vehicle: int) -> str:
        return f"{self.prefix}/vehicle/{vehicle}/report"

    @property
    def reports(self) -> str:
        return f"{self.prefix}/vehicle/*/report"


def check_vehicle_id(vehicle_id: int) -> int:
    if not isinstance(vehicle_id, int) or isinstance(vehicle_id, bool) or vehicle_id < 0:
        raise ValueError(f"vehicle id {vehicle_id!r}: a non-negative integer")
    return vehicle_id
