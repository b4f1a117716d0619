"""A mission route as a polyline, and points in its Frenet frame (s along, n left).

A fleet drives a mission route (coarse waypoints along the road, as a
navigation system provides); what the route does not know -- where the road
narrows, where an obstacle stands -- the leader senses.  Working in the
route's frame makes a curved road look straight, so the corridor logic and the
lateral steering do not need to know about curvature.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

_PRUNE_SEGMENTS = 8  # beyond this many segments, points are projected on the candidates only
DISTINCT_M = 1e-6  # consecutive points closer than this coincide (a segment needs a direction)


def repeated_point(points: np.ndarray, closed: bool = False) -> int | None:
    """Index of the first point that coincides with the one before it (for a
    closed polygon the first point follows the last), or None."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    q = np.vstack([p, p[:1]]) if closed else p
    gap = np.hypot(q[1:, 0] - q[:-1, 0], q[1:, 1] - q[:-1, 1])
    bad = np.flatnonzero(~(gap >= DISTINCT_M))  # NaN counts as coinciding
    return None if len(bad) == 0 else int(bad[0] + 1) % len(p)


class Route:
    def __init__(self, waypoints: np.ndarray):
        p = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        if len(p) < 2:
            raise ValueError("a route needs at least 2 waypoints")
        k = repeated_point(p)
        if k is not None:  # a zero-length segment has no tangent; callers validate first (MissionSpec)
            raise ValueError(f"route waypoint {k} coincides with waypoint {k - 1}: a zero-length segment")
        seg = p[1:] - p[:-1]
        length = np.hypot(seg[:, 0], seg[:, 1])
        self.p = p
        self.a = p[:-1]
        self.u = seg / length[:, None]  # unit tangent of each segment
        self.length = length
        self.s0 = np.concatenate([[0.0], np.cumsum(length)])[:-1]
        self.heading = np.arctan2(self.u[:, 1], self.u[:, 0])
        self.total = float(self.s0[-1] + length[-1])
        # projections may run off the ends of the first and last segments
        self._lo = np.zeros(len(length))
        self._hi = length.copy()
        self._lo[0], self._hi[-1] = -np.inf, np.inf
        # flat copies for the fast paths (same arithmetic as the (m x segments) form)
        self._ax, self._ay = self.a[:, 0].copy(), self.a[:, 1].copy()
        self._ux, self._uy = self.u[:, 0].copy(), self.u[:, 1].copy()
        self._nuy = -self._uy
        self._seg = [tuple(map(float, r)) for r in zip(self._ax, self._ay, self._ux, self._uy, self._lo, self._hi, self.s0)]
        self._s0_list = self.s0.tolist()
        self._heading_list = self.heading.tolist()
        self._last_point: tuple[float, float, tuple[float, float, int]] = (math.nan, math.nan, (math.nan, math.nan, 0))

    def project(self, xy: np.ndarray, hint: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, n, segment index) of points ``xy[m, 2]``; the last segment is
        extended beyond its end (and the first before its start).  Each point
        takes its nearest segment (the first one on a tie)."""
        q = np.asarray(xy, dtype=float).reshape(-1, 2)
        if len(q) == 1:
            s, n, k = self.project_point(float(q[0, 0]), float(q[0, 1]))
            return np.array([s]), np.array([n]), np.array([k])
        qx, qy = q[:, 0], q[:, 1]
        nseg = len(self.length)
        if nseg == 1:  # one line, unbounded both ways: no choice and no clipping
            rx, ry = qx - self._ax[0], qy - self._ay[0]
            t = rx * self._ux[0] + ry * self._uy[0]
            return self.s0[0] + t, rx * self._nuy[0] + ry * self._ux[0], np.zeros(len(q), dtype=np.intp)
        seg = None
        if nseg > _PRUNE_SEGMENTS and len(q) > 1:
            seg = self._candidates(qx, qy)
        ax, ay, ux, uy, lo, hi = (self._ax, self._ay, self._ux, self._uy, self._lo, self._hi) if seg is None else (
            self._ax[seg], self._ay[seg], self._ux[seg], self._uy[seg], self._lo[seg], self._hi[seg])
        rx = qx[:, None] - ax
        ry = qy[:, None] - ay
        t = rx * ux + ry * uy
        tc = np.minimum(np.maximum(t, lo), hi)
        dx = qx[:, None] - (ax + tc * ux)
        dy = qy[:, None] - (ay + tc * uy)
        j = (dx * dx + dy * dy).argmin(axis=1)
        k = j if seg is None else seg[j]
        rows = np.arange(len(q))
        n = rx[rows, j] * self._nuy[k] + ry[rows, j] * self._ux[k]
        s = self.s0[k] + tc[rows, j]
        return s, n, k

    def _candidates(self, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
        """Segments that can be the nearest of some point: all points lie within
        ``rad`` of ``c``, so a segment more than ``2 rad`` (plus a metre against
        rounding) farther from ``c`` than the nearest one never is."""
        x0, x1, y0, y1 = qx.min(), qx.max(), qy.min(), qy.max()
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        rad = 0.5 * math.hypot(x1 - x0, y1 - y0)
        rx, ry = cx - self._ax, cy - self._ay
        tc = np.minimum(np.maximum(rx * self._ux + ry * self._uy, self._lo), self._hi)
        dx, dy = rx - tc * self._ux, ry - tc * self._uy
        d = np.sqrt(dx * dx + dy * dy)
        return np.flatnonzero(d <= d.min() + 2.0 * rad + 1.0)

    def project_point(self, x: float, y: float) -> tuple[float, float, int]:
        """:meth:`project` of one point, as plain floats (no arrays: ~1 us a segment).

        The last answer is kept: a leader's pose is projected by its sensing,
        its perception, its steering and its decision in one tick.  (Zeros are
        not looked up: -0.0 == 0.0, and the sign of a zero could reach n.)"""
        last = self._last_point  # one read: (x, y, answer), replaced whole
        if x == last[0] and y == last[1] and x != 0.0 and y != 0.0:
            return last[2]
        out = self._project_point(x, y)
        self._last_point = (x, y, out)
        return out

    def _project_point(self, x: float, y: float) -> tuple[float, float, int]:
        best, bk, btc = math.inf, 0, math.nan
        for k, (ax, ay, ux, uy, lo, hi, _s0) in enumerate(self._seg):
            rx, ry = x - ax, y - ay
            t = rx * ux + ry * uy
            tc = min(max(t, lo), hi)
            dx, dy = x - (ax + tc * ux), y - (ay + tc * uy)
            d2 = dx * dx + dy * dy
            if d2 < best:
                best, bk, btc = d2, k, tc
        ax, ay, ux, uy, lo, hi, s0 = self._seg[bk]
        if best == math.inf:  # non-finite input: the first segment, as argmin over NaN does
            btc = min(max((x - ax) * ux + (y - ay) * uy, lo), hi)
        return s0 + btc, (x - ax) * -uy + (y - ay) * ux, bk

    def heading_at(self, s: float) -> float:
        k = min(max(bisect.bisect_right(self._s0_list, s) - 1, 0), len(self._s0_list) - 1)
        return self._heading_list[k]

    def heading_error(self, pose: np.ndarray) -> tuple[float, float, float]:
        """(s, n, heading - route heading) of one pose (x, y, theta)."""
        s, n, _ = self.project_point(float(pose[0]), float(pose[1]))
        err = (float(pose[2]) - self.heading_at(s) + math.pi) % (2.0 * math.pi) - math.pi
        return s, n, err
