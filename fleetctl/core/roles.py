"""A brain that decides in role space for a fleet whose vehicles changed roles.

The decision layer and its formation library number the fleet by role, role 0
the leader.  After leader loss a successor leads: :class:`RoleSwappedBrain`
runs an inner brain (on a library :meth:`~fleetctl.core.formations.FormationLibrary.rerooted`
around the successor) with role 0 played by the successor and the
successor's old role by the lost leader, and translates everything that
crosses it: poses, speeds, scans and reports in, roles, slots, commands,
orders and telemetry out.
"""

from __future__ import annotations

import re
from typing import Mapping

import numpy as np

from fleetctl.core.fleet import FleetBrain, FleetPlan
from fleetctl.core.interfaces import RangeScan

_INDEXED = re.compile(r"(.*)\[(\d+)\]$")  # telemetry keys name a (sub-)leader: "alpha_l[0]"


class RoleSwappedBrain:
    def __init__(self, inner: FleetBrain, vehicle: int):
        """``inner`` decides in role space; ``vehicle`` plays role 0, the old leader role ``vehicle``."""
        self.inner = inner
        self.needs_fleet_state = getattr(inner, "needs_fleet_state", True)
        self.swap = vehicle
        self._cache: dict[str, tuple[object, np.ndarray]] = {}  # inner array -> translated one, while it is the same object

    def _v(self, i: int) -> int:
        """Role <-> vehicle (the map is its own inverse)."""
        return 0 if i == self.swap else self.swap if i == 0 else i

    def plan(self, t: float, poses: np.ndarray, speeds: np.ndarray, scans: Mapping[int, RangeScan], reports: Mapping | None = None) -> FleetPlan:
        order = np.arange(len(poses))
        order[[0, self.swap]] = order[[self.swap, 0]]
        p = self.inner.plan(t, poses[order], speeds[order], {self._v(i): s for i, s in scans.items()},
                            {self._v(i): r for i, r in (reports or {}).items()})
        return FleetPlan(
            leader_of=self._translated("leader_of", p.leader_of, lambda a: np.where(a[order] < 0, -1, order[np.maximum(a[order], 0)])),
            slots=self._translated("slots", p.slots, lambda a: a[order]),
            slot_rate=self._translated("slot_rate", p.slot_rate, lambda a: a[order]),
            target_slots=self._translated("target_slots", p.target_slots, lambda a: a[order]),
            leader_cmd={self._v(i): c for i, c in p.leader_cmd.items()},
            orders={self._v(i): o for i, o in p.orders.items()},
            formation=p.formation,
            in_transition=p.in_transition,
            changes=p.changes,
            telemetry={self._key(k): v for k, v in p.telemetry.items()},
        )

    def _translated(self, name: str, inner: np.ndarray, translate) -> np.ndarray:
        # the inner brain hands out new arrays only on change; so do we (consumers cache by identity)
        cached = self._cache.get(name)
        if cached is None or cached[0] is not inner:
            cached = self._cache[name] = (inner, translate(np.asarray(inner)))
        return cached[1]

    def _key(self, key: str) -> str:
        m = _INDEXED.match(key)
        return f"{m.group(1)}[{self._v(int(m.group(2)))}]" if m else key
