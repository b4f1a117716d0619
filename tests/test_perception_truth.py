"""Perception measured against the world's truth (issue 9, item 4).

Whole lockstep runs on a few seeds (tests/perception_truth.py runs 100), plus
scans of a plain 12 m road: the lane a leader perceives is within 0.5 m of the
road's width, never wider than it; no obstacle is confirmed where there is
none; the channels the split is decided on match the world's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleetctl.core.decision_settings import PAPER_GEOMETRY, DecisionSettings, resolve_lengths
from fleetctl.core.frenet import Route
from fleetctl.core.perception import LeaderPerception, nearest_ray_offsets
from perception_truth import NARROW_WIDTH_M, narrowing_truth, obstruction_truth
from sim_backend.range_sensor import RangeSensor, RangeSensorSpec
from sim_backend.world import Polyline, World, WorldSpec

ROUTE = Route(np.array([[-200.0, 0.0], [400.0, 0.0]]))


def road(width: float, obstacles=()) -> World:
    h = width / 2.0
    return World(WorldSpec(boundaries=(Polyline(((-200.0, h), (400.0, h))), Polyline(((-200.0, -h), (400.0, -h)))), obstacles=obstacles))


def perceive(world, poses, seed, spec=RangeSensorSpec(noise_sigma_m=0.05)):
    corridor = resolve_lengths(DecisionSettings(), PAPER_GEOMETRY).corridor  # the paper's vehicles' derived lengths
    p = LeaderPerception(ROUTE, corridor, resolve_lengths(DecisionSettings(), PAPER_GEOMETRY).estimator)
    sensor, rng = RangeSensor(spec), np.random.default_rng(seed)
    out = []
    for i, pose in enumerate(poses):
        _, n, _ = ROUTE.project_point(float(pose[0]), float(pose[1]))
        p.update(sensor.scan(pose, world, 0.1 * i, rng), pose, n, None, 2.5)
        out.append((p.lane, p.road))
    return out


@pytest.mark.parametrize("width", [3.0, 6.0, 12.0, 20.0])
def test_lane_width_within_half_a_metre_of_the_road_and_never_wider(width):
    for seed in range(3):
        poses = [np.array([x, 0.3 * math.sin(0.1 * x), 0.03 * math.cos(0.1 * x)]) for x in np.arange(0.0, 30.0, 0.2)]
        widths = np.array([lane.width for lane, _ in perceive(road(width), poses, seed)[10:]])
        assert np.all(np.abs(widths - width) <= 0.5), (width, seed, widths.min(), widths.max())
        assert widths.max() <= width + 0.1  # the error is on the narrow side


def test_no_obstacle_on_a_plain_road():
    for seed in range(3):
        poses = [np.array([x, 0.0, 0.0]) for x in np.arange(0.0, 60.0, 0.2)]
        assert not any(r.obstacle_valid for _, r in perceive(road(12.0), poses, seed))


def test_nearest_ray_offsets_only_on_grazing_surfaces():
    sensor = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0))
    wall = sensor.scan(np.zeros(3), road(12.0), 0.0, np.random.default_rng(0))
    off = nearest_ray_offsets(wall, 2.0 / 3.0)
    b = np.degrees(wall.bearings_rad)
    half = 0.5 * wall.increment_rad * 2.0 / 3.0
    # ahead-left the wall is nearer at higher bearings, ahead-right at lower ones
    assert np.all(off[(b > 6) & (b < 57)] == pytest.approx(half))
    assert np.all(off[(b < -6) & (b > -57)] == pytest.approx(-half))
    # a face seen square-on keeps its returns, its ends included, at the sector centres
    face = World(WorldSpec(boundaries=(Polyline(((20.0, -8.0), (20.0, 8.0))),)))
    s = sensor.scan(np.zeros(3), face, 0.0, np.random.default_rng(0))
    on_face = np.isfinite(s.ranges_m) & (np.abs(np.degrees(s.bearings_rad)) < 30)
    assert on_face.sum() >= 5 and np.all(nearest_ray_offsets(s, 2.0 / 3.0)[on_face] == 0.0)


def test_a_sector_looking_down_a_channel_puts_its_return_on_a_wall():
    """World 0039 of sweep seed 1: from 0.7 m off a 3.1 m channel's
    centre, heading 3 degrees towards its far wall, the sector straight ahead
    sees that wall with its outer ray, while both neighbours see the walls
    nearer.  Placed at its inner edge (the nearer neighbour's side) the return
    was a phantom 27 m ahead in the middle of the channel."""
    pose = np.array([0.0, -0.72, 0.053])
    channel = road(3.09)
    for seed in range(3):
        lanes = perceive(channel, [pose + np.array([0.2 * i, 0.0, 0.0]) for i in range(12)], seed)
        widths = [lane.width for lane, _ in lanes[2:]]
        assert min(widths) >= 3.09 - 0.5, (seed, widths)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_narrowing_world_no_obstacle_and_the_12_m_section_within_half_a_metre(seed):
    r = narrowing_truth(seed)
    assert r.completed
    assert r.obstacle_ticks == 0
    assert abs(r.lane_min_m - NARROW_WIDTH_M) <= 0.5 and abs(r.lane_max_m - NARROW_WIDTH_M) <= 0.5, r


@pytest.fixture(scope="module")
def obstruction():
    return obstruction_truth(0)


@pytest.mark.slow
def test_obstruction_channels_within_half_a_sector_when_the_split_is_decided(obstruction):
    """What perception achieves today: the split is decided ~44 m before the obstacle, where
    half a 5-degree sector is 1.9 m, and an end of the obstacle's face can be anywhere in its
    sector (20 seeds: W_1 - truth -1.40..-0.11 m, W_2 - truth -1.22..+1.93 m)."""
    r = obstruction
    assert r.completed and (r.true_W_1, r.true_W_2) == pytest.approx((18.0, 15.0))
    assert abs(r.W_1 - r.true_W_1) <= 2.0 and abs(r.W_2 - r.true_W_2) <= 2.0, r


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue 9 asks for 0.5 m when the split is decided; at ~44 m a 5-degree sector puts an "
                   "end of the obstacle's face anywhere in ~3.9 m (seed 0: W_2 16.8 m for 15 m), see docs/decision-layer.md")
def test_obstruction_channels_within_half_a_metre_when_the_split_is_decided(obstruction):
    assert abs(obstruction.W_1 - obstruction.true_W_1) <= 0.5 and abs(obstruction.W_2 - obstruction.true_W_2) <= 0.5, obstruction


def test_the_road_past_the_mission_end_is_not_the_fleet_s_road():
    """A fleet that stops at the end of its route does not read a narrowing beyond it (sweep seed 1, world 0024)."""
    h, corridor = 10.0, resolve_lengths(DecisionSettings(), PAPER_GEOMETRY).corridor
    narrows = World(WorldSpec(boundaries=(Polyline(((-200.0, h), (110.0, h), (125.0, 3.0), (400.0, 3.0))),
                                          Polyline(((-200.0, -h), (400.0, -h))))))
    sensor = RangeSensor(RangeSensorSpec(noise_sigma_m=0.05))
    widths = {}
    for end in (100.0, 300.0):
        p = LeaderPerception(Route(np.array([[-200.0, 0.0], [end, 0.0]])), corridor, resolve_lengths(DecisionSettings(), PAPER_GEOMETRY).estimator)
        rng = np.random.default_rng(0)
        for i, x in enumerate(np.arange(70.0, 100.0, 0.5)):
            p.update(sensor.scan(np.array([x, 0.0, 0.0]), narrows, 0.1 * i, rng), np.array([x, 0.0, 0.0]), 0.0, None, 2.5)
        widths[end] = p.lane.width
    assert widths[100.0] >= 2 * h - 0.5  # up to its end the road is 20 m wide
    assert widths[300.0] <= 13.0 + 0.5  # a route going on sees the narrowing 10-25 m ahead


def test_a_narrow_channel_seen_down_its_axis_reads_open():
    """Approaching a 3.6 m channel on a road that kinks into it, the two walls' far returns meet in one
    or two sectors: placed at an edge or joined, they were a face across the channel 25-35 m ahead,
    all the way to the entrance (sweep seed 1, world 0126)."""
    corridor = resolve_lengths(DecisionSettings(), PAPER_GEOMETRY).corridor
    route = Route(np.array([[-60.0, 16.0], [0.0, 0.0], [400.0, 0.0]]))  # 15 degrees into the channel's axis
    channel = World(WorldSpec(boundaries=(Polyline(((-60.0, 30.0), (0.0, 1.8), (400.0, 1.8))),
                                          Polyline(((-60.0, 12.0), (-6.0, -1.8), (400.0, -1.8))))))
    sensor = RangeSensor(RangeSensorSpec(noise_sigma_m=0.05))
    heading = math.atan2(-16.0, 60.0)
    for seed in range(3):
        p, rng = LeaderPerception(route, corridor, resolve_lengths(DecisionSettings(), PAPER_GEOMETRY).estimator), np.random.default_rng(seed)
        seen = []
        for i, d in enumerate(np.arange(-20.0, -3.0, 0.25)):  # along the kinked approach, up to the entrance
            pose = np.array([d * math.cos(heading), d * math.sin(heading), heading])
            p.update(sensor.scan(pose, channel, 0.1 * i, rng), pose, 0.0, None, 2.5)
            seen.append(max((g.width for g in p.gaps), default=0.0))
        assert np.mean(np.array(seen) >= 3.0) > 0.9, (seed, np.round(seen, 2))  # 3.6 m of channel, seen open
