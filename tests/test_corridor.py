"""Free corridors (fleetctl.core.corridor) and the route frame (fleetctl.core.frenet)."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from fleetctl.core.corridor import CorridorSettings, free_gaps, gaps_of_surfaces, scan_surfaces
from fleetctl.core.decision_settings import PAPER_GEOMETRY, DecisionSettings, resolve_lengths
from fleetctl.core.frenet import Route
from fleetctl.core.interfaces import RangeScan
from sim_backend.range_sensor import RangeSensor, RangeSensorSpec
from sim_backend.world import Polyline, World, WorldSpec

# explicit look-ahead: the tests pin the geometry, not the default's tuning


def _resolved(corridor: CorridorSettings) -> CorridorSettings:
    """The corridor settings as a fleet of the paper's vehicles gets them (the lengths left out derived)."""
    return resolve_lengths(DecisionSettings(corridor=corridor), PAPER_GEOMETRY).corridor


CFG = _resolved(CorridorSettings(lookahead_m=35.0))
STRAIGHT = Route(np.array([[-200.0, 0.0], [400.0, 0.0]]))


def road(half_left=6.0, half_right=6.0, obstacles=(), left=True, right=True):
    walls = []
    if left:
        walls.append(Polyline(((-200.0, half_left), (400.0, half_left))))
    if right:
        walls.append(Polyline(((-200.0, -half_right), (400.0, -half_right))))
    return World(WorldSpec(boundaries=tuple(walls), obstacles=tuple(obstacles)))


def scan_of(world, pose, noise=0.0, seed=0, **spec):
    sensor = RangeSensor(RangeSensorSpec(noise_sigma_m=noise, **spec))
    return sensor.scan(np.asarray(pose, dtype=float), world, 0.0, np.random.default_rng(seed))


def gaps_at(world, pose, route=STRAIGHT, cfg=CFG, **kw):
    pose = np.asarray(pose, dtype=float)
    s, n, _ = route.project(pose[None, :2])
    return free_gaps(scan_of(world, pose, **kw), pose, route, float(s[0]), float(n[0]), cfg)


def test_straight_road_is_one_gap_of_its_width_less_the_sector_bias():
    gaps = gaps_at(road(), [0.0, 0.0, 0.0])
    assert len(gaps) == 1
    g = gaps[0]
    # each sector reports its nearest ray at its centre bearing, so a wall seen
    # at grazing incidence ahead looks nearer than it is (here ~0.85 m at 29 m),
    # never farther: the gap is the road less that bias, on the safe side
    assert 9.5 <= g.width <= 12.0
    assert -6.0 <= g.n_lo <= -4.75 and 4.75 <= g.n_hi <= 6.0
    assert not g.open_lo and not g.open_hi
    assert g.centre == pytest.approx(0.0, abs=0.3)


def test_gap_bounds_are_in_the_route_frame_whatever_the_leader_does():
    ref = gaps_at(road(), [0.0, 0.0, 0.0])[0]
    for pose in ([3.0, 0.5, 0.0], [10.0, -0.5, 0.1], [20.0, 0.3, -0.1]):
        gaps = gaps_at(road(), pose)
        assert len(gaps) == 1
        assert gaps[0].n_lo == pytest.approx(ref.n_lo, abs=0.6)
        assert gaps[0].n_hi == pytest.approx(ref.n_hi, abs=0.6)


def test_noisy_scans_keep_the_single_gap():
    for seed in range(10):
        gaps = gaps_at(road(), [0.0, 0.5, 0.05], noise=0.05, seed=seed)
        assert len(gaps) == 1 and 9.25 <= gaps[0].width <= 12.0


def test_obstacle_ahead_leaves_two_channels():
    box = Polyline(((20.0, -3.0), (25.0, -3.0), (25.0, 3.0), (20.0, 3.0)))
    gaps = gaps_at(road(20.0, 20.0, obstacles=(box,)), [0.0, 0.0, 0.0])
    assert len(gaps) == 2
    right, left = gaps  # sorted right to left
    assert right.n_hi < 0.0 < left.n_lo  # the obstacle's face is solid between sectors
    assert -4.0 <= right.n_hi <= -1.5 and 1.5 <= left.n_lo <= 4.0
    assert -20.0 <= right.n_lo <= -18.5 and 18.5 <= left.n_hi <= 20.0
    assert right.width > 14.0 and left.width > 14.0


