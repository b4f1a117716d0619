"""Footprints, contact events and clearances.

A footprint is a disc of the vehicle's width, or a length x width rectangle
centred on the axle midpoint when the scenario gives a length.  A *contact
event* is a pair (vehicle-vehicle, or vehicle-world) going from apart to
touching: a pair that stays in contact for a while counts once.

Cost matters for the 100-vehicle fleet: the broad phase is one vectorised
distance matrix; exact rectangle tests run only on the few candidate pairs;
and a physics step at which no distance can reach a new minimum or contact
is not computed (:meth:`ContactMonitor.check`).
"""

from __future__ import annotations

import math

import numpy as np

from sim_backend.world import World

_SQRT2 = 1.4142135623730951 * (1.0 + 1e-12)  # rounded up: a bound on how far a point moved from its largest coordinate change
_SKIP_MARGIN_M = 1e-6  # far above the rounding of distances in a world of kilometres
_MIN_SLACK_M = 0.01  # keep a reference only with this much room (a physics step moves a vehicle about a centimetre)
_SCALAR_PAIRS_MAX_VEHICLES = 8  # up to 28 pairs, plain floats beat numpy's per-call overhead (2.5 against 7 us at 5 vehicles)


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


def _pair_distances_scalar(xy: list[list[float]], pairs: list[tuple[int, int]]) -> tuple[list[float], float]:
    """The array path's pair distances (same operations, same bits) and their
    minimum, NaN if any is NaN as numpy's min (Python's min skips a NaN that is not first)."""
    dist = []
    for a, b in pairs:
        (xa, ya), (xb, yb) = xy[a], xy[b]
        dx, dy = xa - xb, ya - yb
        dist.append(math.sqrt(dx * dx + dy * dy))
    closest = min(dist)
    return dist, math.nan if any(map(math.isnan, dist)) else closest


