"""One (sub-)fleet's perception and steering, run by its own leader.

The decision-maker's brain (:class:`~fleetctl.core.decision.DecisionBrain`)
decides what the fleet is (formation, spacing, split, merge); each (sub-)fleet
leader senses the road with its own scanner and steers itself with a
:class:`SubFleetPilot` (eqs. 25-30, 38, 40 through :func:`steer`).  The
decision-maker pilots its own (sub-)fleet in its own brain; after a split a
promoted leader runs a pilot in its own vehicle program, on the
:class:`SubFleetOrder` the decision-maker sends it (formation, spacing, side,
footprint, the along-road gap to close), and answers with a
:class:`SubFleetReport` (its lane, whether an obstacle is ahead, its factors),
which the decision-maker reads through a :class:`RemotePilot` to scale the
sub-fleet and to decide the merge.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from fleetctl.core.corridor import band_clearance, scan_surfaces
from fleetctl.core.decision_settings import DecisionSettings, FleetGeometry, resolve_lengths
from fleetctl.core.frenet import Route
from fleetctl.core import influence
from fleetctl.core.influence import obstacle_forward_factor
from fleetctl.core.interfaces import RangeScan
from fleetctl.core.perception import Lane, LeaderPerception
from fleetctl.core.steering import CommandSmoother, SteeringSettings, boundary_distances, steer


MAX_DRIFT_HEADING_RAD = 1.2  # a heading further off the route is not driving on along it (_clear_ahead's drift)
MAX_STEEP_HEADING_DEG = 65.0  # the steepest a (sub-)leader heads off the route to reach its lane before a surface
# (below MAX_DRIFT_HEADING_RAD, 69 deg: the strip ahead drifts along the heading no steeper than that)
# beta of a boundary at the 1 mm floor is -2e6, beyond what a PilotReport may carry; far
# short of it the speed is at v_min already (v_0 + B beta), so reports saturate here
BETA_REPORT_FLOOR = -1.0e3
LANE_STALE_S = 0.5  # a lane not confirmed by a scan for this long is not steered by
# In a steep turn no follower drives more than this faster or slower than its leader for the turn.
# Unbounded, the 22 m line abreast turning at the obstacle sped follower 1 to 3.4 m/s; at 0.5 m/s a
# sub-fleet 17 m wide turned at 0.03 rad/s and reached its channel still off it (sweep seed 1: with
# 1.0, worlds 0043, 0067, 0076 and 0109 complete, 142 of the 155 feasible worlds against 139).
STEEP_TURN_SLACK_MPS = 1.0
SPREAD_CAP_SPEED_MPS = 0.5  # below this speed a leader's yaw rate is bounded by its followers' lateral spread (spread_cap)
SPREAD_TURN_SLACK_MPS = 0.1  # the most a follower beside a slow leader drives beyond the leader's speed for its turn


class SubFleetOrder(NamedTuple):
    """What the decision-maker tells a sub-fleet leader to pilot."""

    formation: str
    spacing: float
    side: str | None  # the channel side it takes ("left" / "right"), None: the fleet's own lane
    w_l: float  # footprint half-widths of the sub-fleet (now and after its change, the larger)
    w_r: float
    n_pref: float  # lateral position it prefers in the route frame (where it was when split)
    gap_m: float  # metres behind (> 0) or ahead (< 0) of its base-formation place along the road
    fit_m: float  # free width its target formation needs (margins included): its channel is at least this wide


class SubFleetReport(NamedTuple):
    """What a sub-fleet leader's pilot tells the decision-maker (NaN: not known yet)."""

    n_lo: float  # its lane in the route frame
    n_hi: float
    obstacle_ahead: bool  # an obstacle confirmed within the decision's trigger distance
    n: float  # its own lateral position
    n_target: float
    alpha_l: float
    alpha_r: float
    beta: float
    W_1: float = math.nan
    W_2: float = math.nan


