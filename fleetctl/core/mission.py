"""When a mission is done: the fleet is at its end, back in its base formation.

A :class:`MissionMonitor` is fed the ground truth once per control tick (true
poses, the brain's plan, the time) and says whether the mission is complete.
The simulator calls it to stop a run early; the metrics replay it over the
recorded truth, so both see the same completion tick.

Complete means, at one tick, all of:

* every (sub-)leader has reached the end (:class:`RouteEnd`: its arc length
  along the mission route is at least the route's length; :class:`ScriptEnd`:
  the script has played out and the leader has driven its scripted distance);
* the fleet is in its base formation at nominal spacing, no change under way
  (one leader, the base roles, target slots equal to the base slots);
* every follower is within ``tolerance_m`` of its target slot, and has been
  for the last ``hold_s`` (a follower sweeping through its slot is not in it).

After leader loss, when one other vehicle leads the whole fleet, the base
formation is the old one held relative to it (what a successor keeps, see
:meth:`ScriptedRoute.led_by`), the script's distance counts on from where the
new leader took over, and vehicles ``lost`` (their program dead) are not
waited for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleetctl.core.fleet import FleetPlan
from fleetctl.core.frenet import Route
from fleetctl.core.geometry import relative_state

SLOT_TOLERANCE_PER_M = 0.25  # 0.5 m for the paper's 2 m vehicles
BASE_SLOT_MATCH_M = 1e-3
STALL_DECLARE_SLACK_S = 10.0  # a block declared this soon after the fleet last moved explains the stall (it stops after declaring)  # target slots this close to the base slots are the base formation


def slot_tolerance(vehicle_width_m: float, vehicle_length_m: float | None = None) -> float:
    """Completion tolerance on a follower's slot error: a quarter of the vehicle's size."""
    return SLOT_TOLERANCE_PER_M * max(vehicle_width_m, vehicle_length_m or 0.0)


class RouteEnd:
    """The end of a mission route: its last waypoint, reached within ``slack_m``
    along the route (the leaders stop there: :meth:`SubFleetPilot.end_cap`)."""

    def __init__(self, waypoints: np.ndarray, slack_m: float = 0.0):
        self.route = Route(waypoints)
        self.end_s = self.route.total
        self.slack_m = slack_m

    def progress(self, t: float, xy: np.ndarray, travelled_m: float) -> float:
        s, _, _ = self.route.project_point(float(xy[0]), float(xy[1]))
        return min(max(s / self.end_s, 0.0), 1.0)

    def reached(self, t: float, xy: np.ndarray, travelled_m: float) -> bool:
        return self.route.project_point(float(xy[0]), float(xy[1]))[0] >= self.end_s - self.slack_m


class ScriptEnd:
    """The end of a scripted route: time ``end_t``, by which the leader has
    driven ``length_m`` (the script's distance) less ``slack_m``."""

    def __init__(self, end_t: float, length_m: float, slack_m: float):
        self.end_t = end_t
        self.length_m = length_m
        self.slack_m = slack_m

    def progress(self, t: float, xy: np.ndarray, travelled_m: float) -> float:
        if self.length_m <= self.slack_m:  # a script that stands still: only time runs
            return min(max(t / self.end_t, 0.0), 1.0)
        return min(max(travelled_m / self.length_m, 0.0), 1.0)

    def reached(self, t: float, xy: np.ndarray, travelled_m: float) -> bool:
        return t >= self.end_t - 1e-9 and travelled_m >= self.length_m - self.slack_m


@dataclass
class TickStatus:
    """What the monitor saw at its latest tick."""

    t: float = math.nan
    progress: float = 0.0
    leaders_at_end: bool = False
    in_base: bool = False
    max_slot_error_m: float | None = None  # largest follower error from its target slot, None without followers


class MissionMonitor:
    def __init__(
        self,
        end: RouteEnd | ScriptEnd,
        base_leader_of: np.ndarray,
        base_slots: np.ndarray,
        guide_offset_m: float,
        tolerance_m: float,
        hold_s: float = 1.0,
        stall_s: float = 10.0,
    ):
        """``base_slots[n, 2]``: the base formation at nominal spacing (leader rows 0).

        A (sub-)leader that moves less than ``tolerance_m`` in ``stall_s``
        before completion, away from the end, is reported in :attr:`blocked`
        until it moves more than ``tolerance_m`` within ``stall_s`` again, stops
        leading, or the mission completes (:meth:`_watch_stalls`);
        :attr:`drove_on_at` is when the last such stall was dropped."""
        self.end = end
        self.base_leader_of = np.asarray(base_leader_of, dtype=int)
        self.base_slots = np.asarray(base_slots, dtype=float)
        self.d = guide_offset_m
        self.tolerance_m = tolerance_m
        self.hold_s = hold_s
        self.stall_s = stall_s
        self.completed_at: float | None = None
        self.blocked: dict | None = None
        self._blocked_leader: int | None = None  # whose stall ``blocked`` is
        self.drove_on_at = -math.inf  # when a stall was last dropped: reasons declared before it are not the block's
        self.last = TickStatus()
        self._inside_since: float | None = None
        self._prev_xy: np.ndarray | None = None
        self._travelled = 0.0  # the fleet leader's path length: the scripted leader's distance
        self._origin_slots = self.base_slots.copy()
        self._leader = int(np.flatnonzero(self.base_leader_of < 0)[0])
        self._anchor: dict[int, tuple[float, float, float]] = {}  # leader -> (t, x, y) where it last moved

    def __call__(self, t: float, poses: np.ndarray, plan: FleetPlan, lost: np.ndarray | None = None) -> bool:
        """The simulator's hook: True once the mission is complete."""
        return self.observe(t, poses, plan.leader_of, plan.target_slots, plan.in_transition, lost)

    def observe(self, t: float, poses: np.ndarray, leader_of: np.ndarray, target_slots: np.ndarray, in_transition: bool,
                lost: np.ndarray | None = None) -> bool:
        if self.completed_at is not None:
            return True
        poses = np.asarray(poses, dtype=float)
        leader_of = np.asarray(leader_of)
        leaders = np.flatnonzero(leader_of < 0)
        if len(leaders) == 1 and int(leaders[0]) != self._leader and (self.base_leader_of < 0).sum() == 1:
            self._rebase(int(leaders[0]))
        if self._prev_xy is not None:
            self._travelled += float(np.hypot(*(poses[self._leader, :2] - self._prev_xy)))
        self._prev_xy = poses[self._leader, :2].copy()
        st = TickStatus(t=t)
        st.progress = min(self.end.progress(t, poses[i, :2], self._travelled) for i in leaders)
        at_end = [self.end.reached(t, poses[i, :2], self._travelled) for i in leaders]
        st.leaders_at_end = all(at_end)
        st.in_base = (
            not in_transition
            and np.array_equal(leader_of, self.base_leader_of)
            and float(np.abs(np.asarray(target_slots) - self.base_slots).max(initial=0.0)) <= BASE_SLOT_MATCH_M
        )
        followers = np.flatnonzero((leader_of >= 0) & (True if lost is None else ~np.asarray(lost, dtype=bool)))
        if len(followers):
            lx, ly, _ = relative_state(poses[followers], poses[leader_of[followers]], self.d)
            tgt = np.asarray(target_slots)[followers]
            st.max_slot_error_m = float(np.hypot(tgt[:, 0] - lx, tgt[:, 1] - ly).max())
        inside = st.in_base and (st.max_slot_error_m is None or st.max_slot_error_m <= self.tolerance_m)
        if not inside:
            self._inside_since = None
        elif self._inside_since is None:
            self._inside_since = t
        self.last = st
        if inside and st.leaders_at_end and t - self._inside_since >= self.hold_s - 1e-9:
            self.completed_at = t
            self._drop_block(t)  # a completed fleet is not blocked
            return True
        self._watch_stalls(t, poses, leaders, st.progress, at_end)
        return False

    def _rebase(self, leader: int) -> None:
        """A successor leads: the base formation held relative to it."""
        self._leader = leader
        self.base_leader_of = np.full(len(self.base_leader_of), leader, dtype=int)
        self.base_leader_of[leader] = -1
        self.base_slots = self._origin_slots - self._origin_slots[leader]
        self.base_slots[leader] = 0.0
        self._prev_xy = None

    def _watch_stalls(self, t: float, poses: np.ndarray, leaders: np.ndarray, progress: float, at_end: list[bool]) -> None:
        """A (sub-)leader that stands still is blocked, unless it stands at the end
        waiting for its fleet (its anchor then moves with it).  A stall the
        fleet drives on from is no block: :attr:`blocked` is the stall it is
        in at the end (a fleet that stood 10 s while it reshaped, then drove on
        to 98 % of its mission before the time limit, was reported blocked at
        23 %: sweep seed 1, 0159)."""
        for i in list(self._anchor):
            if i not in leaders:
                del self._anchor[i]
                if self._blocked_leader == i:  # it no longer leads (a merge, a successor): its stall is over
                    self._drop_block(t)
        for i, done in zip(leaders.tolist(), at_end):
            x, y = float(poses[i, 0]), float(poses[i, 1])
            t0, x0, y0 = self._anchor.get(i, (t, x, y))
            if done or i not in self._anchor or math.hypot(x - x0, y - y0) > self.tolerance_m:
                self._anchor[i] = (t, x, y)
                if self._blocked_leader == i:
                    self._drop_block(t)
            elif t - t0 >= self.stall_s - 1e-9 and self._blocked_leader in (None, i):
                # stood stall_s: blocked, and from here on driving on is moving more than the
                # tolerance within stall_s (judged from where the stall began, blocked leaders
                # creeping towards their stop points "drove on": 0.7 m in 65 s, 0044; 0.18 m in
                # 270 s, 0.7 m robots with a 0.175 m tolerance, 0192)
                self._anchor[i] = (t, x, y)
                if self._blocked_leader is None:
                    self._blocked_leader = i
                    self.blocked = {
                        "t": round(t0, 3),
                        "where": {"x": round(x0, 3), "y": round(y0, 3), "progress": round(progress, 4)},
                        "why": f"leader {i} moved less than {self.tolerance_m:g} m in {self.stall_s:g} s before the mission was complete",
                    }

    def _drop_block(self, t: float) -> None:
        if self.blocked is not None:
            self.drove_on_at = t
        self.blocked, self._blocked_leader = None, None


def explain_block(blocked: dict | None, changes, since: float = -math.inf) -> dict | None:
    """The stall the monitor saw (``blocked``), with the decision layer's reason
    when it declared the fleet blocked (a ``blocked`` change, see
    :meth:`fleetctl.core.decision.DecisionBrain._choose_passage`) before the
    stall was confirmed and after ``since`` (:attr:`MissionMonitor.drove_on_at`:
    a block the fleet drove on from explains nothing later): why nothing fits
    and where the fleet stopped."""
    if blocked is None:
        return None
    until = blocked["t"] + 1e-9
    declared = [c for c in changes if c.kind == "blocked" and since < c.t <= until + STALL_DECLARE_SLACK_S]
    if not declared:
        return blocked
    last = declared[-1]
    out = dict(blocked)
    out["why"] = last.reason
    out["declared_t"] = last.t
    out["where"] = {**blocked["where"], **dict(last.factors)}
    return out
