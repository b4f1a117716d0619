"""Footprints, contact events and clearances.

A footprint is a disc of the vehicle's width, or a length x width rectangle
centred on the axle midpoint when the scenario gives a length.  A *contact
event* is a pair (vehicle-vehicle, or vehicle-world) going from apart to
touching: a pair that stays in contact for a while counts once.

Cost matters for the 100-vehicle fleet: the broad phase is one vectorised
distance matrix; exact rectangle tests run only on the few candidate pairs.
"""

from __future__ import annotations

import numpy as np

from sim_backend.world import World

_SQRT2 = 1.4142135623730951 * (1.0 + 1e-12)  # rounded up: a bound on how far a point moved from its largest coordinate change
_SKIP_MARGIN_M = 1e-6  # far above the rounding of distances in a world of kilometres


def box_corners(pose: np.ndarray, length: float, width: float) -> np.ndarray:
    """(n, 4, 2) world corners of rectangles centred on ``pose[n, 3]``."""
    hl, hw = length / 2.0, width / 2.0
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    x = pose[:, None, 0] + local[None, :, 0] * c[:, None] - local[None, :, 1] * s[:, None]
    y = pose[:, None, 1] + local[None, :, 0] * s[:, None] + local[None, :, 1] * c[:, None]
    return np.stack([x, y], axis=-1)


def _boxes_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex quads (4, 2)."""
    for quad in (a, b):
        edges = np.roll(quad, -1, axis=0) - quad
        normals = np.column_stack([-edges[:, 1], edges[:, 0]])
        pa, pb = a @ normals.T, b @ normals.T
        if np.any((pa.max(0) < pb.min(0)) | (pb.max(0) < pa.min(0))):
            return False
    return True


def _segment_distance(p: np.ndarray, a: np.ndarray, ab: np.ndarray, ab2: np.ndarray) -> np.ndarray:
    """Distance from points ``p[..., 2]`` to every segment: result ``[..., s]``."""
    ap = p[..., None, :] - a
    t = np.clip((ap * ab).sum(-1) / ab2, 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab, axis=-1)


def box_world_distance(corners: np.ndarray, world: World) -> np.ndarray:
    """Distance from each rectangle (n, 4, 2) to the world's segments (0 when touching)."""
    a, ab, ab2 = world.a, world.ab, world.ab2
    d_corner = _segment_distance(corners, a, ab, ab2).min(axis=1)  # (n, s)
    # segment end points against box edges
    edges_a = corners
    edges_ab = np.roll(corners, -1, axis=1) - corners
    ends = np.concatenate([world.segments[:, 0:2], world.segments[:, 2:4]])  # (2s, 2)
    ap = ends[None, None] - edges_a[:, :, None]  # n 4 2s 2
    eab2 = np.maximum((edges_ab**2).sum(-1), 1e-18)[..., None]
    t = np.clip((ap * edges_ab[:, :, None]).sum(-1) / eab2, 0.0, 1.0)
    d_end = np.linalg.norm(ap - t[..., None] * edges_ab[:, :, None], axis=-1).min(axis=1)  # n 2s
    s = len(world.segments)
    d_end = np.minimum(d_end[:, :s], d_end[:, s:])
    dist = np.minimum(d_corner, d_end)
    # a segment crossing the box, or lying inside it, touches it
    inside = _points_in_boxes(ends, corners)  # n 2s
    cross = _segments_cross_boxes(world, corners)
    touching = inside[:, :s] | inside[:, s:] | cross
    return np.where(touching, 0.0, dist).min(axis=1)


def _points_in_boxes(pts: np.ndarray, corners: np.ndarray) -> np.ndarray:
    o = corners[:, 0]
    u = corners[:, 3] - o  # along -width? corner0->corner3 is the front edge
    v = corners[:, 1] - o
    rel = pts[None] - o[:, None]
    pu = (rel * u[:, None]).sum(-1) / (u * u).sum(-1)[:, None]
    pv = (rel * v[:, None]).sum(-1) / (v * v).sum(-1)[:, None]
    return (pu >= 0) & (pu <= 1) & (pv >= 0) & (pv <= 1)