class ContactMonitor:
    """Counts contact events and tracks the closest approaches over a run."""

    def __init__(self, n: int, width: float, length: float | None, world: World):
        self.n = n
        self.width = width
        self.length = length
        self.world = world
        self._has_world = not world.empty  # a world's segments are fixed when it is built: asked once, not at every physics step
        self.radius = width / 2.0 if length is None else float(np.hypot(width, length)) / 2.0
        self.iu = np.triu_indices(n, k=1)
        self._scalar_pairs = list(zip(*(ix.tolist() for ix in self.iu))) if n <= _SCALAR_PAIRS_MAX_VEHICLES else None
        self.pair_contact = np.zeros(len(self.iu[0]), dtype=bool)
        self.world_contact = np.zeros(n, dtype=bool)
        self._any_pair_contact = False  # any True in pair_contact / world_contact
        self._any_world_contact = False
        self._pairs_ref: tuple[np.ndarray, float] | None = None  # (positions, closest pair) at the last exact pair check
        self._world_ref: tuple[np.ndarray, float] | None = None  # (positions, lowest disc clearance) at the last exact world check
        self.vehicle_events = 0
        self.world_events = 0
        self.min_vehicle_distance = np.inf
        self.min_clearance = np.inf
        self.events: list[dict] = []

    def check(self, t: float, pose: np.ndarray) -> None:
        # Called at every physics step, so two shortcuts, neither of which changes
        # a result: while nothing touches, the minima alone settle a step (sqrt is
        # monotonic: the closest pair apart means every pair apart); and a step at
        # which no distance can have fallen below its minimum so far, nor to
        # contact, is not computed at all (see _moved).
        xy = pose[:, :2]
        # a small fleet's positions as plain floats, once for both checks: for the
        # shortcut's test (_moved) and the pair distances numpy's per-call overhead dominates
        rows = xy.tolist() if self._scalar_pairs is not None else None
        if self.n > 1:
            self._check_pairs(t, pose, xy, rows)
        if self._has_world:
            self._check_world(t, pose, xy, rows)

    def _check_pairs(self, t: float, pose: np.ndarray, xy: np.ndarray, rows: list | None) -> None:
        reach = self.width if self.length is None else 2.0 * self.radius
        # max(a, b) and min(a, b) below by comparisons: the same results (NaN too), without builtin calls at every physics step
        floor = reach if reach > self.min_vehicle_distance else self.min_vehicle_distance  # max(min_vehicle_distance, reach)
        ref = self._pairs_ref
        if ref is not None and ref[1] - 2.0 * self._moved(ref[0], xy, rows) > floor + _SKIP_MARGIN_M:
            return  # every pair is farther apart than the closest seen so far, and than contact
        i, j = self.iu
        if rows is not None:
            dist, closest = _pair_distances_scalar(rows, self._scalar_pairs)
        else:
            # per coordinate: the same sums as ((xy[i] - xy[j])**2).sum(-1), without
            # gathering pairs of rows and summing an axis of two (7x faster at 100 vehicles)
            x, y = pose[:, 0], pose[:, 1]
            dx, dy = x[i] - x[j], y[i] - y[j]
            dist = np.sqrt(dx * dx + dy * dy)
            closest = float(dist.min())
        if closest < self.min_vehicle_distance:  # min(min_vehicle_distance, closest)
            self.min_vehicle_distance = closest
            floor = reach if reach > closest else closest
        # a reference only where it can save a later step: with no slack now, none later
        self._pairs_ref = (self._positions(xy, rows), closest) if closest - floor > _MIN_SLACK_M else None
        if closest > reach and not self._any_pair_contact:
            return  # apart now and before: no event, the contact state stays all-False
        dist = np.asarray(dist)
        if self.length is None:
            touching = dist <= self.width
        else:
            touching = dist <= 2.0 * self.radius
            if touching.any():
                corners = box_corners(pose, self.length, self.width)
                for k in np.flatnonzero(touching):
                    touching[k] = _boxes_overlap(corners[i[k]], corners[j[k]])
        self.vehicle_events += self._rising(t, touching, self.pair_contact, lambda k: f"vehicles {i[k]} and {j[k]} in contact")
        self.pair_contact = touching
        self._any_pair_contact = bool(touching.any())

    def _check_world(self, t: float, pose: np.ndarray, xy: np.ndarray, rows: list | None) -> None:
        ref = self._world_ref
        # disc clearances (point distance - radius) bound the rectangles' from below
        if ref is not None and ref[1] - self._moved(ref[0], xy, rows) > max(self.min_clearance, 0.0) + _SKIP_MARGIN_M:
            return  # every vehicle is farther from the world than the lowest clearance so far
        clearance = self.world.point_distance(xy) - self.radius
        lowest_disc = float(clearance.min())
        self._world_ref = (self._positions(xy, rows), lowest_disc) if lowest_disc - max(self.min_clearance, 0.0) > _MIN_SLACK_M else None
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
        self.world_events += self._rising(t, touching_w, self.world_contact, lambda k: f"vehicle {k} touches the world")
        self.world_contact = touching_w
        self._any_world_contact = bool(touching_w.any())

    @staticmethod
    def _positions(xy: np.ndarray, rows: list | None):
        """The positions kept as a reference: the plain floats where there are (never changed after), else a copy."""
        return rows if rows is not None else xy.copy()

    @staticmethod
    def _moved(ref_xy, xy: np.ndarray, rows: list | None) -> float:
        """An upper bound on how far any vehicle moved since ``ref_xy``: sqrt(2) times
        the largest coordinate change (NaN for a NaN pose, and NaN compares False:
        no shortcut).  Distances between vehicles, and to the world, change no
        faster than the vehicles move (they are 1-Lipschitz), so a distance d at
        the reference is still at least d - moved (d - 2 moved for a pair); a
        margin far above rounding keeps the shortcut on the safe side.  With
        ``rows`` (a small fleet; ``ref_xy`` is then rows too) in plain floats: the
        same differences, so the same maximum, NaN as numpy's max."""
        if rows is None:
            return float(np.abs(xy - ref_xy).max()) * _SQRT2
        largest = 0.0
        for (x, y), (x0, y0) in zip(rows, ref_xy):
            dx, dy = abs(x - x0), abs(y - y0)
            if not (dx <= largest and dy <= largest):  # a new largest, or a NaN
                if dx != dx or dy != dy:
                    return math.nan
                largest = dx if dx > largest else largest
                largest = dy if dy > largest else largest
        return largest * _SQRT2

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
