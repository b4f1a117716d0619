"""A mission route as a polyline, and points in its Frenet frame (s along, n left).

A fleet drives a mission route (coarse waypoints along the road, as a
navigation system provides); what the route does not know -- where the road
narrows, where an obstacle stands -- the leader senses.  Working in the
route's frame makes a curved road look straight, so the corridor logic and the
lateral steering do not need to know about curvature.
"""

from __future__ import annotations

import math

import numpy as np


class Route:
    def __init__(self, waypoints: np.ndarray):
        p = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        if len(p) < 2:
            raise ValueError("a route needs at least 2 waypoints")
        seg = p[1:] - p[:-1]
        length = np.hypot(seg[:, 0], seg[:, 1])
        if np.any(length < 1e-6):
            raise ValueError("route waypoints must be distinct")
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

    def project(self, xy: np.ndarray, hint: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, n, segment index) of points ``xy[m, 2]``; the last segment is
        extended beyond its end (and the first before its start)."""
        q = np.asarray(xy, dtype=float).reshape(-1, 2)
        rel = q[:, None, :] - self.a[None]
        t = np.einsum("msk,sk->ms", rel, self.u)
        t_clip = np.clip(t, self._lo, self._hi)
        foot = self.a[None] + t_clip[..., None] * self.u[None]
        d2 = ((q[:, None, :] - foot) ** 2).sum(-1)
        k = d2.argmin(axis=1)
        idx = np.arange(len(q))
        rel_k = rel[idx, k]
        n = rel_k[:, 0] * -self.u[k, 1] + rel_k[:, 1] * self.u[k, 0]
        s = self.s0[k] + t_clip[idx, k]
        return s, n, k

    def heading_at(self, s: float) -> float:
        k = int(np.clip(np.searchsorted(self.s0, s, side="right") - 1, 0, len(self.s0) - 1))
        return float(self.heading[k])

    def heading_error(self, pose: np.ndarray) -> tuple[float, float, float]:
        """(s, n, heading - route heading) of one pose (x, y, theta)."""
        s, n, _ = self.project(np.asarray(pose[:2])[None])
        err = (pose[2] - self.heading_at(float(s[0])) + math.pi) % (2.0 * math.pi) - math.pi
        return float(s[0]), float(n[0]), float(err)
