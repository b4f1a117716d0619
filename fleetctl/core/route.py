"""A scripted leader: (v, w) from a list of timed segments, slots held fixed.

This is the brain of the formation-keeping scenarios (paper §3.1, the
S-shaped route).  Consecutive segments are joined by a raised-cosine blend of
``blend_s`` so the leader's (v, w) are continuous: a real leader cannot step
its speed either, and a step would be an artefact the followers chase.
"""

from __future__ import annotations

import bisect
import copy
import itertools
import math
from typing import Mapping, Sequence

import numpy as np

from fleetctl.core.fleet import FleetPlan
from fleetctl.core.interfaces import RangeScan


class ScriptedRoute:
    needs_fleet_state = False

    def __init__(self, segments: Sequence[tuple[float, float, float]], blend_s: float, v0: float, slots: np.ndarray):
        """``segments``: (duration_s, v, w); ``v0``: the leader's speed at t=0."""
        # plain floats, not arrays: command() runs every control tick on one scalar t
        self.starts = tuple(itertools.accumulate([0.0] + [float(s[0]) for s in segments[:-1]])) if segments else ()
        self.values = tuple((float(s[1]), float(s[2])) for s in segments)
        self.blend_s = blend_s
        self.v0 = v0
        n = len(slots) + 1
        self.leader_of = np.zeros(n, dtype=int)
        self.leader_of[0] = -1
        self.slots = np.vstack([np.zeros((1, 2)), np.asarray(slots, dtype=float).reshape(-1, 2)])
        self.slot_rate = np.zeros_like(self.slots)
        self.leader = 0

    def led_by(self, vehicle: int) -> "ScriptedRoute":
        """The same route and formation with ``vehicle`` leading (a successor
        after leader loss): every other vehicle keeps its place in the formation,
        now held relative to ``vehicle`` (the old leader's place stays free for it)."""
        out = copy.copy(self)
        out.leader = vehicle
        out.leader_of = np.full(len(self.slots), vehicle, dtype=int)
        out.leader_of[vehicle] = -1
        # slots are in the leader's frame, and leader and formation share a heading: a shift
        out.slots = self.slots - self.slots[vehicle]
        out.slots[vehicle] = 0.0
        out.slot_rate = np.zeros_like(out.slots)
        return out

    def command(self, t: float) -> tuple[float, float]:
        if len(self.values) == 0:
            return self.v0, 0.0
        i = bisect.bisect_right(self.starts, t) - 1
        if i < 0:
            return self.v0, 0.0
        prev = (self.v0, 0.0) if i == 0 else self.values[i - 1]
        cur = self.values[i]
        since = t - self.starts[i]
        if self.blend_s > 0.0 and since < self.blend_s:
            a = 0.5 - 0.5 * math.cos(math.pi * since / self.blend_s)
            return float(prev[0] + (cur[0] - prev[0]) * a), float(prev[1] + (cur[1] - prev[1]) * a)
        return cur

    def plan(self, t: float, poses: np.ndarray, speeds: np.ndarray, scans: Mapping[int, RangeScan], reports: Mapping | None = None) -> FleetPlan:
        return FleetPlan(
            leader_of=self.leader_of,
            slots=self.slots,
            slot_rate=self.slot_rate,
            target_slots=self.slots,  # fixed slots: always the target
            leader_cmd={self.leader: self.command(t)},
            formation="base",
        )

    def distance(self, t_end: float, dt: float = 0.01) -> float:
        """Distance the script drives the leader in ``[0, t_end]`` (|v| integrated, trapezoid rule)."""
        steps = max(1, int(math.ceil(t_end / dt)))
        speeds = [abs(self.command(k * t_end / steps)[0]) for k in range(steps + 1)]
        return (sum(speeds) - 0.5 * (speeds[0] + speeds[-1])) * t_end / steps