def test_obstacle_beyond_the_lookahead_does_not_split():
    box = Polyline(((50.0, -3.0), (55.0, -3.0), (55.0, 3.0), (50.0, 3.0)))
    gaps = gaps_at(road(20.0, 20.0, obstacles=(box,)), [0.0, 0.0, 0.0])
    assert len(gaps) == 1 and gaps[0].n_lo < 0.0 < gaps[0].n_hi


def test_obstacle_corner_against_the_wall_keeps_the_channel():
    # a range step (obstacle corner, wall behind) never joins: the channel stays
    box = Polyline(((15.0, 1.0), (20.0, 1.0), (20.0, 4.0), (15.0, 4.0)))
    gaps = gaps_at(road(8.0, 8.0, obstacles=(box,)), [0.0, 0.0, 0.0])
    assert len(gaps) == 2
    right, left = gaps
    assert 0.5 <= right.n_hi <= 1.5 and 3.5 <= left.n_lo <= 4.25
    assert left.width > 2.5 and right.width > 7.0


def test_open_side_reaches_the_window_edge():
    gaps = gaps_at(road(left=False), [0.0, 0.0, 0.0])
    assert len(gaps) == 1
    g = gaps[0]
    assert g.open_hi and not g.open_lo
    assert g.n_hi == pytest.approx(CFG.max_lateral_m)
    assert -6.0 <= g.n_lo <= -4.75


def test_nothing_seen_is_one_open_window():
    empty = World(WorldSpec())
    gaps = gaps_at(empty, [5.0, 1.0, 0.3])
    assert len(gaps) == 1
    g = gaps[0]
    assert g.open_lo and g.open_hi
    assert g.n_lo == pytest.approx(1.0 - CFG.max_lateral_m) and g.n_hi == pytest.approx(1.0 + CFG.max_lateral_m)


def test_land_behind_a_wall_never_becomes_a_gap():
    # a side opening ahead lets rays through to the empty land behind the wall
    walls = (
        Polyline(((-200.0, 6.0), (12.0, 6.0))),
        Polyline(((24.0, 6.0), (400.0, 6.0))),
        Polyline(((-200.0, -6.0), (400.0, -6.0))),
    )
    gaps = gaps_at(World(WorldSpec(boundaries=walls)), [0.0, 0.0, 0.0])
    assert len(gaps) == 1
    assert gaps[0].n_hi <= 6.0 and gaps[0].n_lo >= -6.0
    assert not gaps[0].open_hi and not gaps[0].open_lo


def test_curved_road_along_a_curved_route_is_as_wide_as_a_straight_one():
    a = np.linspace(0.0, math.pi, 61)
    arc = lambda r: np.column_stack([r * np.cos(a), r * np.sin(a)])  # noqa: E731
    world = World(WorldSpec(boundaries=(Polyline(tuple(map(tuple, arc(94.0)))), Polyline(tuple(map(tuple, arc(106.0)))))))
    route = Route(arc(100.0))
    straight = gaps_at(road(), [0.0, 0.0, 0.0])[0]
    for ang in (0.8, 1.3, 2.0):
        pose = [100.0 * math.cos(ang), 100.0 * math.sin(ang), ang + math.pi / 2]
        gaps = gaps_at(world, pose, route=route)
        assert len(gaps) == 1
        assert gaps[0].width == pytest.approx(straight.width, abs=0.6)
        # n is positive to the left of the route (towards the arc's centre here)
        assert gaps[0].n_hi == pytest.approx(straight.n_hi, abs=0.6) and gaps[0].n_lo == pytest.approx(straight.n_lo, abs=0.6)


def test_narrow_field_of_view_scan():
    gaps = gaps_at(road(), [0.0, 0.0, 0.0], fov_deg=180.0, sectors=36)
    assert len(gaps) == 1 and 9.5 <= gaps[0].width <= 12.0


