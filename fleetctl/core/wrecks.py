"""Silent fleet mates as obstacles: stop rather than drive into one.

Nothing in the fleet's control sees a vehicle: the formation keeps its members
apart, but a vehicle whose program died (or froze, or lost its link) stands
where its own watchdog stopped it, and the formation goes on around its empty
place.  A successor that took over from behind it, or a follower whose slot
lies behind it, then drives into it.  The decision-maker hears every state, so
it knows each silent vehicle's last pose: :meth:`WreckGuard.hazard` says when
a moving vehicle's path ahead reaches one within its stopping distance, and
the decision-maker then stops (its followers stop with it, in their slots).
A range sensor that saw vehicles would turn the wreck into an obstacle for the
decision layer to pass; this is the guard for when nothing does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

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
