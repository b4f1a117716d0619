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
