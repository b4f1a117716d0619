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


@dataclass(frozen=True)
class CorridorSettings:
    lookahead_m: float = field(45.0, gt=0.0, le=200.0, doc="how far ahead along the route the free width is taken")
    behind_m: float = field(8.0, ge=0.0, le=100.0, doc="how far behind the leader points still count (the fleet's flanks and rear)")
    bin_m: float = field(0.25, gt=0.0, le=5.0, doc="lateral resolution")
    max_lateral_m: float = field(45.0, gt=0.0, le=500.0, doc="half-width of the lateral window; beyond it is 'open'")
    join_range_ratio: float = field(0.15, ge=0.0, le=1.0, doc="neighbours whose ranges differ by less than this fraction (plus join_min_m) are one surface")
    join_min_m: float = field(0.5, ge=0.0, le=10.0, doc="constant part of the join range difference")
    max_missing_sectors: int = field(2, ge=0, le=20, doc="empty sectors a surface may bridge")
    near_ahead_m: float = field(4.0, ge=0.0, le=50.0, doc="surfaces up to this far ahead, beside the leader, bound the road")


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


def free_gaps(scan: RangeScan, pose: np.ndarray, route: Route, s_leader: float, n_leader: float, cfg: CorridorSettings) -> list[Gap]:
    """Free lateral gaps over the look-ahead window, sorted right to left."""
    pts, idx = scan_points(scan, pose)
    half = cfg.max_lateral_m
    nbins = int(math.ceil(2.0 * half / cfg.bin_m))
    occupied = np.zeros(nbins + 1, dtype=int)
    if len(pts):
        s, n, _ = route.project(pts)
        rng = np.hypot(pts[:, 0] - pose[0], pts[:, 1] - pose[1])
        # segments between consecutive returns of the same surface (wrap around a full circle)
        full = scan.increment_rad * len(scan.ranges_m) >= 2.0 * math.pi - 1e-9
        nxt = np.roll(np.arange(len(idx)), -1)
        gaps = (idx[nxt] - idx) % len(scan.ranges_m) if full else np.append(idx[1:] - idx[:-1], 0)
        limit = np.minimum(rng, rng[nxt]) * cfg.join_range_ratio + cfg.join_min_m
        join = (gaps >= 1) & (gaps <= cfg.max_missing_sectors + 1) & (np.abs(rng[nxt] - rng) <= limit)
        if not full and len(join):
            join[-1] = False
        s0, s1 = s - s_leader, s[nxt] - s_leader
        n0, n1 = n - n_leader, n[nxt] - n_leader
        # single points, and joined segments clipped to the window along s
        seg_lo_n, seg_hi_n = _clip_segments(s0, np.where(join, s1, s0), n0, np.where(join, n1, n0), -cfg.behind_m, cfg.lookahead_m)
        keep = np.isfinite(seg_lo_n)
        lo = np.clip(np.floor((seg_lo_n[keep] + half) / cfg.bin_m).astype(int), 0, nbins)
        hi = np.clip(np.floor((seg_hi_n[keep] + half) / cfg.bin_m).astype(int), 0, nbins)
        inside = (seg_hi_n[keep] >= -half) & (seg_lo_n[keep] <= half)
        np.add.at(occupied, lo[inside], 1)
        np.add.at(occupied, np.minimum(hi[inside] + 1, nbins), -1)
        beside = (s0 >= -cfg.behind_m) & (s0 <= cfg.near_ahead_m)
        left, right = n0[beside & (n0 > 0.0)], n0[beside & (n0 < 0.0)]
        if len(left):
            k = int(np.clip(np.floor((left.min() + half) / cfg.bin_m), 0, nbins))
            occupied[k] += 1
            occupied[nbins] -= 1
        if len(right):
            k = int(np.clip(np.floor((right.max() + half) / cfg.bin_m), 0, nbins))
            occupied[0] += 1
            occupied[k + 1 if k < nbins else nbins] -= 1
    occ = np.cumsum(occupied)[:nbins] > 0
    return _runs(occ, -half, cfg.bin_m, n_leader)


def _clip_segments(sa, sb, na, nb, s_min, s_max):
    """Lateral extent (n_lo, n_hi) of the part of each segment with s in [s_min, s_max]; NaN if none."""
    ds = sb - sa
    with np.errstate(divide="ignore", invalid="ignore"):
        t_enter = np.where(ds != 0.0, (np.where(ds > 0, s_min, s_max) - sa) / ds, -np.inf)
        t_exit = np.where(ds != 0.0, (np.where(ds > 0, s_max, s_min) - sa) / ds, np.inf)
    t0 = np.maximum(t_enter, 0.0)
    t1 = np.minimum(t_exit, 1.0)
    flat_in = (ds == 0.0) & (sa >= s_min) & (sa <= s_max)
    t0 = np.where(ds == 0.0, 0.0, t0)
    t1 = np.where(ds == 0.0, 1.0, t1)
    valid = np.where(ds == 0.0, flat_in, t1 >= t0)
    pa = na + t0 * (nb - na)
    pb = na + t1 * (nb - na)
    lo = np.where(valid, np.minimum(pa, pb), np.nan)
    hi = np.where(valid, np.maximum(pa, pb), np.nan)
    return lo, hi


def _runs(occ: np.ndarray, origin: float, step: float, n_leader: float) -> list[Gap]:
    # free runs start where free goes 0 -> 1 and end where it goes 1 -> 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], (~occ).astype(np.int8), [0]])))
    out = []
    for a, b in zip(edges[0::2], edges[1::2]):
        lo = origin + a * step + n_leader
        hi = origin + b * step + n_leader
        out.append(Gap(lo, hi, open_lo=(a == 0), open_hi=(b == len(occ))))
    return out
