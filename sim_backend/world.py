"""The world: road boundaries (polylines) and obstacles (closed polygons).

Everything reduces to a flat array of segments, so distance queries and ray
casts are single vectorised numpy expressions over (vehicles x segments).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleetctl.settings import field


@dataclass(frozen=True)
class Polyline:
    points: tuple[tuple[float, float], ...] = field(min_len=2, doc="vertices [[x, y], ...] in metres")


@dataclass(frozen=True)
class WorldSpec:
    boundaries: tuple[Polyline, ...] = field((), doc="road edges, open polylines")
    obstacles: tuple[Polyline, ...] = field((), doc="obstacles, closed polygons (last vertex joins the first)")

    def __post_init__(self):
        for i, ob in enumerate(self.obstacles):
            if len(ob.points) < 3:
                raise ValueError(f"obstacles[{i}] needs at least 3 vertices")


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