class SubFleetPilot:
    def __init__(self, route: Route, settings: DecisionSettings, geometry: FleetGeometry, baseline: bool = False):
        self.route = route
        self.settings = settings = resolve_lengths(settings, geometry)
        self.geometry = geometry
        self.width_margin_m = geometry.width_margin_m
        self.baseline = baseline
        self.perception = LeaderPerception(route, settings.corridor, settings.estimator)
        self.tan_theta = math.tan(math.radians(settings.estimator.theta_deg))
        self.smoother = CommandSmoother(settings.steering)
        self.telemetry: dict[str, float] = {}
        self.clear_ahead_m = math.inf  # along the road to the first surface in the strip the fleet sweeps
        self.home_n: float | None = None  # the lateral place it returns to where the lane allows (route frame; 0: the route)
        self.split = False  # it leads a split sub-fleet (else the whole fleet)
        self.scan_stamp_s = -math.inf  # of the newest scan sensed

    def sense(self, scan: RangeScan, pose: np.ndarray, footprint: tuple[float, float], side: str | None, n_pref: float,
              fit_m: float, lane_hint: float | None = None) -> None:
        """Digest the leader's newest scan: the free lane that fits ``fit_m`` (the
        free width the (sub-)fleet's target formation needs; the gap at
        ``lane_hint``, route frame, when the decision-maker picked a channel for
        the whole fleet), and how far ahead the strip of ``footprint`` (the
        fleet now and after its change) is clear."""
        s_now, n_now, psi = self.route.heading_error(pose)
        pref = n_pref if side is not None else n_now if lane_hint is None else lane_hint
        # home: a split sub-fleet's place in the formation; the whole fleet's is
        # the mission's route.  Holding its lateral position instead, a fleet
        # pushed off by a boundary (or merged beside the route) stayed there,
        # a boundary's factor flickering with the noise and eq. 31 holding the
        # spacing below nominal: stopped at the mission's end it could move
        # neither back nor out (sweep seed 1, worlds 0001, 0198)
        self.split = side is not None
        self.home_n = (n_pref if math.isfinite(n_pref) else None) if self.split else 0.0
        self.perception.update(scan, pose, pref, side, self.settings.lane_min_width_m, fit_m, fit_m - 2.0 * self.width_margin_m)
        self.scan_stamp_s = scan.stamp_s
        self.clear_ahead_m = self._clear_ahead(scan, pose, s_now, n_now, psi, footprint)

    def _clear_ahead(self, scan: RangeScan, pose: np.ndarray, s_now: float, n_now: float, psi: float,
                     footprint: tuple[float, float]) -> float:
        """Metres ahead to the first surface in the strip the fleet sweeps driving
        straight on (its footprint plus half the margin a side); inf if clear.
        A free gap that holds the strip over the whole look-ahead answers without
        looking at the points again (the common case).

        A leader that would stand (the surface within ``stop_margin_m``) while it
        heads for its lane is given the strip that drifts with it along its
        heading, up to the lane (``band_clearance``'s drift): a sub-fleet 0.7 m
        short of its channel, heading for it, stood before the obstacle's corner
        the straight strip still overlapped, unable to move sideways without
        moving on (sweep seed 1, world 0020).  Only then: given the drifting
        strip all the way in, leaders drove at faces they were turning past
        (180 of the 200 worlds as expected, against 185 without it)."""
        pad = 0.5 * self.width_margin_m
        lo, hi = n_now - footprint[1] - pad, n_now + footprint[0] + pad
        if any(g.n_lo <= lo and hi <= g.n_hi for g in self.perception.gaps):
            return math.inf
        cfg = self.settings.corridor
        surf = scan_surfaces(scan, pose, self.route, s_now, n_now, cfg)
        clear = band_clearance(surf, n_now, lo, hi, cfg)
        drift = self.telemetry.get("n_target", n_now) - n_now  # towards the lane, as last steered
        if clear > self.settings.stop_margin_m or not math.isfinite(drift):
            return clear
        psi = max(min(psi, MAX_DRIFT_HEADING_RAD), -MAX_DRIFT_HEADING_RAD)
        return max(clear, band_clearance(surf, n_now, lo, hi, cfg, math.tan(psi), drift))

    def room_ahead(self, s_now: float) -> float:
        """Metres the leader at route position ``s_now`` may still drive: to its stop
        point (``stop_margin_m`` before the first surface in its strip) or the
        mission's end, whichever is nearer (< 0 past the stop point)."""
        return min(self.clear_ahead_m - self.settings.stop_margin_m, self.route.total - s_now)

    def stop_cap(self) -> float:
        """The fastest the leader may drive and still stop ``stop_margin_m`` before
        the first surface in its strip, braking a little gentler than the
        command smoother allows (so the smoothed command follows the cap)."""
        room = self.clear_ahead_m - self.settings.stop_margin_m
        if not math.isfinite(room):
            return math.inf
        return self._braking_speed(room)

    def _braking_speed(self, room_m: float) -> float:
        """The fastest speed from which the leader stops within ``room_m``, braking at
        0.8 of the smoother's acceleration (so the smoothed command follows it)."""
        return math.sqrt(2.0 * 0.8 * self.settings.steering.accel_mps2 * max(room_m, 0.0))

    def end_cap(self, s_now: float) -> float:
        """The fastest the leader may drive and still stop at the mission's end
        (the route's last waypoint), braking as :meth:`stop_cap` does.  A fleet
        whose leaders drove on past the end followed whatever road it saw,
        off the mission's map; stopped there, its followers settle into their
        slots around the leader and the mission completes."""
        return self._braking_speed(self.route.total - s_now)

    def _steeper_turn(self, lateral_err: float, s_now: float) -> SteeringSettings | None:
        """Steering settings with a larger heading offset when the lateral move
        the lane asks for does not fit in the clear road ahead at the usual
        one (a sub-fleet heading for the channel of a wide block), or in what is
        left of the mission (:meth:`room_ahead`): the offset that covers the move
        before the stop point, with a third to spare, up to ``MAX_STEEP_HEADING_DEG``.
        None: the usual settings do.  A leader back from a channel 21 m over
        with 60 m to go stopped at the end 5 m off the route, where eq. 31
        held its fleet's spacing below nominal (sweep seed 1, world 0074)."""
        st = self.settings.steering
        room = self.room_ahead(s_now)
        if not math.isfinite(room) or abs(lateral_err) <= 4.0 * st.deadband_m:
            return None
        need = math.degrees(math.atan2(1.3 * abs(lateral_err), max(room, 1.0)))
        if need <= st.max_heading_offset_deg:
            return None
        psi = min(need, MAX_STEEP_HEADING_DEG)
        # and a lateral gain that asks for that heading (steer's atan2(k e, v), v <= cruise)
        gain = max(st.lateral_gain, math.tan(math.radians(psi)) * self.settings.cruise_speed_mps / abs(lateral_err))
        return dataclasses.replace(st, max_heading_offset_deg=psi, lateral_gain=gain)

    def lateral_keep(self, footprint: tuple[float, float], spacing: float) -> float:
        """d of l_0 = w + d and of the lateral equilibrium: the lateral spacing a
        boundary squeezes.  A formation one vehicle wide (a column) has none to
        give: a boundary matters only inside the library's margin, so a column
        with room to spare passes at speed (the paper's slowdown is for squeezing)."""
        if footprint[0] + footprint[1] <= self.geometry.vehicle_width_m + 1e-6:
            return self.width_margin_m
        return spacing

    def squeeze_keep(self, footprint: tuple[float, float], spacing: float, lane_width: float, squeezed: bool) -> float:
        """d of l_0 for the influence factors (the lateral equilibrium keeps
        :meth:`lateral_keep`).  A split sub-fleet that fits its channel with the
        library's margin each side has no spacing left to give either (the
        split was decided on that fit): a boundary slows it only inside the
        margin.  Held at d = spacing, a two-vehicle sub-fleet fitted to a 7.4 m
        channel crawled through it at v_min and ended 80 m behind the other,
        never to merge.  The same holds for the whole fleet once its spacing has
        no step left to give (``spacing_floor_m`` of :meth:`command`): a fleet
        narrowed to 3.6 m with a metre a side in a 5.5 m stretch crawled
        through it at v_min for 250 s (sweep seed 1, world 0013).  ``squeezed``:
        the formation is a split sub-fleet's or has no spacing left to give."""
        if squeezed and footprint[0] + footprint[1] + 2.0 * self.width_margin_m <= lane_width:
            return self.width_margin_m
        return self.lateral_keep(footprint, spacing)

    def command(self, pose: np.ndarray, speed: tuple[float, float], dt: float, footprint: tuple[float, float], spacing: float, gap_m: float,
                depth_m: float = 0.0, spacing_floor_m: float = 0.0, speed_cap_mps: float = math.inf) -> tuple[float, float]:
        """(v, w) along the route between the perceived lane's bounds, smoothed.
        ``depth_m``: how far behind the leader its (sub-)fleet's deepest slot is;
        it bounds how fast a slow leader turns (:meth:`spread_cap`).  ``spacing_floor_m``:
        the spacing at or below which its formation has no step of spacing left
        to give (:meth:`squeeze_keep`).  ``speed_cap_mps``: the most the
        decision-maker asks it to drive (a change to finish before its stop
        point), fed to the smoother, so a faster leader reaches it at the
        smoother's deceleration (from 2 m/s to 0.3 m/s in about 5.7 s, 4.8 m
        more than an instant cap), and the turn is bounded by the speed so
        reached.  Capped after the turn bound instead,
        a leader held to 0.3 m/s turned as if at 2 m/s, and its followers 20 m
        to each side, which would have had to reverse, stood and were left
        behind (sweep seed 1, 0034)."""
        v, w = self._steer(pose, footprint, spacing, gap_m, spacing_floor_m)
        v_stop = math.inf if self.baseline else self.stop_cap()
        v, w = self.smoother(min(v, speed_cap_mps), w, dt, float(speed[0]), float(speed[1]), v_stop)
        cap = self.spread_cap(footprint, depth_m, v)
        return v, min(max(w, -cap), cap)

    def spread_cap(self, footprint: tuple[float, float], depth_m: float, v: float) -> float:
        """The largest yaw rate of a slow leader whose followers stand l metres to
        its side or behind it: turning at w, a slot l metres out moves at l * w
        (one beside drives that much faster or slower than the leader, one
        behind is swung sideways), and no follower drives backwards or sideways.
        Below ``SPREAD_CAP_SPEED_MPS`` no slot is moved by the turn at more than
        the leader's speed plus ``SPREAD_TURN_SLACK_MPS``.  A leader stopped
        before a blockage kept turning towards its lane at 0.03 rad/s: its
        follower 11 m out drove forward at 0.33 m/s into the obstacle's face
        (sweep seed 1, world 0064); one turning at 0.1 rad/s swung the tail of
        its column, 10 m behind, into the wall 14 times (world 0127)."""
        spread = max(max(footprint) - 0.5 * self.geometry.vehicle_width_m, depth_m)
        if v >= SPREAD_CAP_SPEED_MPS or spread <= self.geometry.vehicle_width_m:
            return math.inf
        return (max(v, 0.0) + SPREAD_TURN_SLACK_MPS) / spread

    def _steer(self, pose: np.ndarray, footprint: tuple[float, float], spacing: float, gap_m: float, spacing_floor_m: float) -> tuple[float, float]:
        s = self.settings
        s_now, n_now, psi = self.route.heading_error(pose)
        v0 = s.cruise_speed_mps
        ahead = self.route.heading_at(s_now + v0 * s.steering.lookahead_s)
        turn = (ahead - self.route.heading_at(s_now) + math.pi) % (2 * math.pi) - math.pi
        route_w = turn / max(s.steering.lookahead_s, 1e-3)
        lane = self.perception.lane
        if lane is not None and self.scan_stamp_s - lane.stamp_s > LANE_STALE_S:
            lane = None  # no free gap seen for a while: a lane from before (an obstacle's first, partial view) leads astray
        if self.baseline or lane is None:
            # no perception (baseline, before the first scan, or no lane lately): hold the lateral position
            out = steer(n_now, psi, route_w, n_now - 1e3, n_now + 1e3, 1.0, 1.0, 1.0, v0, 0.0, s.influence, s.steering, self.tan_theta)
            self.telemetry = {"n": n_now}
            return min(out.v if self.baseline else min(out.v, self.stop_cap()), self.end_cap(s_now)), out.w
        w_l, w_r = footprint
        beta1 = 0.0
        road = self.perception.road
        clear = 2.0 * self.width_margin_m  # keep slowing until the fleet clears it with margin
        if road is not None and road.obstacle_valid and road.l_2 < w_l + clear and road.l_1 > -(w_r + clear):
            # eq. 38 while the obstacle is in this (sub-)fleet's path; once the
            # fleet is beside it, in its own channel, it no longer slows it
            beta1 = min(obstacle_forward_factor(road.S_1, road.theta_1, s.influence.K2), obstacle_forward_factor(road.S_2, road.theta_2, s.influence.K2))
        lo, hi = self._bounds(lane, n_now)
        squeezed = self.split or spacing <= spacing_floor_m + 1e-9
        keep, squeeze = self.lateral_keep(footprint, spacing), self.squeeze_keep(footprint, spacing, hi - lo, squeezed)
        # where the lane has room, the equilibrium keeps up to twice the margin off the
        # nearer bound: at the margin itself (the factors' d) the noise of the lane's bound
        # slows the fleet and puts the bound in its strip.  A column in a 9.1 m channel,
        # held 0.5 m off the obstacle beside it, crept through at 0.3 m/s stopping and
        # starting, 100 s for 34 m (sweep seed 1, 0074)
        keep = max(keep, min(2.0 * self.width_margin_m, 0.5 * (hi - lo - w_l - w_r)))
        # home where the lane allows: the route for the whole fleet, its place in the
        # formation for a split sub-fleet (past a wide block it would otherwise hold
        # a place tens of metres off, beyond the other sub-fleet's sight, and never merge)
        out = steer(n_now, psi, route_w, lo, hi, w_l, w_r, keep, v0, beta1, s.influence, s.steering, self.tan_theta, self.home_n, squeeze)
        steep = self._steeper_turn(out.n_target - n_now, s_now)
        if steep is not None:
            out = steer(n_now, psi, route_w, lo, hi, w_l, w_r, keep, v0, beta1, s.influence, steep, self.tan_theta, self.home_n, squeeze)
            # turning, a follower l metres to the side drives l * w faster or slower than its
            # leader: the steep turn keeps that within STEEP_TURN_SLACK_MPS
            w_fleet = STEEP_TURN_SLACK_MPS / max(w_l, w_r)
            out = dataclasses.replace(out, w=min(max(out.w, route_w - w_fleet), route_w + w_fleet))
        # split: close the along-road gap between the sub-fleets.  Behind its
        # place, the steering speed is scaled up (not added to), which keeps every
        # slow-down the factors ask for near a boundary or the obstacle, and
        # bounds the speed by v_0 + catch_up_mps.  Ahead of it (or held behind a
        # vehicle of another sub-fleet: DecisionBrain._headway_capped), the speed
        # is capped at v_0 + gain * gap, down to a stop: it waits for a stalled
        # partner instead of driving on without it (bounded at -catch_up_mps, one
        # ran 170 m past the mission's end).  Scaled there too, a sub-leader 3.4 m
        # behind the leader, told to match the leader's 1.1 m/s, was slowed twice
        # (0.4 m/s), and the leader's follower behind it drove into it (sweep seed 1, 0026)
        dv = min(max(s.catch_up_gain * gap_m, -v0), s.catch_up_mps)
        v = out.v * (v0 + dv) / v0 if dv >= 0.0 else min(out.v, v0 + dv)
        v = min(v, self.stop_cap(), self.end_cap(s_now))
        # narrow: a boundary within l_0 = w + d of the fleet with d its lateral keep, whether or
        # not it slows the fleet (squeeze_keep): where the metrics look for weaving
        l_l, l_r, l_keep = boundary_distances(n_now, lo, hi, w_l, w_r, keep)
        self.telemetry = {
            "narrow": 1.0 if (l_l < l_keep or l_r < l_keep) else 0.0,
            "alpha_l": out.alpha_l, "alpha_r": out.alpha_r, "beta": max(out.beta, BETA_REPORT_FLOOR), "spacing": spacing,
            "lane_width": lane.width, "n": n_now, "n_target": out.n_target, "gap": gap_m,
            "clear_ahead": self.clear_ahead_m if math.isfinite(self.clear_ahead_m) else math.nan,
        }
        channels = self.perception.channels(n_now, w_l, w_r)  # what the split is decided on
        self.telemetry.update({"W_1": channels[0].width if channels else math.nan, "W_2": channels[1].width if channels else math.nan})
        return v, out.w

    def factors_at(self, footprint: tuple[float, float], spacing: float, split: bool) -> tuple[float, float]:
        """alpha_l, alpha_r (eqs. 25-26) a fleet of ``footprint`` at ``spacing``
        would see where this pilot last steered: what a wider formation would
        feel before the decision layer widens to it.  ``split``: that formation
        is a split sub-fleet's (else the whole fleet's: a merge is judged as
        the merged fleet will feel the walls).  (0, 0) with no lane."""
        lane, n_now = self.perception.lane, self.telemetry.get("n", math.nan)
        if self.baseline or lane is None or "alpha_l" not in self.telemetry or not math.isfinite(n_now):
            return 0.0, 0.0
        lo, hi = self._bounds(lane, n_now)
        keep = self.squeeze_keep(footprint, spacing, hi - lo, True) if split else self.lateral_keep(footprint, spacing)
        l_l, l_r, l0 = boundary_distances(n_now, lo, hi, *footprint, keep)
        k1 = self.settings.influence.K1
        return influence.lateral_factor(l_l, l0, k1), influence.lateral_factor(l_r, l0, k1)

    def _bounds(self, lane: Lane, n_now: float) -> tuple[float, float]:
        """The lane bounds the factors and the lateral law see: the filtered lane,
        each bound widened to the newest scan's free gap around the leader when
        that gap still holds the filtered lane's centre.  The filter's estimate
        of a 4 m channel swung between 2.75 and 3.75 m (re-seeds on bin-sized
        jumps), which read as squeezing and held a column at v_min; the raw gap
        is never wider than what the scan shows free."""
        mid = 0.5 * (lane.n_lo + lane.n_hi)
        raw = next((g for g in self.perception.gaps if g.n_lo <= n_now <= g.n_hi and g.n_lo <= mid <= g.n_hi), None)
        if raw is None:
            return lane.n_lo, lane.n_hi
        return min(lane.n_lo, raw.n_lo), max(lane.n_hi, raw.n_hi)

    def report(self) -> SubFleetReport:
        lane, tel = self.perception.lane, self.telemetry
        nan = math.nan
        return SubFleetReport(
            lane.n_lo if lane else nan, lane.n_hi if lane else nan,
            self.perception.obstacle_ahead(self.settings.obstacle_trigger_m),
            tel.get("n", nan), tel.get("n_target", nan), tel.get("alpha_l", nan), tel.get("alpha_r", nan),
            tel.get("beta", nan), tel.get("W_1", nan), tel.get("W_2", nan),
        )


