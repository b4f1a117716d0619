"""Lengths of the decision settings derived from the fleet's size (issue 9
item 3), the strip check that stops a fleet before what it cannot pass, and
how a stall is explained (item 2)."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from importlib import resources

import numpy as np
import pytest
from hypothesis import given, strategies as st

from fleetctl.brains import build_brain, build_pilot_factory
from fleetctl.core.corridor import CorridorSettings, band_clearance, free_gaps, scan_surfaces
from fleetctl.core.decision_settings import DERIVED, PAPER_GEOMETRY, DecisionSettings, FleetGeometry, is_resolved, resolve_lengths
from fleetctl.core.fleet import FormationChange
from fleetctl.core.frenet import Route
from fleetctl.core.mission import explain_block
from fleetctl.core.pilot import SubFleetPilot
from fleetctl.scenario import load_scenario, parse_scenario
from sim_backend.range_sensor import RangeSensor, RangeSensorSpec
from sim_backend.world import Polyline, World, WorldSpec

SMALL = FleetGeometry(vehicle_width_m=0.6, guide_offset_m=0.15, spacing_m=1.5, width_margin_m=0.15, sensor_range_m=15.0)


def _get(settings: DecisionSettings, table: str, key: str):
    return getattr(getattr(settings, table) if table else settings, key)


def test_paper_geometry_gives_the_lengths_once_tuned_for_it():
    s = resolve_lengths(DecisionSettings(), PAPER_GEOMETRY)
    assert is_resolved(s) and not is_resolved(DecisionSettings())
    assert (s.lane_min_width_m, s.obstacle_trigger_m) == (2.5, 30.0)
    c = s.corridor
    assert (c.lookahead_m, c.max_lateral_m, c.behind_m, c.join_min_m, c.min_gap_m) == (45.0, 45.0, 8.0, 0.5, 1.0)
    assert s.steering.deadband_m == pytest.approx(0.05)
    e = s.estimator
    assert (e.corridor_half_width_m, e.lookahead_m, e.cluster_min_gap_m, e.boundary_min_length_m) == (8.0, 40.0, 0.5, 5.0)
    # a stopped fleet must still see the channels beside the face it stopped at
    assert c.near_ahead_m < s.stop_margin_m


@given(st.floats(0.3, 4.0), st.floats(0.5, 8.0), st.floats(5.0, 100.0))
def test_derived_lengths_scale_with_the_fleet(width, spacing, sensor_range):
    g = FleetGeometry(width, 0.25 * width, spacing, 0.25 * width, sensor_range)
    k = 2.0
    big = FleetGeometry(k * width, 0.25 * k * width, k * spacing, 0.25 * k * width, k * sensor_range)
    small_s, big_s = resolve_lengths(DecisionSettings(), g), resolve_lengths(DecisionSettings(), big)
    for table, key in DERIVED:
        a, b = _get(small_s, table, key), _get(big_s, table, key)
        assert a > 0.0 and b == pytest.approx(k * a), (table, key)


def test_explicit_lengths_are_kept_and_resolving_twice_changes_nothing():
    given_ = DecisionSettings(lane_min_width_m=4.0, corridor=CorridorSettings(lookahead_m=20.0))
    s = resolve_lengths(given_, SMALL)
    assert s.lane_min_width_m == 4.0 and s.corridor.lookahead_m == 20.0
    assert s.corridor.bin_m == pytest.approx(0.6 / 16.0)  # the others derived
    assert resolve_lengths(s, PAPER_GEOMETRY) == s


def test_the_estimator_refuses_exactly_the_lengths_that_are_derived_for_it():
    from fleetctl.core.estimation import DERIVED_LENGTHS

    assert set(DERIVED_LENGTHS) == {key for table, key in DERIVED if table == "estimator"}


def test_an_estimator_with_lengths_not_resolved_is_refused():
    from fleetctl.core.estimation import RoadEstimator

    with pytest.raises(ValueError, match="corridor_half_width_m, lookahead_m, cluster_min_gap_m, boundary_min_length_m not resolved"):
        RoadEstimator(DecisionSettings().estimator)
    RoadEstimator(resolve_lengths(DecisionSettings(), SMALL).estimator)


def test_a_scenario_sub_table_overrides_only_the_lengths_it_names():
    table = tomllib.loads((resources.files("fleetctl.scenarios") / "narrowing.toml").read_text())
    table["decision"]["corridor"] = {"lookahead_m": 30.0}
    sc = parse_scenario(table, source="t")
    assert sc.decision.corridor.lookahead_m == 30.0 and sc.decision.corridor.bin_m is None
    brain = build_brain(sc)
    assert brain.s.corridor.lookahead_m == 30.0 and brain.s.corridor.bin_m == pytest.approx(0.125)
    assert brain.s.lane_min_width_m == pytest.approx(2.5)


def test_small_robot_layout_derives_small_lengths_in_brain_and_pilots():
    from pathlib import Path

    sc = load_scenario(str(Path(__file__).parent / "data" / "layouts" / "small-robots.toml"))
    brain = build_brain(sc)
    pilot = build_pilot_factory(sc)()
    for s in (brain.s, pilot.settings):
        assert s.lane_min_width_m == pytest.approx(0.75) and s.corridor.lookahead_m == pytest.approx(11.25)
        assert s.corridor.min_gap_m == pytest.approx(0.3) and s.stop_margin_m == pytest.approx(1.05)


# ------------------------------------------------------ the strip ahead
def _scan(world: World, pose, sectors: int = 72):
    spec = RangeSensorSpec(sectors=sectors, max_range_m=60.0, noise_sigma_m=0.0)
    return RangeSensor(spec).scan(np.asarray(pose, dtype=float), world, 0.0, np.random.default_rng(0))


def _cfg() -> CorridorSettings:
    return resolve_lengths(DecisionSettings(), PAPER_GEOMETRY).corridor


def test_blockage_is_the_face_in_the_strip_and_nothing_beside_it():
    route = Route([(-10.0, 0.0), (300.0, 0.0)])
    walls = (Polyline(((-10.0, -10.0), (300.0, -10.0))), Polyline(((-10.0, 10.0), (300.0, 10.0))))
    block = Polyline(((30.0, -4.0), (35.0, -4.0), (35.0, 4.0), (30.0, 4.0)))
    world = World(WorldSpec(boundaries=walls, obstacles=(block,)))
    scan = _scan(world, [0.0, 0.0, 0.0])
    s0 = route.project_point(0.0, 0.0)[0]  # 10 m: the route starts behind the leader
    assert band_clearance(scan_surfaces(scan, np.zeros(3), route, s0, 0.0, _cfg()), 0.0, -1.5, 1.5, _cfg()) == pytest.approx(30.0, abs=0.3)
    # the strip of a column in the channel beside the block: clear (the walls run alongside, outside it)
    assert band_clearance(scan_surfaces(scan, np.zeros(3), route, s0, 0.0, _cfg()), 0.0, 5.0, 8.0, _cfg()) == math.inf
    # a narrow strip between two sparse returns of the face still meets it (the face is joined)
    assert band_clearance(scan_surfaces(scan, np.zeros(3), route, s0, 0.0, _cfg()), 0.0, 1.0, 1.5, _cfg()) == pytest.approx(30.0, abs=0.3)


def test_a_4_m_channel_reads_within_a_bin_a_side():
    """Wall returns sit at their sector's steeper edge: a 4 m channel read 3.5 m
    (and the filtered lane 2.75 m) when they were placed at the sector centre."""
    route = Route([(-10.0, 0.0), (300.0, 0.0)])
    world = World(WorldSpec(boundaries=(Polyline(((-10.0, -2.0), (300.0, -2.0))), Polyline(((-10.0, 2.0), (300.0, 2.0))))))
    cfg = _cfg()
    for x in (0.0, 20.0, 40.0):
        pose = np.array([x, 0.0, 0.0])
        gaps = free_gaps(_scan(world, pose), pose, route, route.project_point(x, 0.0)[0], 0.0, cfg)
        assert len(gaps) == 1 and 4.0 - 2.0 * cfg.bin_m - 1e-9 <= gaps[0].width <= 4.0


def test_stop_cap_brakes_to_zero_at_the_stop_margin():
    pilot = SubFleetPilot(Route([(-10.0, 0.0), (300.0, 0.0)]), DecisionSettings(), PAPER_GEOMETRY)
    margin, a = pilot.settings.stop_margin_m, pilot.settings.steering.accel_mps2
    pilot.clear_ahead_m = math.inf
    assert pilot.stop_cap() == math.inf
    pilot.clear_ahead_m = margin
    assert pilot.stop_cap() == 0.0
    pilot.clear_ahead_m = margin + 10.0
    assert pilot.stop_cap() == pytest.approx(math.sqrt(2.0 * 0.8 * a * 10.0))


def test_a_column_keeps_only_the_margin_a_wider_shape_its_spacing():
    pilot = SubFleetPilot(Route([(-10.0, 0.0), (300.0, 0.0)]), DecisionSettings(), PAPER_GEOMETRY)
    assert pilot.lateral_keep((1.0, 1.0), 5.0) == PAPER_GEOMETRY.width_margin_m
    assert pilot.lateral_keep((6.0, 1.0), 5.0) == 5.0


# --------------------------------------------------------- explanations
def test_a_stall_after_a_declared_block_carries_its_reason():
    stall = {"t": 80.0, "where": {"x": 146.0, "y": 20.0, "progress": 0.49}, "why": "leader 0 moved less than 0.5 m in 10 s"}
    declared = FormationChange(78.5, "blocked", "column", "no passage fits: ...", {"widest_passage_m": 2.2, "needs_m": 3.0})
    out = explain_block(stall, [FormationChange(40.0, "reshape", "column", "x"), declared])
    assert out["why"] == "no passage fits: ..." and out["declared_t"] == 78.5
    assert out["where"]["x"] == 146.0 and out["where"]["needs_m"] == 3.0
    assert explain_block(stall, []) == stall and explain_block(None, [declared]) is None