@st.composite
def random_scans(draw):
    n = draw(st.sampled_from([8, 36, 72]))
    full = draw(st.booleans())
    inc = 2.0 * math.pi / n if full else math.pi / n
    first = -math.pi if full else -math.pi / 2 + inc / 2
    vals = draw(st.lists(st.one_of(st.floats(0.0, 70.0), st.just(math.nan), st.just(math.inf)), min_size=n, max_size=n))
    scan = RangeScan(0.0, first, inc, np.array(vals, dtype=float), 0.2, 60.0)
    pose = np.array([draw(st.floats(-30.0, 30.0)), draw(st.floats(-10.0, 10.0)), draw(st.floats(-math.pi, math.pi))])
    return scan, pose


ROUTES = (STRAIGHT, Route(np.array([[-100.0, 0.0], [0.0, 0.0], [40.0, 20.0], [80.0, 0.0], [200.0, 5.0]])))


@given(random_scans(), st.sampled_from(ROUTES), st.floats(0.05, 1.0))
def test_gaps_are_disjoint_sorted_and_inside_the_window(sp, route, bin_m):
    scan, pose = sp
    cfg = _resolved(CorridorSettings(bin_m=bin_m, lookahead_m=35.0))
    s, n, _ = route.project(pose[None, :2])
    nl = float(n[0])
    gaps = free_gaps(scan, pose, route, float(s[0]), nl, cfg)
    lo_edge = nl - cfg.max_lateral_m
    nbins = math.ceil(2.0 * cfg.max_lateral_m / bin_m)
    hi_edge = lo_edge + nbins * bin_m
    prev_hi = -math.inf
    for g in gaps:
        assert g.width > 0.0
        assert g.n_lo >= prev_hi  # disjoint: bounds are the surfaces, so a lone return leaves two gaps touching at it
        assert lo_edge - 1e-9 <= g.n_lo and g.n_hi <= hi_edge + 1e-9
        assert not g.open_lo or abs(g.n_lo - lo_edge) < 1e-9  # open at the window's edge (a surface may sit on it too)
        assert not g.open_hi or abs(g.n_hi - hi_edge) < 1e-9
        prev_hi = g.n_hi


@given(random_scans(), st.sampled_from(ROUTES), st.floats(0.0, 20.0), st.floats(0.0, 20.0), st.floats(0.0, 3.0))
def test_windows_of_one_scan_at_once_are_each_window_alone(sp, route, behind, near, min_gap):
    """The perception's two windows (look-ahead, beside the leader) computed in
    one call are, bit for bit, the gaps of each window computed alone."""
    scan, pose = sp
    wide = _resolved(CorridorSettings(lookahead_m=35.0))
    narrow = dataclasses.replace(wide, lookahead_m=max(near, 0.1), behind_m=behind, near_ahead_m=near, min_gap_m=min_gap)
    s, n, _ = route.project(pose[None, :2])
    s, n = float(s[0]), float(n[0])
    surf = scan_surfaces(scan, pose, route, s, n, wide)
    together = gaps_of_surfaces(surf, n, (wide, narrow))
    assert together == [free_gaps(scan, pose, route, s, n, wide), free_gaps(scan, pose, route, s, n, narrow)]
    with pytest.raises(ValueError):
        gaps_of_surfaces(surf, n, (wide, dataclasses.replace(narrow, bin_m=0.5)))


def _project_reference(route: Route, q: np.ndarray):
    """Brute force: per point, (s, n) on every segment at the least distance (ties), extended ends."""
    out = []
    for x, y in q:
        cand = []
        for k in range(len(route.length)):
            ax, ay = route.a[k]
            ux, uy = route.u[k]
            t = (x - ax) * ux + (y - ay) * uy
            lo = -math.inf if k == 0 else 0.0
            hi = math.inf if k == len(route.length) - 1 else route.length[k]
            tc = min(max(t, lo), hi)
            d2 = (x - ax - tc * ux) ** 2 + (y - ay - tc * uy) ** 2
            cand.append((d2, route.s0[k] + tc, (x - ax) * -uy + (y - ay) * ux))
        d_min = min(c[0] for c in cand)
        out.append([(c[1], c[2]) for c in cand if c[0] <= d_min + 1e-9])
    return out