class RemotePerception:
    """The decision-maker's view of a sub-fleet leader's perception: its last report."""

    def __init__(self) -> None:
        self.lane: Lane | None = None
        self.road = None
        self.gaps: list = []
        self._obstacle = False

    def update(self, report: SubFleetReport, t: float) -> None:
        ok = math.isfinite(report.n_lo) and math.isfinite(report.n_hi) and report.n_lo < report.n_hi
        self.lane = Lane(report.n_lo, report.n_hi, t) if ok else None
        self._obstacle = bool(report.obstacle_ahead)

    def obstacle_ahead(self, within_m: float) -> bool:
        return self._obstacle  # judged by the pilot at the decision's own trigger distance


class RemotePilot:
    """A (sub-)fleet another vehicle pilots, seen through its reports."""

    def __init__(self) -> None:
        self.perception = RemotePerception()
        self.telemetry: dict[str, float] = {}

    def update(self, report: SubFleetReport, t: float) -> None:
        self.perception.update(report, t)
        lane = self.perception.lane
        self.telemetry = {
            "alpha_l": report.alpha_l, "alpha_r": report.alpha_r, "beta": report.beta, "n": report.n,
            "n_target": report.n_target, "lane_width": lane.width if lane else math.nan, "W_1": report.W_1, "W_2": report.W_2,
        }
