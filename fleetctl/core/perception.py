"""What one (sub-)leader knows of the road: the paper's filtered features plus
the free corridor it is driving in.

Two views of the same scan, each for what it is good at:

* :class:`~fleetctl.core.estimation.RoadEstimator` (filterpy, NIS gating) gives
  the paper's quantities: S_l, S_r and their projections, the obstacle ends
  S_1, theta_1, S_2, theta_2 (eqs. 25-28, 33-34).  The pilots use it to slow
  for an obstacle in their path (eq. 38) and to tell whether one is still
  ahead (the merge waits until none is).
* :func:`~fleetctl.core.corridor.free_gaps` gives the free width over the whole
  look-ahead in the route frame, which is what "does the formation fit",
  "where in the road should the fleet be" and the channels W_1, W_2 beside an
  obstacle (eqs. 35-36, :meth:`LeaderPerception.channels`) need.  The bounds of the gap the
  fleet drives in are Kalman-filtered (constant position, NIS-gated, re-seeded
  when the scene really changes, e.g. an obstacle comes into the window); the
  paper's features above go through filterpy.

The filter runs on the absolute route-frame bounds, which are constant on a
straight wall whatever the leader does, so the leader's own weaving cannot
leak into the estimate.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from fleetctl.core.corridor import GRAZING_TAN, CorridorSettings, Gap, gaps_of_surfaces, scan_surfaces
from fleetctl.core.estimation import EstimatorSettings, RoadEstimate, RoadEstimator
from fleetctl.core.frenet import Route
from fleetctl.core.interfaces import RangeScan

GATE_CHI2_2DOF = 13.8  # 99.9 % of a chi-square with 2 degrees of freedom
# Random-walk intensity of a lane bound as the look-ahead window slides along
# the road.  Small, so sensor noise is smoothed; a real change larger than the
# gate (a taper, an obstacle entering the window) re-seeds the filter within
# two scans instead of being tracked slowly.
LANE_DRIFT_M2_PER_S = 0.02
# consecutive scans a blockage must be seen in before its channels are reported
CHANNEL_CONFIRM_SCANS = 5


@dataclass(frozen=True)
class Lane:
    """The filtered free gap a (sub-)fleet drives in, route frame."""

    n_lo: float
    n_hi: float
    stamp_s: float

    @property
    def width(self) -> float:
        return self.n_hi - self.n_lo


class LeaderPerception:
    def __init__(self, route: Route, corridor: CorridorSettings, estimator: EstimatorSettings, sigma_m: float = 0.15):
        self.route = route
        self.cfg = corridor
        self.estimator = RoadEstimator(estimator)
        self.sigma = sigma_m
        self.x = [0.0, 0.0]  # filtered (n_lo, n_hi), route frame
        self.p = [0.0, 0.0]  # their variances
        self.seeded = False
        self.t_last = -math.inf
        self.gated_in_row = 0
        self.counters = {"scans": 0, "lane_gated": 0, "lane_reseeded": 0, "no_gap": 0}
        self.road: RoadEstimate | None = None
        self.gaps: list[Gap] = []
        self.lane: Lane | None = None
        self._blocked_scans = (-2, -2)  # first and last scan in which channels() found the footprint blocked
        self.blockage_pending = False  # channels() found a blockage in this scan that is not confirmed yet
        self._side: str | None = None  # the channel side of the last scan's lane (a split sub-fleet's)
        self._chosen: Gap | None = None  # the free gap the last scan's lane was measured on
        self._end_window: CorridorSettings | None = None  # the look-ahead cut at the mission's end (_ahead_window)

    def update(self, scan: RangeScan, pose: np.ndarray, n_pref: float, side: str | None, min_width: float, fit_width: float = 0.0,
               bare_width: float = 0.0) -> None:
        """Digest one scan. ``n_pref``: where in the road the fleet wants to be
        (route frame); ``side``: "left"/"right" to take the outermost channel on
        that side (a sub-fleet passing an obstacle, :func:`choose_gap` with
        ``fit_width`` and ``bare_width``), else the gap nearest n_pref."""
        self.counters["scans"] += 1
        self.blockage_pending = False
        self.road = self.estimator.update(scan)
        s, n, _ = self.route.project_point(float(pose[0]), float(pose[1]))
        offsets = nearest_ray_offsets(scan, self.estimator.s.nearest_ray_fraction)
        surf = scan_surfaces(scan, pose, self.route, s, n, self.cfg, offsets)
        ahead = gaps_of_surfaces(surf, n, (self._ahead_window(s),))[0]
        self.gaps = [g for g in ahead if g.width >= min_width]
        gap = self._own_channel() if side is not None and side == self._side else None
        if gap is None:
            gap = choose_gap(self.gaps, n_pref, side, fit_width, bare_width)
        self._side, self._chosen = side, gap
        if gap is None:
            self.counters["no_gap"] += 1
            return
        self._filter(scan.stamp_s, (gap.n_lo, gap.n_hi))

    def _ahead_window(self, s: float) -> CorridorSettings:
        """The look-ahead window, ending ``near_ahead_m`` past the mission's end:
        the fleet stops there, and the road beyond is not its road.  Taken past
        the end, the route's last segment runs on straight while the road
        curved away: its inner edge read as a narrowing, and a fleet stopped at
        the end held its spacing below nominal for it (sweep seed 1, world 0024)."""
        cfg = self.cfg
        left = self.route.total - s + (cfg.near_ahead_m or 0.0)
        if left >= cfg.lookahead_m:
            return cfg
        left = max(round(left, 1), cfg.near_ahead_m or 0.1)  # to the decimetre: a window kept while it does not change
        if self._end_window is None or self._end_window.lookahead_m != left:
            self._end_window = dataclasses.replace(cfg, lookahead_m=left)
        return self._end_window

    def _own_channel(self) -> Gap | None:
        """While split: the gap that overlaps the last scan's gap most.  A sub-fleet
        keeps the channel it took (the split was decided on each channel fitting
        its sub-fleet); re-chosen every scan, a channel read narrow for a scan or
        two (a thin wall's end seen obliquely) sent a sub-fleet over the obstacle
        into the other channel, where the merge then put its followers into the
        wall.  The raw gap, not the filtered lane: the filter gates the jump from
        the whole fleet's lane to a channel for a scan or two."""
        lane = self._chosen
        if lane is None:
            return None
        overlap = [(min(g.n_hi, lane.n_hi) - max(g.n_lo, lane.n_lo), g) for g in self.gaps]
        best = max(overlap, key=lambda og: og[0], default=None)
        return best[1] if best is not None and best[0] > 0.0 else None

    def _filter(self, t: float, z: np.ndarray) -> None:
        """Constant-position Kalman filter of the two bounds (independent, H = I).

        Written out per bound rather than through filterpy: with diagonal
        matrices it is three lines of arithmetic, and filterpy's general
        update cost ~50 us of the leader's 300 us cycle."""
        r2 = self.sigma**2
        if not self.seeded:
            self.x = [float(z[0]), float(z[1])]
            self.p = [r2, r2]
            self.seeded = True
        else:
            q = LANE_DRIFT_M2_PER_S * max(t - self.t_last, 0.0) + 1e-6
            p = [self.p[0] + q, self.p[1] + q]
            y = [float(z[0]) - self.x[0], float(z[1]) - self.x[1]]
            nis = y[0] * y[0] / (p[0] + r2) + y[1] * y[1] / (p[1] + r2)
            if nis > GATE_CHI2_2DOF:
                self.counters["lane_gated"] += 1
                self.gated_in_row += 1
                self.p = p
                if self.gated_in_row >= 2:  # two scans agree: the scene changed, not noise
                    self.counters["lane_reseeded"] += 1
                    self.x, self.p = [float(z[0]), float(z[1])], [r2, r2]
                    self.gated_in_row = 0
            else:
                self.gated_in_row = 0
                k = [p[0] / (p[0] + r2), p[1] / (p[1] + r2)]
                self.x = [self.x[0] + k[0] * y[0], self.x[1] + k[1] * y[1]]
                self.p = [(1.0 - k[0]) * p[0], (1.0 - k[1]) * p[1]]
        self.t_last = t
        self.lane = Lane(self.x[0], self.x[1], t)

    def channels(self, n: float, w_l: float, w_r: float) -> tuple[Gap, Gap] | None:
        """(left, right): the channels W_1, W_2 of eqs. 35-36 beside whatever blocks a
        footprint at lateral ``n`` (half-widths ``w_l``, ``w_r``, route frame), i.e. the
        free gaps either side of the occupied stretch nearest it; None while the
        footprint fits a gap of its own (nothing in the way: scaling handles the rest)
        and while a blockage is being confirmed (``blockage_pending``)."""
        lo, hi = n - w_r, n + w_l
        if len(self.gaps) < 2 or any(q.n_lo <= lo and hi <= q.n_hi for q in self.gaps):
            return None
        pairs = [(a, b) for a, b in zip(self.gaps[:-1], self.gaps[1:]) if a.n_hi < hi and b.n_lo > lo]
        if not pairs:
            return None
        # A face entering the look-ahead is cut by the window's edge for its first
        # scans (Table 3's obstacle at first sight read 24.9 / 17.3 m for 18 / 15 m):
        # channels count once the blockage has been seen in consecutive scans.
        k = self.counters["scans"]
        first, last = self._blocked_scans
        self._blocked_scans = (first if k - last <= 1 else k, k)
        self.blockage_pending = k - self._blocked_scans[0] + 1 < CHANNEL_CONFIRM_SCANS
        if self.blockage_pending:
            return None
        right, left = min(pairs, key=lambda ab: abs(0.5 * (ab[0].n_hi + ab[1].n_lo) - n))
        return left, right

    def obstacle_ahead(self, within_m: float) -> bool:
        r = self.road
        if r is None or not r.obstacle_valid:
            return False
        near = min(r.S_1 * math.cos(r.theta_1), r.S_2 * math.cos(r.theta_2))
        return 0.0 < near <= within_m


def choose_gap(gaps: list[Gap], n_pref: float, side: str | None, fit_width: float = 0.0, bare_width: float = 0.0) -> Gap | None:
    """The lane: for a sub-fleet passing on ``side``, the outermost gap on that
    side that the sub-fleet fits in (slivers of free space are not channels);
    otherwise the gap at, or nearest to, ``n_pref``.

    ``fit_width`` is what the sub-fleet's target formation needs.  A sub-fleet's
    own channel is on its side of its place ``n_pref``: a gap wholly on the
    other side is the other sub-fleet's channel, whatever it fits, so when no
    gap on its side fits (a channel read narrow) it keeps the outermost one
    there and its spacing follows that channel.  Taking "any gap it fits"
    instead sent a sub-fleet across to the other, wider channel and into the
    obstacle's face.

    A gap whose middle lies on the sub-fleet's side of its place, and that
    holds its formation without the margins (``bare_width``), is its channel
    before any gap that reaches across its place: a column split just beside
    the right channel's edge (n = -5.7, the edge at -4.7) had both channels
    on the left sub-fleet's side; its own, 9.2 m wide for the 9.0 m it
    needed, read 8.9 m, and it took the right one with the other sub-fleet
    (sweep seed 1, 0026: three of its four contacts)."""
    if not gaps:
        return None
    if side in ("left", "right"):
        left = side == "left"
        own = [g for g in gaps if (g.n_hi >= n_pref if left else g.n_lo <= n_pref)] if math.isfinite(n_pref) else []
        pool = own or gaps
        beside = [g for g in own if (g.centre >= n_pref if left else g.centre <= n_pref)]
        fits = ([g for g in beside if g.width >= fit_width] or [g for g in beside if g.width >= bare_width > 0.0]
                or [g for g in pool if g.width >= fit_width] or own or [max(gaps, key=lambda g: g.width)])
        return max(fits, key=lambda g: g.n_hi) if left else min(fits, key=lambda g: g.n_lo)
    inside = [g for g in gaps if g.n_lo <= n_pref <= g.n_hi]
    if inside:
        return inside[0]
    return min(gaps, key=lambda g: min(abs(g.n_lo - n_pref), abs(g.n_hi - n_pref)))


def nearest_ray_offsets(scan: RangeScan, fraction: float) -> np.ndarray:
    """Per sector, the bearing (rad, relative to the sector's centre) of the ray that
    gave its nearest return, as far as the scan tells.

    A sector reports the nearest thing it sees.  On a surface seen at grazing
    incidence (a road edge ahead: the range falls steeply towards one
    neighbour, by more than GRAZING_TAN r * increment) that is the ray at the
    sector's edge on the side of the nearer neighbour (a straight surface's
    range falls monotonically towards the foot of the perpendicular); placing
    the return at the centre instead read a road 12 m wide as 10 m.  Elsewhere
    (a face seen square-on, its ends, an isolated return) the nearest ray can be
    anywhere in the sector and the centre stays the estimate: shifting an
    obstacle's end towards the face would widen the channel beside it.  ``fraction`` is
    that edge ray's offset as a fraction of the half-increment: 1 - 1/m for a
    sensor casting m rays per sector evenly (the SITL's 3: 2/3), close to 1
    for a dense one (2/3 then errs on the narrow side).

    A sector whose *both* neighbours are steeply nearer looks down a passage
    (a channel seen along its axis): its nearest ray met one wall or the other
    far down it, or a back face too narrow for two sectors, and the scan does
    not say which.  Its offset is NaN: the return is placed nowhere
    (:func:`fleetctl.core.corridor.scan_surfaces` leaves it out).  Placed at
    the nearer neighbour's edge it was a phantom point 27 m ahead in the middle
    of a 3.1 m channel, which read the channel as 1.3-1.5 m and the fleet as
    blocked; at the edge steeper to the road at the leader it was one 35 m
    down a 3.6 m channel beyond a kink of the road (sweep seed 1, worlds 0039,
    0126).  A face that closes the passage is seen by more sectors as the
    fleet comes nearer, long before its stop point."""
    r = np.asarray(scan.ranges_m, dtype=float)
    n = len(r)
    out = np.zeros(n)
    if n < 3 or fraction <= 0.0:
        return out
    full = scan.increment_rad * n >= 2.0 * math.pi - 1e-9
    # ~70 sectors: the cost is the number of numpy calls, so each comparison is made once
    # and the neighbours are shifted copies (np.roll costs several calls of its own)
    with np.errstate(invalid="ignore"):
        ok = (r >= scan.min_range_m) & (r <= scan.max_range_m)
        if not (math.isfinite(scan.min_range_m) and math.isfinite(scan.max_range_m)):
            ok &= np.isfinite(r)  # finite bounds already fail NaN and +/-inf
        rr = np.where(ok, r, np.inf)  # no return: never the nearer neighbour
        prev = np.empty(n)
        nxt = np.empty(n)
        prev[1:] = rr[:-1]
        nxt[:-1] = rr[1:]
        if full:
            prev[0], nxt[-1] = rr[-1], rr[0]
        else:
            prev[0] = nxt[-1] = np.inf
        steep = GRAZING_TAN * rr * scan.increment_rad  # a range step above this: incidence above atan(GRAZING_TAN)
        steep_next = ok & (rr - nxt > steep)
        steep_prev = ok & (rr - prev > steep)
        up = steep_next & (nxt < prev)  # nearer towards higher bearings
        down = steep_prev & (prev < nxt)
    half = 0.5 * scan.increment_rad * fraction
    out[up] = half
    out[down] = -half
    out[steep_next & steep_prev] = math.nan
    return out