ZIGZAG = Route(np.column_stack([np.linspace(0.0, 300.0, 41), 8.0 * np.sin(np.linspace(0.0, 12.0, 41))]))
LOOP = Route(np.column_stack([50.0 * np.cos(np.linspace(0.0, 1.9 * math.pi, 50)), 50.0 * np.sin(np.linspace(0.0, 1.9 * math.pi, 50))]))


@given(
    st.sampled_from((STRAIGHT, ROUTES[1], ZIGZAG, LOOP)),
    st.lists(st.tuples(st.floats(-150.0, 350.0), st.floats(-80.0, 80.0)), min_size=1, max_size=80),
)
def test_project_matches_the_nearest_segment(route, pts):
    q = np.array(pts, dtype=float)
    s, n, k = route.project(q)
    assert s.shape == n.shape == k.shape == (len(q),)
    for i, ties in enumerate(_project_reference(route, q)):
        # beyond an outer corner (or at a circle's centre) segments tie: any one is right
        assert any(abs(s[i] - s_ref) < 1e-6 and abs(n[i] - n_ref) < 1e-6 for s_ref, n_ref in ties), (q[i], s[i], n[i], ties)
        assert 0 <= k[i] < len(route.length)


def test_project_of_one_point_and_heading_error():
    route = ROUTES[1]
    s, n, k = route.project(np.array([[20.0, 15.0]]))
    ((s_ref, n_ref),), = _project_reference(route, np.array([[20.0, 15.0]]))
    assert s[0] == pytest.approx(s_ref) and n[0] == pytest.approx(n_ref)
    s_e, n_e, err = route.heading_error(np.array([20.0, 15.0, 0.0]))
    assert s_e == pytest.approx(s[0]) and n_e == pytest.approx(n[0])
    assert err == pytest.approx(-math.atan2(20.0, 40.0))
    assert route.heading_at(-5.0) == pytest.approx(0.0) and route.heading_at(1e4) == pytest.approx(route.heading[-1])


@given(
    st.sampled_from((ROUTES[1], ZIGZAG, LOOP)),
    st.lists(st.tuples(st.sampled_from([0.0, -0.0, 7.5, -3.25, math.nan]), st.sampled_from([0.0, -0.0, 2.0, math.nan])), min_size=1, max_size=30),
)
def test_project_point_remembering_its_last_answer_answers_as_afresh(route, pts):
    """The kept last answer is the answer (repeats, signed zeros, NaN)."""
    for x, y in pts:
        got = route.project_point(x, y)
        fresh = Route(route.p).project_point(x, y)
        assert repr(got) == repr(fresh)


def test_a_leader_heading_into_its_channel_is_credited_the_drift_towards_it():
    """band_clearance with a drift: a block's corner overlaps the strip straight
    along the road 8 m ahead; the leader heads (0.2 rad) for its lane 1.5 m to the
    right, and along that path its strip passes beside the corner."""
    from fleetctl.core.corridor import band_clearance

    box = Polyline(((8.0, 0.5), (18.0, 0.5), (18.0, 12.0), (8.0, 12.0)))
    world = road(20.0, 20.0, obstacles=(box,))
    pose = np.array([0.0, 0.0, -0.2])
    scan = scan_of(world, pose, sectors=360)
    band = (-1.0, 1.0)  # the strip: 1 m either side of the leader
    s_now = float(STRAIGHT.project(pose[None, :2])[0][0])

    surf = scan_surfaces(scan, pose, STRAIGHT, s_now, 0.0, CFG)

    def clear(*drift):
        return band_clearance(surf, 0.0, *band, CFG, *drift)

    straight = clear()
    assert straight == pytest.approx(8.0, abs=0.3)
    towards = clear(math.tan(-0.2), -1.6)
    assert towards == math.inf  # 1.6 m right by the face: the strip's left edge at -0.6 < 0.5
    short = clear(math.tan(-0.2), -0.4)
    assert short == pytest.approx(8.0, abs=0.3)  # its lane only 0.4 m over: the strip still meets the corner
    away = clear(math.tan(0.2), -1.6)
    assert away == straight  # heading away from its lane: no credit
