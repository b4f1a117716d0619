"""The world: road boundaries (polylines) and obstacles (closed polygons).

Everything reduces to a flat array of segments, so distance queries and ray
casts are single vectorised numpy expressions over (vehicles x segments).

A :class:`WorldSpec` is checked when it is built: no two consecutive points of
a polyline coincide (a zero-length segment has no direction), obstacles are
simple polygons (a bow-tie has no inside, and its contact distances are not
an obstacle's), and the point counts are bounded (every distance query costs
vehicles x segments).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleetctl.core.frenet import repeated_point
from fleetctl.limits import MAX_COORDINATE_M, MAX_POINTS_PER_POLYLINE, MAX_WORLD_POINTS
from fleetctl.settings import FieldError, field

_ORIENT_TOL = 1e-9  # m^2: orientations this small count as collinear
_BLOCK = 256  # edges per block of the pairwise crossing test (bounds its memory)


@dataclass(frozen=True)
class Polyline:
    points: tuple[tuple[float, float], ...] = field(
        min_len=2, max_len=MAX_POINTS_PER_POLYLINE, limit="MAX_POINTS_PER_POLYLINE", ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M,
        doc=f"vertices [[x, y], ...] in metres (at most {MAX_POINTS_PER_POLYLINE}, |x|, |y| <= {MAX_COORDINATE_M:g})")


@dataclass(frozen=True)
class WorldSpec:
    boundaries: tuple[Polyline, ...] = field((), doc="road edges, open polylines")
    obstacles: tuple[Polyline, ...] = field((), doc="obstacles, closed polygons (last vertex joins the first)")

    def __post_init__(self):
        total = sum(len(line.points) for line in (*self.boundaries, *self.obstacles))
        if total > MAX_WORLD_POINTS:
            raise FieldError("", f"{total} points in boundaries and obstacles, more than the limit of {MAX_WORLD_POINTS} (MAX_WORLD_POINTS)")
        for kind, lines in (("boundaries", self.boundaries), ("obstacles", self.obstacles)):
            for i, line in enumerate(lines):
                k = repeated_point(np.asarray(line.points, dtype=float), closed=kind == "obstacles")
                if k is not None:
                    raise FieldError(f"{kind}[{i}].points[{k}]", "coincides with the point before it (a zero-length segment)")
        for i, ob in enumerate(self.obstacles):
            if len(ob.points) < 3:
                raise FieldError(f"obstacles[{i}].points", "an obstacle needs at least 3 vertices")
            problem = polygon_problem(np.asarray(ob.points, dtype=float))
            if problem:
                raise FieldError(f"obstacles[{i}].points", f"not a simple polygon: {problem}")


def polygon_problem(p: np.ndarray) -> str:
    """Why the closed polygon ``p[m, 2]`` (consecutive points distinct) is not
    simple, or '' if it is: an edge folding back on the one before, two
    non-adjacent edges that cross or touch, or zero area."""
    m = len(p)
    a, b = p, np.roll(p, -1, axis=0)
    e = b - a
    e_next = np.roll(e, -1, axis=0)
    fold = (np.abs(_cross(e, e_next)) <= _ORIENT_TOL) & (np.einsum("ij,ij->i", e, e_next) < 0.0)
    if fold.any():
        i = int(np.flatnonzero(fold)[0])
        return f"edge {(i + 1) % m} folds back onto edge {i}"
    lo, hi = np.minimum(a, b) - 1e-9, np.maximum(a, b) + 1e-9
    for start in range(0, m, _BLOCK):
        # broad phase on bounding boxes, exact test on the few candidate pairs
        rows = slice(start, min(start + _BLOCK, m))
        near = np.all((lo[rows, None] <= hi[None]) & (lo[None] <= hi[rows, None]), axis=-1)
        i, j = np.nonzero(near)
        i = i + start
        keep = (j > i + 1) & ~((i == 0) & (j == m - 1))  # adjacent edges share a vertex by construction
        i, j = i[keep], j[keep]
        d1, d2 = _orient(a[j], b[j], a[i]), _orient(a[j], b[j], b[i])
        d3, d4 = _orient(a[i], b[i], a[j]), _orient(a[i], b[i], b[j])
        proper = (d1 * d2 < 0.0) & (d3 * d4 < 0.0)
        touch = ((np.abs(d1) <= _ORIENT_TOL) & _within(a[j], b[j], a[i])) | ((np.abs(d2) <= _ORIENT_TOL) & _within(a[j], b[j], b[i])) \
            | ((np.abs(d3) <= _ORIENT_TOL) & _within(a[i], b[i], a[j])) | ((np.abs(d4) <= _ORIENT_TOL) & _within(a[i], b[i], b[j]))
        hit = np.flatnonzero(proper | touch)
        if len(hit):
            return f"edges {int(i[hit[0]])} and {int(j[hit[0]])} cross"
    if abs(0.5 * float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]))) <= _ORIENT_TOL:
        return "zero area"
    return ""


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    return _cross(b - a, c - a)


def _within(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """c (collinear with a-b) lies within the bounding box of segment a-b."""
    lo, hi = np.minimum(a, b) - 1e-9, np.maximum(a, b) + 1e-9
    return np.all((c >= lo) & (c <= hi), axis=-1)


class World:
    def __init__(self, spec: WorldSpec):
        self.spec = spec
        segs = []
        for line in spec.boundaries:
            p = np.asarray(line.points, dtype=float)
            segs.append(np.concatenate([p[:-1], p[1:]], axis=1))
        for poly in spec.obstacles:
            p = np.asarray(poly.points, dtype=float)
            segs.append(np.concatenate([p, np.roll(p, -1, axis=0)], axis=1))
        self.segments = np.concatenate(segs, axis=0) if segs else np.zeros((0, 4))
        self.a = self.segments[:, 0:2]
        self.ab = self.segments[:, 2:4] - self.a
        self.ab2 = np.maximum(np.einsum("ij,ij->i", self.ab, self.ab), 1e-18)

    @property
    def empty(self) -> bool:
        return len(self.segments) == 0

    def point_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point ``[n, 2]`` to the nearest segment (inf if none)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if self.empty:
            return np.full(len(pts), np.inf)
        ap = pts[:, None, :] - self.a[None, :, :]
        t = np.clip(np.einsum("nsk,sk->ns", ap, self.ab) / self.ab2, 0.0, 1.0)
        closest = self.a[None] + t[..., None] * self.ab[None]
        return np.sqrt(((pts[:, None, :] - closest) ** 2).sum(-1)).min(axis=1)

    def raycast(self, origins: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
        """Range along each ray: origins ``[n, 2]``, world angles ``[n, m]``.
        Returns ``[n, m]`` with NaN where nothing is hit within ``max_range``."""
        o = np.asarray(origins, dtype=float).reshape(-1, 1, 1, 2)
        ang = np.asarray(angles, dtype=float)
        if self.empty:
            return np.full(ang.shape, np.nan)
        dvec = np.stack([np.cos(ang), np.sin(ang)], axis=-1)[:, :, None, :]  # n m 1 2
        a = self.a[None, None]
        ab = self.ab[None, None]
        denom = dvec[..., 0] * ab[..., 1] - dvec[..., 1] * ab[..., 0]
        ao = a - o
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (ao[..., 0] * ab[..., 1] - ao[..., 1] * ab[..., 0]) / denom
            u = (ao[..., 0] * dvec[..., 1] - ao[..., 1] * dvec[..., 0]) / denom
        hit = (np.abs(denom) > 1e-12) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0) & (t <= max_range)
        t = np.where(hit, t, np.inf).min(axis=-1)
        return np.where(np.isfinite(t), t, np.nan)
