"""Topic names of one fleet.

A fleet name becomes one chunk of a Zenoh key expression, so it is restricted
to characters that can never be a wildcard or a separator (``*``, ``$``,
``/``, ``?``, ``#``): a typo in a config must not subscribe a vehicle to
another fleet's commands.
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
    def leader_state(self) -> str:
        return f"fleet/{self.fleet}/leader/state"

    @property
    def formation(self) -> str:
        return f"fleet/{self.fleet}/formation"

    @property
    def everything(self) -> str:
        """Every key of this fleet (what the access-control rules are scoped to)."""
        return f"fleet/{self.fleet}/**"

    def vehicle_state(self, vehicle_id: int) -> str:
        return f"{self.vehicle_prefix(vehicle_id)}/state"

    def vehicle_prefix(self, vehicle_id: int) -> str:
        """The keys only vehicle ``vehicle_id`` may publish on, without the trailing ``/**``."""
        return f"fleet/{self.fleet}/vehicle/{check_vehicle_id(vehicle_id)}"


def check_vehicle_id(vehicle_id: int) -> int:
    if not isinstance(vehicle_id, int) or isinstance(vehicle_id, bool) or vehicle_id < 0:
        raise ValueError(f"vehicle id {vehicle_id!r}: a non-negative integer")
    return vehicle_id
