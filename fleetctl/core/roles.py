"""A brain that decides in role space for a fleet whose vehicles changed roles.

The decision layer and its formation library number the fleet by role, role 0
the leader.  After leader loss a successor leads: :class:`RolePermutedBrain`
runs an inner brain (on a library :meth:`~fleetctl.core.formations.FormationLibrary.rerooted`
around the successor's role) in which role 0 is played by the successor and
the successor's old role by the lost leader, and translates everything that
crosses it: poses, speeds, scans and reports in, roles, slots, commands,
orders, the vehicles a change names and telemetry out.  :func:`succession` folds every takeover of the
mission into one library and one role map, so a second or third takeover
holds the formation as it is too (rerooting the first library again sent a
deposed leader back to a place it had left, through its neighbours).
"""

from __future__ import annotations

import dataclasses
import re
from typing import Mapping, Sequence

import numpy as np

from fleetctl.core.fleet import VEHICLE_FACTORS, FleetBrain, FleetPlan, FormationChange
from fleetctl.core.formations import FormationLibrary
from fleetctl.core.interfaces import RangeScan

_INDEXED = re.compile(r"(.*)\[(\d+)\]$")  # telemetry keys name a (sub-)leader: "alpha_l[0]"


def succession(library: FormationLibrary, leaders: Sequence[int]) -> tuple[FormationLibrary, np.ndarray]:
    """The library and the role map (``vehicle_of_role``) after the fleet was led
    by ``leaders`` in turn (epoch 0's decision-maker first, the new one last),
    starting from ``library`` with vehicle i in role i and ``leaders[0]`` in role 0."""
    n = library.spec.vehicles
    vehicle_of_role = np.arange(n)
    if not leaders or leaders[0] != 0:
        raise ValueError(f"leaders {list(leaders)}: the library's leader (vehicle 0) comes first")
    for new in leaders[1:]:
        if not 0 <= new < n:
            raise ValueError(f"leader {new}: not a vehicle of this {n}-vehicle library")
        role = int(np.flatnonzero(vehicle_of_role == new)[0])
        if role == 0:
            raise ValueError(f"leaders {list(leaders)}: vehicle {new} takes over from itself")
        library = library.rerooted(role)
        vehicle_of_role[[0, role]] = vehicle_of_role[[role, 0]]
    return library, vehicle_of_role


class RolePermutedBrain:
    def __init__(self, inner: FleetBrain, vehicle_of_role: np.ndarray):
        """``inner`` decides in role space; role r is played by vehicle ``vehicle_of_role[r]``."""
        self.inner = inner
        self.needs_fleet_state = getattr(inner, "needs_fleet_state", True)
        self.vehicle_of_role = np.asarray(vehicle_of_role, dtype=int)
        self.role_of_vehicle = np.argsort(self.vehicle_of_role)
        self._cache: dict[str, tuple[object, np.ndarray]] = {}  # inner array -> translated one, while it is the same object

    def plan(self, t: float, poses: np.ndarray, speeds: np.ndarray, scans: Mapping[int, RangeScan], reports: Mapping | None = None) -> FleetPlan:
        vehicle, role = self.vehicle_of_role, self.role_of_vehicle  # role -> vehicle, vehicle -> role
        p = self.inner.plan(t, poses[vehicle], speeds[vehicle], {int(role[i]): s for i, s in scans.items()},
                            {int(role[i]): r for i, r in (reports or {}).items()})
        return FleetPlan(
            leader_of=self._translated("leader_of", p.leader_of, lambda a: np.where(a[role] < 0, -1, vehicle[np.maximum(a[role], 0)])),
            slots=self._translated("slots", p.slots, lambda a: a[role]),
            slot_rate=self._translated("slot_rate", p.slot_rate, lambda a: a[role]),
            target_slots=self._translated("target_slots", p.target_slots, lambda a: a[role]),
            leader_cmd={int(vehicle[r]): c for r, c in p.leader_cmd.items()},
            orders={int(vehicle[r]): o for r, o in p.orders.items()},
            formation=p.formation,
            in_transition=p.in_transition,
            held=p.held,
            changes=tuple(self._change(c) for c in p.changes),
            telemetry={self._key(k): v for k, v in p.telemetry.items()},
        )

    def _translated(self, name: str, inner: np.ndarray, translate) -> np.ndarray:
        # the inner brain hands out new arrays only on change; so do we (consumers cache by identity)
        cached = self._cache.get(name)
        if cached is None or cached[0] is not inner:
            cached = self._cache[name] = (inner, translate(np.asarray(inner)))
        return cached[1]

    def _change(self, change: FormationChange) -> FormationChange:
        named = [k for k in VEHICLE_FACTORS if k in change.factors]
        if not named:
            return change
        factors = {**change.factors, **{k: int(self.vehicle_of_role[int(change.factors[k])]) for k in named}}
        return dataclasses.replace(change, factors=factors)

    def _key(self, key: str) -> str:
        m = _INDEXED.match(key)
        return f"{m.group(1)}[{int(self.vehicle_of_role[int(m.group(2))])}]" if m else key