def _segments_cross_boxes(world: World, corners: np.ndarray) -> np.ndarray:
    """(n, s): does world segment s properly intersect any edge of box n."""
    p = world.a[None, None]  # 1 1 s 2
    r = world.ab[None, None]
    q = corners[:, :, None]  # n 4 1 2
    sv = (np.roll(corners, -1, axis=1) - corners)[:, :, None]
    rxs = r[..., 0] * sv[..., 1] - r[..., 1] * sv[..., 0]
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * sv[..., 1] - qp[..., 1] * sv[..., 0]) / rxs
        u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / rxs
    hit = (np.abs(rxs) > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    return hit.any(axis=1)


class ContactMonitor:
    """Counts contact events and tracks the closest approaches over a run."""

    def __init__(self, n: int, width: float, length: float | None, world: World):
        self.n = n
        self.width = width
        self.length = length
        self.world = world
        self.radius = width / 2.0 if length is None else float(np.hypot(width, length)) / 2.0
        self.iu = np.triu_indices(n, k=1)
        self.pair_contact = np.zeros(len(self.iu[0]), dtype=bool)
        self.world_contact = np.zeros(n, dtype=bool)
        self._any_pair_contact = False  # any True in pair_contact / world_contact
        self._any_world_contact = False
        self._world_ref: tuple[np.ndarray, float] | None = None  # (positions, lowest disc clearance) at the last exact world check
        self.vehicle_events = 0
        self.world_events = 0
        self.min_vehicle_distance = np.inf
        self.min_clearance = np.inf
        self.events: list[dict] = []

    def check(self, t: float, pose: np.ndarray) -> None:
        # Called at every physics step: while nothing touches (the common case), the
        # minima alone settle it, and the per-pair bookkeeping is skipped.  sqrt is
        # monotonic, so "the closest pair is apart" means every pair is apart.
        xy = pose[:, :2]
        if self.n > 1:
            # per coordinate: the same sums as ((xy[i] - xy[j])**2).sum(-1), without
            # gathering pairs of rows and summing an axis of two (7x faster at 100 vehicles)
            i, j = self.iu
            x, y = pose[:, 0], pose[:, 1]
            dx, dy = x[i] - x[j], y[i] - y[j]
            dist = np.sqrt(dx * dx + dy * dy)
            closest = float(dist.min())
            self.min_vehicle_distance = min(self.min_vehicle_distance, closest)
            reach = self.width if self.length is None else 2.0 * self.radius
            if not closest > reach or self._any_pair_contact:  # else apart now and before (NaN: check all)
                if self.length is None:
                    touching = dist <= self.width
                else:
                    touching = dist <= 2.0 * self.radius
                    if touching.any():
                        corners = box_corners(pose, self.length, self.width)
                        for k in np.flatnonzero(touching):
                            touching[k] = _boxes_overlap(corners[self.iu[0][k]], corners[self.iu[1][k]])
                self.vehicle_events += self._rising(t, touching, self.pair_contact, lambda k: f"vehicles {self.iu[0][k]} and {self.iu[1][k]} in contact")
                self.pair_contact = touching
                self._any_pair_contact = bool(touching.any())
        if not self.world.empty:
            if self._clear_of_world(xy):
                return
            clearance = self.world.point_distance(xy) - self.radius
            self._world_ref = (xy.copy(), float(clearance.min()))
            if self.length is not None:
                # the circumscribed disc is a conservative bound; where it says
                # "close", compute the exact rectangle distance instead
                cand = clearance <= self.radius
                if cand.any():
                    clearance[cand] = box_world_distance(box_corners(pose[cand], self.length, self.width), self.world)
            lowest = float(clearance.min())
            self.min_clearance = min(self.min_clearance, lowest)
            if lowest > 0.0 and not self._any_world_contact:
                return  # clear now and before
            touching_w = clearance <= 0.0
            self.world_events += self._rising(t, touching_w, self.world_contact, lambda i: f"vehicle {i} touches the world")
            self.world_contact = touching_w
            self._any_world_contact = bool(touching_w.any())

    def _clear_of_world(self, xy: np.ndarray) -> bool:
        """True when no vehicle can be closer to the world than the lowest clearance
        seen so far (nor touch it): then the exact check would change nothing.

        The distance to the world changes no faster than the vehicle moves (it is
        1-Lipschitz), and each vehicle has moved at most sqrt(2) * the largest
        coordinate change since the last exact check, whose disc clearances
        (``point_distance - radius``) bound the exact ones from below, rectangles
        included.  A margin far above rounding keeps the skip on the safe side."""
        ref = self._world_ref
        if ref is None:
            return False
        ref_xy, ref_low = ref
        moved = float(np.abs(xy - ref_xy).max()) * _SQRT2
        return ref_low - moved > max(self.min_clearance, 0.0) + _SKIP_MARGIN_M  # NaN: False, check

    def _rising(self, t: float, now: np.ndarray, before: np.ndarray, describe) -> int:
        """Record and count the contacts that started at this step."""
        started = now & ~before
        if not started.any():
            return 0
        new = np.flatnonzero(started)
        for k in new:
            self.events.append({"t": round(t, 6), "kind": "collision", "detail": describe(k)})
        return len(new)

    @property
    def collisions(self) -> int:
        return self.vehicle_events + self.world_events
