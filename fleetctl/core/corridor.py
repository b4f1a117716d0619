"""Free corridors ahead of a leader, in the mission route's Frenet frame.

The paper's l = S sin(theta) reads the boundary along one ray per side.  One
ray answers "how far is the wall over there", not "how wide is the road over
the next 35 m", and it swings with the leader's heading.  The decision layer
needs the latter, so this module turns a whole scan into free lateral gaps:

1. returns become world points and then (s, n) in the route frame;
2. neighbouring returns at nearly the same range are one surface facing the
   scanner (an obstacle's face) and are joined into a segment, so the face is
   solid between the sparse 5-degree sectors.  Returns along a wall seen at
   grazing incidence differ a lot in range and are not joined, and need not
   be: they all lie at the wall's n.  A range step (an obstacle's corner
   against the wall behind it) never joins, or the channel would vanish;
3. every segment that lies within ``[-behind, lookahead]`` of the leader
   along the route marks the lateral bins it covers as occupied;
4. the nearest surfaces beside the leader (within ``[-behind, near_ahead]``)
   bound the road: everything beyond them is unobservable and counts as
   occupied, so the empty land behind a road edge is never taken for a gap;
5. runs of free bins are gaps, each with its lateral bounds (n_lo, n_hi).
   Bins beyond the sensor's reach count as free up to ``max_lateral_m``: an
   open side is "no wall seen", bounded, never infinite.

A road narrowing ahead is one gap that is narrower than here; an obstacle is
a pair of gaps, the channels W_1 (left) and W_2 (right) of eqs. 35-36.
Pure: numpy only, no state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleetctl.core.frenet import Route
from fleetctl.core.interfaces import RangeScan
from fleetctl.settings import field


# tan of the incidence above which a surface counts as seen at grazing incidence:
# road edges up to ~63 deg off the heading, obstacle faces seen within ~27 deg of square-on not
GRAZING_TAN = 0.5


@dataclass(frozen=True)
class CorridorSettings:
    """Lengths left out are derived from the fleet's size (vehicle width, base spacing, sensor range)."""

    lookahead_m: float | None = field(None, gt=0.0, le=200.0, doc="how far ahead along the route the free width is taken; absent: 0.75 sensor ranges (45 m for a 60 m scanner)")
    behind_m: float | None = field(None, ge=0.0, le=100.0, doc="how far behind the leader points still count (the fleet's flanks and rear); absent: 1.6 base spacings (8 m at 5 m)")
    bin_m: float | None = field(None, gt=0.0, le=5.0, doc="lateral resolution (a gap loses up to one bin a side); absent: a sixteenth of the vehicle width (0.125 m for 2 m vehicles)")
    max_lateral_m: float | None = field(None, gt=0.0, le=500.0, doc="half-width of the lateral window; beyond it is 'open'; absent: 0.75 sensor ranges (45 m)")
    join_range_ratio: float = field(0.15, ge=0.0, le=1.0, doc="neighbours whose ranges differ by less than this fraction (plus join_min_m) are one surface")
    join_min_m: float | None = field(None, ge=0.0, le=10.0, doc="constant part of the join range difference; absent: a quarter of the vehicle width (0.5 m)")
    max_missing_sectors: int = field(0, ge=0, le=20, doc="empty sectors a surface may bridge (0: a face is only joined across neighbouring sectors; two returns with nothing between them are more likely two walls than one face)")
    min_gap_m: float | None = field(None, ge=0.0, le=20.0, doc="free runs narrower than this are holes between sparse returns, not passages; absent: half the vehicle width (1 m)")
    edge_shift_sectors: float = field(1.0 / 3.0, ge=0.0, le=0.5, doc="a sector reports its nearest return; along a wall that is the ray at the sector's edge nearer the beam's perpendicular, so each return is placed this fraction of a sector towards that edge (1/3: the outer rays of a 3-ray sector). Placed at the sector centre, far wall returns sat up to r * sector / 2 inside the road: a 4 m channel read 3.5 m and its filtered lane as little as 2.75 m")
    near_ahead_m: float | None = field(None, ge=0.0, le=50.0, doc="surfaces up to this far ahead, beside the leader, bound the road; absent: 1.25 vehicle widths (2.5 m for 2 m vehicles), less than stop_margin_m, so a fleet stopped before a face still sees the channels beside it")


