"""Silent fleet mates as obstacles: stop rather than drive into one.

Nothing in the fleet's control sees a vehicle: the formation keeps its members
apart, but a vehicle whose program died (or froze, or lost its link) stands
where its own watchdog stopped it, and the formation goes on around its empty
place.  A successor that took over from behind it, or a follower whose slot
lies behind it, then drives into it.  The decision-maker hears every state, so
it knows each silent vehicle's last pose: :meth:`WreckGuard.hazard` says when
a moving vehicle's path ahead reaches one within its stopping distance, and
the decision-maker then holds the fleet (:class:`WreckHold`).
A range sensor that saw vehicles would turn the wreck into an obstacle for the
decision layer to pass; this is the guard for when nothing does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from fleetctl.core.fleet import FleetPlan
from fleetctl.core.geometry import slots_where_they_stand

DEFAULT_DECEL_MPS2 = 1.0  # a vehicle with no acceleration limit given: brake as if it had a gentle one


@dataclass(frozen=True)
class WreckGuard:
    radius_m: float  # a vehicle's footprint radius (the disc around its footprint)
    decel_mps2: float  # the braking a stopping fleet can count on
    margin_m: float = 0.5  # clearance kept to a wreck, sideways and ahead
    reaction_s: float = 0.5  # from the hazard to the braking of the last follower (state period, latency, control law)

    def stopping_distance(self, speed_mps: float) -> float:
        v = max(speed_mps, 0.0)
        return v * self.reaction_s + v * v / (2.0 * self.decel_mps2) + self.margin_m

    def hazard(self, poses: np.ndarray, speeds: np.ndarray, wrecks: Mapping[int, tuple[float, float]]) -> tuple[int, int, float] | None:
        """(vehicle, wreck, gap in m) for a vehicle of ``poses`` (NaN rows:
        unknown, skipped) whose straight path ahead meets the footprint of a
        wreck (last known x, y) within its stopping distance, the nearest first;
        None if there is none."""
        if not wrecks:
            return None
        reach = 2.0 * self.radius_m  # two footprints touch when their centres are this close
        worst = None
        for i in np.flatnonzero(np.isfinite(poses).all(axis=1)).tolist():
            x, y, th = poses[i]
            c, s = np.cos(th), np.sin(th)
            v = float(speeds[i, 0]) if np.isfinite(speeds[i, 0]) else 0.0
            for j, (wx, wy) in wrecks.items():
                if j == i:
                    continue
                along = c * (wx - x) + s * (wy - y)
                across = -s * (wx - x) + c * (wy - y)
                if along <= 0.0 or abs(across) >= reach + self.margin_m:
                    continue  # behind, or beside with room
                gap = float(along - reach)
                if gap <= self.stopping_distance(v) and (worst is None or gap < worst[2]):
                    worst = (i, int(j), gap)
        return worst


class WreckHold:
    """What the decision-maker does with its :class:`WreckGuard`: once a hazard
    is seen, hold the fleet (the decision-maker stops; every follower is held
    where it stands, since a change under way would go on moving followers to
    slots whose paths nobody checked against the wreck) until that vehicle is
    heard again; a dead one stays where it is, and so does the fleet."""

    def __init__(self, guard: WreckGuard, guide_offset_m: float):
        self.guard = guard
        self.guide_offset_m = guide_offset_m
        self.wreck: int | None = None  # the silent vehicle the fleet is held for
        self._frozen: tuple[np.ndarray, np.ndarray] | None = None  # (slots, zero rates) the followers hold meanwhile

    def update(self, poses: np.ndarray, speeds: np.ndarray, wrecks: Mapping[int, tuple[float, float]]) -> list[tuple[str, int, str]]:
        """Judge this tick (``wrecks``: last x, y of every vehicle silent for its
        lease); returns the events it gives rise to, as (kind, vehicle, detail)."""
        events = []
        if self.wreck is not None:
            if self.wreck in wrecks:
                return events
            events.append(("wreck-clear", self.wreck, f"vehicle {self.wreck} heard again"))
            self.wreck, self._frozen = None, None
        hit = self.guard.hazard(poses, speeds, wrecks)
        if hit is not None:
            moving, self.wreck, gap = hit
            events.append(("wreck-stop", self.wreck, f"vehicle {moving} is {gap:.1f} m from silent vehicle {self.wreck}, "
                                                     "within its stopping distance: the fleet stops"))
        return events

    @property
    def holding(self) -> bool:
        return self.wreck is not None

    def frozen(self, plan: FleetPlan, poses: np.ndarray) -> FleetPlan:
        """``plan`` with every follower's slot where it stood when the hold began."""
        if self._frozen is None:
            slots = slots_where_they_stand(plan.leader_of, poses, self.guide_offset_m, plan.slots)[0]
            self._frozen = (slots, np.zeros_like(slots))
        slots, rates = self._frozen
        # held: read rigidly, not along the leader's trail (core/trail.py): there, where a follower
        # stands in the leader's frame is another place wherever the trail bends (two drove into each other)
        return dataclasses.replace(plan, slots=slots, slot_rate=rates, in_transition=False, held=True)
