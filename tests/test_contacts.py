"""ContactMonitor against a brute-force reference: every contact event found,
counted once per apart->touching edge, and the minima exact, whatever shortcut
the monitor takes while nothing touches."""

import numpy as np
from hypothesis import given, settings, strategies as st

from sim_backend.contacts import ContactMonitor, box_corners, box_world_distance, _boxes_overlap
from sim_backend.world import Polyline, World, WorldSpec

WORLD = World(WorldSpec(boundaries=(Polyline(((0.0, 0.0), (20.0, 0.0))),), obstacles=(Polyline(((8.0, 4.0), (10.0, 4.0), (10.0, 6.0))),)))


def _reference(poses: np.ndarray, width: float, length: float | None):
    """Events and minima by testing every pair and every vehicle at every step."""
    n = poses.shape[1]
    radius = width / 2.0 if length is None else float(np.hypot(width, length)) / 2.0
    pairs_before, world_before = set(), set()
    vehicle_events = world_events = 0
    min_dist = min_clear = np.inf
    for pose in poses:
        pairs = set()
        for i in range(n):
            for j in range(i + 1, n):
                d = float(np.sqrt(((pose[i, :2] - pose[j, :2]) ** 2).sum()))
                min_dist = min(min_dist, d)
                touch = d <= width if length is None else (d <= 2 * radius and _boxes_overlap(*box_corners(pose[[i, j]], length, width)))
                if touch:
                    pairs.add((i, j))
        clear = WORLD.point_distance(pose[:, :2]) - radius
        if length is not None:
            near = clear <= radius
            if near.any():
                clear[near] = box_world_distance(box_corners(pose[near], length, width), WORLD)
        min_clear = min(min_clear, float(clear.min()))
        touching = {i for i in range(n) if clear[i] <= 0.0}
        vehicle_events += len(pairs - pairs_before)
        world_events += len(touching - world_before)
        pairs_before, world_before = pairs, touching
    return vehicle_events, world_events, min_dist, min_clear


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 10),  # both sides of the plain-float pairs (up to 8 vehicles)
    steps=st.integers(1, 60),
    seed=st.integers(0, 2**32 - 1),
    boxes=st.booleans(),
    stride=st.sampled_from([0.01, 0.1, 0.6]),  # small strides: most steps are provably clear and skipped
)
def test_monitor_matches_brute_force(n, steps, seed, boxes, stride):
    rng = np.random.default_rng(seed)
    start = rng.uniform([0.0, 0.0, -np.pi], [12.0, 8.0, np.pi], (n, 3))
    walk = np.cumsum(rng.normal(0.0, stride, (steps, n, 3)), axis=0)  # vehicles wander into and out of contact
    poses = start[None] + walk
    width, length = 1.5, (2.5 if boxes else None)
    mon = ContactMonitor(n, width, length, WORLD)
    for k, pose in enumerate(poses):
        mon.check(0.1 * k, pose)
    ve, we, dmin, cmin = _reference(poses, width, length)
    assert (mon.vehicle_events, mon.world_events) == (ve, we)
    assert mon.min_vehicle_distance == dmin and mon.min_clearance == cmin
    assert len(mon.events) == ve + we


def test_contact_that_lasts_counts_once_and_again_after_parting():
    mon = ContactMonitor(2, 1.0, None, World(WorldSpec()))
    for gap in (3.0, 0.5, 0.4, 3.0, 0.9, 5.0):
        mon.check(0.0, np.array([[0.0, 0.0, 0.0], [gap, 0.0, 0.0]]))
    assert mon.vehicle_events == 2 and mon.min_vehicle_distance == 0.4


@settings(max_examples=40, deadline=None)
@given(n=st.integers(2, 8), seed=st.integers(0, 2**32 - 1), boxes=st.booleans(), nan_at=st.one_of(st.none(), st.integers(0, 29)))
def test_small_fleet_pairs_in_plain_floats_are_the_array_pairs(n, seed, boxes, nan_at):
    """Up to 8 vehicles the pair distances are computed in plain floats: the same
    minima, events and contact state as the arrays, a NaN pose included."""
    rng = np.random.default_rng(seed)
    poses = rng.uniform([0.0, 0.0, -np.pi], [12.0, 8.0, np.pi], (n, 3))[None] + np.cumsum(rng.normal(0.0, 0.3, (30, n, 3)), axis=0)
    if nan_at is not None:
        poses[nan_at, rng.integers(n), 0] = np.nan
    scalar, arrays = (ContactMonitor(n, 1.5, 2.5 if boxes else None, WORLD) for _ in range(2))
    assert scalar._scalar_pairs is not None
    arrays._scalar_pairs = None
    for k, pose in enumerate(poses):
        scalar.check(0.1 * k, pose)
        arrays.check(0.1 * k, pose)
        assert np.array_equal(scalar.pair_contact, arrays.pair_contact)
    assert str(scalar.min_vehicle_distance) == str(arrays.min_vehicle_distance)  # NaN compares unequal, its text does not
    assert scalar.events == arrays.events