@dataclass(frozen=True)
class Gap:
    n_lo: float  # right bound (route frame, n positive to the left)
    n_hi: float  # left bound
    open_lo: bool  # the bound is the window edge, not a seen surface
    open_hi: bool

    @property
    def width(self) -> float:
        return self.n_hi - self.n_lo

    @property
    def centre(self) -> float:
        return 0.5 * (self.n_lo + self.n_hi)


def scan_points(scan: RangeScan, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points of the valid returns, and their sector indices."""
    r = np.asarray(scan.ranges_m, dtype=float)
    ok = np.isfinite(r) & (r >= scan.min_range_m) & (r <= scan.max_range_m)
    idx = np.flatnonzero(ok)
    bearing = scan.first_bearing_rad + scan.increment_rad * idx + pose[2]
    pts = np.column_stack([pose[0] + r[idx] * np.cos(bearing), pose[1] + r[idx] * np.sin(bearing)])
    return pts, idx


def free_gaps(
    scan: RangeScan, pose: np.ndarray, route: Route, s_leader: float, n_leader: float, cfg: CorridorSettings,
    bearing_offsets: np.ndarray | None = None,
) -> list[Gap]:
    """Free lateral gaps over the look-ahead window, sorted right to left.

    ``bearing_offsets`` (per sector, rad) place each return where in its sector
    its nearest ray lies (:func:`fleetctl.core.perception.nearest_ray_offsets`);
    None: wall returns at their sector's steeper edge (:func:`scan_surfaces`)."""
    return gaps_of_surfaces(scan_surfaces(scan, pose, route, s_leader, n_leader, cfg, bearing_offsets), n_leader, (cfg,))[0]


def gaps_of_surfaces(surf, n_leader: float, windows: tuple[CorridorSettings, ...]) -> list[list[Gap]]:
    """:func:`free_gaps` of each window in ``windows`` from the scan's surfaces
    (:func:`scan_surfaces`).  The surfaces depend on the scan and the join
    settings only; the windows may differ in their lengths (``lookahead_m``,
    ``behind_m``, ``near_ahead_m``, ``min_gap_m``) but share one lateral grid
    (``max_lateral_m``, ``bin_m``), so all of them are one (windows, surfaces)
    array computation: the cost is the number of numpy calls, not their size."""
    half, step = windows[0].max_lateral_m, windows[0].bin_m
    if any(w.max_lateral_m != half or w.bin_m != step for w in windows):
        raise ValueError("windows of one gaps_of_surfaces call share max_lateral_m and bin_m")
    nbins = int(math.ceil(2.0 * half / step))
    if surf is None:
        return [[Gap(-half + n_leader, -half + nbins * step + n_leader, open_lo=True, open_hi=True)] for _ in windows]
    s0, n0, s1, n1 = surf
    k = len(windows)
    behind = np.array([[-w.behind_m] for w in windows])  # (k, 1): one row per window
    # single points, and joined segments clipped to each window along s
    seg_lo_n, seg_hi_n, valid = _clip_segments(s0, s1, n0, n1, behind, np.array([[w.lookahead_m] for w in windows]))
    mark = valid & (seg_hi_n >= -half) & (seg_lo_n <= half)
    row = mark.nonzero()[0]  # window of each marked segment (row-major: each window's in segment order)
    extent = np.stack((seg_lo_n, seg_hi_n))[:, mark]  # (2, marked): both ends binned in one pass
    seg_lo, seg_hi = extent
    lo, hi = np.minimum(np.maximum(np.floor((extent + half) / step), 0), nbins).astype(np.intp)
    # bins of window r are r * (nbins + 1) + bin, so one bincount serves every window
    base = row * (nbins + 1)
    lo_key, hi_key = base + lo, base + hi
    size = k * (nbins + 1)
    occupied = (np.bincount(lo_key, minlength=size) - np.bincount(base + np.minimum(hi + 1, nbins), minlength=size)).reshape(k, nbins + 1)
    beside = (s0 >= behind) & (s0 <= np.array([[w.near_ahead_m] for w in windows]))
    lefts = np.where(beside & (n0 > 0.0), n0, np.inf).min(axis=1).tolist()
    rights = np.where(beside & (n0 < 0.0), n0, -np.inf).max(axis=1).tolist()
    left_bins, right_bins = [], []
    for r in range(k):
        left, right = lefts[r], rights[r]
        kl = kr = None
        if left != math.inf:
            kl = min(max(math.floor((left + half) / step), 0), nbins)
            occupied[r, kl] += 1
            occupied[r, nbins] -= 1
        if right != -math.inf:
            kr = min(max(math.floor((right + half) / step), 0), nbins)
            occupied[r, 0] += 1
            occupied[r, kr + 1 if kr < nbins else nbins] -= 1
        left_bins.append(kl)
        right_bins.append(kr)
    # Free runs start where free goes 0 -> 1 and end where it goes 1 -> 0.  Every
    # +1 of a row has its -1 in the same row, so each row sums to 0 and one flat
    # cumsum is each row's own (and cheaper than cumsum along an axis); likewise
    # the rows of ``free``, padded with an occupied bin either side, are scanned
    # for edges as one flat array (no edge across the padding between rows).
    wide = nbins + 2
    free = np.zeros((k, wide), dtype=bool)
    free[:, 1:-1] = (np.cumsum(occupied.ravel()) <= 0).reshape(k, nbins + 1)[:, :nbins]
    flat_free = free.ravel()
    edges: list[list[int]] = [[] for _ in windows]
    for j in (flat_free[1:] != flat_free[:-1]).nonzero()[0].tolist():
        edges[j // wide].append(j % wide)
    out = []
    for r, w in enumerate(windows):
        runs = [(-half + a * step + n_leader, -half + b * step + n_leader, a == 0, b == nbins) for a, b in zip(edges[r][0::2], edges[r][1::2])]
        # a bound is the surface itself, not the edge of its bin: the bins only say which
        # surfaces are adjacent to the free run (up to bin_m per side otherwise: 12 m read as 11.5 m)
        gaps = _exact_bounds(runs, seg_lo, seg_hi, lo_key, hi_key, r * (nbins + 1), lefts[r], rights[r], left_bins[r], right_bins[r], half, step, n_leader)
        out.append([g for g in gaps if g.width >= w.min_gap_m])
    return out


def band_clearance(surf, n_leader: float, band_lo: float, band_hi: float, cfg: CorridorSettings,
                   drift_tan: float = 0.0, drift_m: float = 0.0) -> float:
    """Metres along the route from the leader to the nearest surface of ``surf``
    (:func:`scan_surfaces` of a scan, without bearing offsets) inside the
    lateral band [band_lo, band_hi] (route frame) ahead of it, within the
    look-ahead; inf if there is none.

    The band is the strip a (sub-)fleet sweeps if it drives straight on: the
    first surface in it is where it would touch.  Joined faces count along
    their whole length, so a face seen through sparse sectors has no holes a
    narrow band slips through.  ``drift_tan``, ``drift_m``: the band moves
    sideways ``|drift_tan|`` metres per metre ahead, up to ``drift_m`` (signed,
    route frame), the path of a leader heading for a lane ``drift_m`` over; no
    drift when the heading points away from it.  Each segment end is shifted
    by the drift where it lies, so a segment is judged on its end points'
    shift: returns a sector apart, a few tenths of a metre at the ranges that
    matter.  Several bands on one scan share its surfaces."""
    if surf is None:
        return math.inf
    s0, n0, s1, n1 = surf
    if drift_m != 0.0 and drift_tan * drift_m > 0.0:
        # the band drifts with the leader towards its lane: |drift_tan| metres sideways per metre
        # ahead, up to drift_m (a point's lateral place relative to where the band is there)
        reach, side = abs(drift_m), math.copysign(1.0, drift_m)
        n0 = n0 - side * np.minimum(np.maximum(s0, 0.0) * abs(drift_tan), reach)
        n1 = n1 - side * np.minimum(np.maximum(s1, 0.0) * abs(drift_tan), reach)
    lo, hi = band_lo - n_leader, band_hi - n_leader
    # the part of each segment (a point is a segment of length 0) inside the band, by linear interpolation in n
    dn = n1 - n0
    flat = np.abs(dn) < 1e-12
    dsafe = np.where(flat, 1.0, dn)
    ta = np.where(flat, 0.0, (lo - n0) / dsafe)
    tb = np.where(flat, 1.0, (hi - n0) / dsafe)
    t0 = np.maximum(np.minimum(ta, tb), 0.0)
    t1 = np.minimum(np.maximum(ta, tb), 1.0)
    inside = np.where(flat, (n0 >= lo) & (n0 <= hi), t1 >= t0)
    sa = s0 + t0 * (s1 - s0)
    sb = s0 + t1 * (s1 - s0)
    near = np.minimum(sa, sb)
    far = np.maximum(sa, sb)
    # ahead of the leader (a surface it is already beside or past does not block it) and within the window
    ahead = inside & (far > 0.0) & (near <= cfg.lookahead_m)
    if not ahead.any():
        return math.inf
    return float(np.maximum(near[ahead], 0.0).min())


def scan_surfaces(scan: RangeScan, pose: np.ndarray, route: Route, s_leader: float, n_leader: float, cfg: CorridorSettings,
                  bearing_offsets: np.ndarray | None = None):
    """The scan's surfaces relative to the leader in the route frame: segments
    (s0, n0) -> (s1, n1), a single return being a segment of length 0; None
    without any valid return.  With ``bearing_offsets`` every return is placed
    at its sector's nearest ray (a NaN offset leaves the return out); without,
    wall returns at the sector's steeper edge."""
    # ~70 points: the cost is the number of numpy calls, not their size, so
    # every step below is a handful of whole-array operations
    r = np.asarray(scan.ranges_m, dtype=float)
    n_sect = len(r)
    # NaN fails both comparisons and inf the second: no isfinite needed
    valid = (r >= scan.min_range_m) & (r <= scan.max_range_m)
    # NaN offset: a return down a passage, on one wall or the other
    idx = np.flatnonzero(valid if bearing_offsets is None else valid & np.isfinite(bearing_offsets))
    m = len(idx)
    if m == 0:
        return None
    px0, py0 = float(pose[0]), float(pose[1])
    ri = r[idx]
    bearing = scan.first_bearing_rad + scan.increment_rad * idx + pose[2]
    if bearing_offsets is not None:  # where in its sector each nearest return lies
        bearing = bearing + bearing_offsets[idx]
    pts = np.empty((m, 2))
    px = pts[:, 0]
    py = pts[:, 1]
    np.multiply(ri, np.cos(bearing), out=px)
    px += px0
    np.multiply(ri, np.sin(bearing), out=py)
    py += py0
    s, n, seg = route.project(pts)
    s0 = s - s_leader
    n0 = n - n_leader
    # each return paired with the next one (around the circle for a full scan:
    # the last point pairs with the first)
    full = scan.increment_rad * n_sect >= 2.0 * math.pi - 1e-9
    if full:
        nxt = np.empty(m, dtype=np.intp)
        nxt[:-1] = np.arange(1, m)
        nxt[-1] = 0
    else:
        nxt = np.minimum(np.arange(1, m + 1), m - 1)
    gaps = (idx[nxt] - idx) % n_sect
    rng = ri  # distance from the scanner to each point is its range
    rng_n = rng[nxt]
    near = np.minimum(rng, rng_n)
    # A face seen by the scanner has neighbouring returns about r * dphi apart.
    # Without this bound two grazing returns from *opposite* walls far ahead, at
    # similar ranges a sector or two apart, were joined into a fake face across
    # the road.
    chord = np.hypot(px[nxt] - px, py[nxt] - py)
    # Two neighbouring returns whose outer neighbours are both steeply nearer
    # look down a passage: the far ends of its two walls as likely as a face
    # across it.  They are joined only as close as a face seen square-on puts
    # returns (r * dphi), without the slack an oblique face needs: with it, a
    # 3.6 m channel read as closed 25 m ahead, all the way along it (the fake
    # face moves on with the fleet), and a fleet that fits it stopped blocked
    # (sweep seed 1, world 0126).  A real face there is joined once the fleet
    # is near enough for three sectors to see it.
    slack = np.full(m, 1.5)
    outer = np.where(valid, r, np.inf)
    steep = GRAZING_TAN * scan.increment_rad
    before, after = outer[(idx - 1) % n_sect], outer[(idx[nxt] + 1) % n_sect]
    passage = (gaps == 1) & (before < rng * (1.0 - steep)) & (after < rng_n * (1.0 - steep))
    if not full:
        passage &= (idx > 0) & (idx[nxt] < n_sect - 1)
    slack[passage] = 1.0
    join = (
        (gaps >= 1)
        & (gaps <= cfg.max_missing_sectors + 1)
        & (np.abs(rng_n - rng) <= near * cfg.join_range_ratio + cfg.join_min_m)
        & (chord <= near * (scan.increment_rad * slack) * gaps + cfg.join_min_m)
    )
    if not full:
        join[-1] = False
    if bearing_offsets is None:  # (with offsets every return is at its nearest ray already)
        # Each wall return moved towards its sector's edge where the beam is
        # steeper to the road (sign of sin 2(beam - road heading there)): where
        # the nearest ray of a sector meets a wall along the road.  Walls
        # (surfaces along the road: returns joined to neither neighbour, or
        # joined along s) take the shifted position; a face across the road (an
        # obstacle seen head-on) keeps where its sectors put it, corners included.
        steep = np.sign(np.sin(2.0 * (bearing - route.heading[seg])))
        shifted = bearing + steep * (cfg.edge_shift_sectors * scan.increment_rad)
        s_w, n_w, _ = route.project(np.column_stack([ri * np.cos(shifted) + px0, ri * np.sin(shifted) + py0]))
        along = join & (np.abs(s0[nxt] - s0) > np.abs(n0[nxt] - n0))
        wall = ~join | along
        into = np.zeros(m, dtype=bool)  # joined from the previous return
        into[nxt[join]] = True
        wall &= ~into | (np.bincount(nxt[along], minlength=m) > 0)
        s0 = np.where(wall, s_w - s_leader, s0)
        n0 = np.where(wall, n_w - n_leader, n0)
    s1 = np.where(join, s0[nxt], s0)
    n1 = np.where(join, n0[nxt], n0)
    return s0, n0, s1, n1


def _exact_bounds(runs, seg_lo, seg_hi, lo_key, hi_key, base, left, right, left_bin, right_bin, half, step, n_leader) -> list[Gap]:
    """Each run's bounds moved from its bin edges to the nearest surface in the
    adjacent bin (bins keyed ``base + bin``, see :func:`gaps_of_surfaces`)."""
    out = []
    for g_lo, g_hi, open_lo, open_hi in runs:
        a = int(round((g_lo - n_leader + half) / step))  # first free bin
        b = int(round((g_hi - n_leader + half) / step))  # first occupied bin after the run
        n_lo, n_hi = g_lo, g_hi
        if not open_lo:
            below = seg_hi[hi_key == base + a - 1].tolist()
            if right_bin == a - 1:
                below.append(right)
            if below:
                n_lo = max(min(max(below) + n_leader, g_lo), g_lo - step)
        if not open_hi:
            above = seg_lo[lo_key == base + b].tolist()
            if left_bin == b:
                above.append(left)
            if above:
                n_hi = min(max(min(above) + n_leader, g_hi), g_hi + step)
        out.append(Gap(n_lo, n_hi, open_lo, open_hi))
    return out


def _clip_segments(sa, sb, na, nb, s_min, s_max):
    """Lateral extent (n_lo, n_hi) of the part of each segment with s in [s_min, s_max], and
    whether there is such a part (the extent is meaningless where not).  ``s_min``, ``s_max``
    may be (k, 1) columns: then every output is (k, segments), row r for window r."""
    ds = sb - sa
    flat = ds == 0.0
    pos = ds > 0.0
    dsafe = np.where(flat, 1.0, ds)  # flat segments take t in [0, 1] below, no division by zero
    t0 = np.where(flat, 0.0, np.maximum((np.where(pos, s_min, s_max) - sa) / dsafe, 0.0))
    t1 = np.where(flat, 1.0, np.minimum((np.where(pos, s_max, s_min) - sa) / dsafe, 1.0))
    valid = np.where(flat, (sa >= s_min) & (sa <= s_max), t1 >= t0)
    dn = nb - na
    pa = na + t0 * dn
    pb = na + t1 * dn
    return np.minimum(pa, pb), np.maximum(pa, pb), valid
