"""Unit and property tests of the decision layer's pieces: lane choice,
the lateral equilibrium and steering, the command smoother, the route frame."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleetctl.core.corridor import Gap
from fleetctl.core.frenet import Route
from fleetctl.core.influence import InfluenceSettings
from fleetctl.core.perception import choose_gap
from fleetctl.core.steering import CommandSmoother, SteeringSettings, lateral_target, steer


@given(st.floats(-20, 20), st.floats(-30, 0), st.floats(1, 40), st.floats(0.5, 12), st.floats(0.5, 12), st.floats(0, 6))
def test_lateral_target_keeps_footprint_inside_when_possible(n, lo, width, w_l, w_r, keep):
    hi = lo + width
    tgt = lateral_target(n, lo, hi, w_l, w_r, keep)
    if width >= w_l + w_r:  # the footprint fits: the target puts it inside the lane
        assert tgt - w_r >= lo - 1e-9 and tgt + w_l <= hi + 1e-9
    if width >= w_l + w_r + 2 * keep and lo + w_r + keep <= n <= hi - w_l - keep:
        assert tgt == n  # far enough from both boundaries: no influence, hold the line


def test_steer_turns_away_from_the_closer_boundary_and_slows_in_narrow_lanes():
    ist, st_ = InfluenceSettings(B=20.0, B1=20.0), SteeringSettings(deadband_m=0.05)
    tan = math.tan(math.radians(30))
    # lane [-3, 9]: the right boundary is closer to a 4 m-wide fleet at n = 0
    out = steer(0.0, 0.0, 0.0, -3.0, 9.0, 2.0, 2.0, 3.0, 2.0, 0.0, ist, st_, tan)
    assert out.w > 0.0 and out.n_target > 0.0 and out.alpha_r > out.alpha_l
    wide = steer(0.0, 0.0, 0.0, -40.0, 40.0, 2.0, 2.0, 3.0, 2.0, 0.0, ist, st_, tan)
    assert wide.alpha_l == wide.alpha_r == 0.0 and wide.v == 2.0 and wide.w == 0.0
    narrow = steer(0.0, 0.0, 0.0, -4.0, 4.0, 2.0, 2.0, 3.0, 2.0, 0.0, ist, st_, tan)
    assert ist.v_min <= narrow.v < 2.0


def test_steering_converges_without_overshoot():
    """Closed loop on a straight route: the lateral error decays monotonically."""
    ist, st_ = InfluenceSettings(B=20.0, B1=20.0), SteeringSettings(deadband_m=0.05)
    tan = math.tan(math.radians(30))
    n, psi, dt = 0.0, 0.0, 0.05
    errs = []
    for _ in range(1200):
        out = steer(n, psi, 0.0, -2.0, 14.0, 3.0, 3.0, 5.0, 2.0, 0.0, ist, st_, tan)
        psi += out.w * dt
        n += out.v * math.sin(psi) * dt
        errs.append(abs(out.n_target - n))
    errs = np.array(errs)
    assert errs[-1] < 0.06
    assert np.all(np.diff(errs) <= 1e-6 + 0.002)  # no overshoot beyond noise-free rounding


@given(st.lists(st.tuples(st.floats(0, 3), st.floats(-1, 1)), min_size=2, max_size=50))
def test_smoother_limits_acceleration(cmds):
    st_ = SteeringSettings(deadband_m=0.05)
    sm = CommandSmoother(st_)
    last_v = 0.0
    sm(0.0, 0.0, 0.05, 0.0, 0.0)
    for v, w in cmds:
        out_v, out_w = sm(v, w, 0.05, 0.0, 0.0)
        assert abs(out_v - last_v) <= st_.accel_mps2 * 0.05 + 1e-12
        last_v = out_v


@given(st.floats(0.5, 3.0), st.floats(0.0, 20.0))
def test_smoother_brakes_harder_only_to_stop_before_a_surface(v0, room):
    # a surface first seen nearer than accel_mps2 stops the leader in
    # (sweep seed 1, world 0154): braked at brake_mps2 down to the stop cap
    st_ = SteeringSettings(deadband_m=0.05)
    dt = 0.05
    sm = CommandSmoother(st_)
    sm(v0, 0.0, dt, v0, 0.0)
    v_stop = math.sqrt(2.0 * 0.8 * st_.accel_mps2 * room)
    out_v, _ = sm(v0, 0.0, dt, v0, 0.0, v_stop)
    assert out_v == pytest.approx(max(min(v0, v_stop), v0 - st_.brake_mps2 * dt))
    sm2 = CommandSmoother(st_)
    sm2(v0, 0.0, dt, v0, 0.0)
    assert sm2(0.0, 0.0, dt, v0, 0.0)[0] == pytest.approx(v0 - st_.accel_mps2 * dt)  # no surface: the usual rate


def test_choose_gap_by_side_and_preference():
    gaps = [Gap(-20, -6, True, False), Gap(-5, -4, False, False), Gap(3, 20, False, True)]
    assert choose_gap(gaps, 0.0, "left", 5.0).n_lo == 3
    assert choose_gap(gaps, 0.0, "right", 5.0).n_lo == -20  # the sliver at -5..-4 is no channel
    assert choose_gap(gaps, 10.0, None).n_lo == 3
    assert choose_gap(gaps, -4.5, None).n_lo == -5
    assert choose_gap([], 0.0, None) is None


def test_a_sub_fleet_never_takes_a_channel_across_its_place():
    """World 0075 of the seed-1 sweep: the right sub-fleet's own 7.4 m channel read
    narrower than its target for a scan; the wider left channel fits but lies
    wholly on the other side of its place (n = -3.5): it keeps its own."""
    gaps = [Gap(-16.4, -9.0, False, False), Gap(-2.0, 16.4, False, False)]
    assert choose_gap(gaps, -3.5, "right", 8.0).n_lo == -16.4
    assert choose_gap(gaps, -3.5, "right", 6.0).n_lo == -16.4  # it fits: outermost on its side
    # a place inside the left channel: both reach its right, the outermost that fits wins
    assert choose_gap(gaps, 0.0, "right", 8.0).n_lo == -2.0
    assert choose_gap(gaps, 0.0, "right", 6.0).n_lo == -16.4


def test_a_sub_fleet_takes_the_channel_on_its_side_that_holds_it_bare_before_one_across_its_place():
    """World 0026 of the seed-1 sweep: a column split 1 m beside the right
    channel's edge; the left sub-fleet needs 9.0 m (8.0 m bare), its own channel
    reads 8.9 m and the right channel, which reaches across its place, fits."""
    gaps = [Gap(-18.7, -4.7, False, False), Gap(9.8, 18.7, False, False)]
    assert choose_gap(gaps, -5.7, "left", 9.0, 8.0).n_lo == 9.8
    assert choose_gap(gaps, -5.7, "left", 9.0).n_lo == -18.7  # not told what holds it bare: what fits
    assert choose_gap(gaps, -5.7, "left", 9.0, 9.5).n_lo == -18.7  # its own side too narrow even bare
    assert choose_gap(gaps, -4.4, "right", 6.0, 5.0).n_lo == -18.7
    mirrored = [Gap(-18.7, -9.8, False, False), Gap(4.7, 18.7, False, False)]  # the same, for the right sub-fleet
    assert choose_gap(mirrored, 5.7, "right", 9.0, 8.0).n_lo == -18.7
    assert choose_gap(mirrored, 5.7, "right", 9.0).n_lo == 4.7
    # a sliver on its own side is no channel: past the obstacle, the road it is in
    road = [Gap(-22.0, -19.5, False, False), Gap(-19.0, 19.0, False, False)]
    assert choose_gap(road, -4.4, "right", 6.0, 5.0).n_lo == -19.0


def test_a_split_sub_fleet_keeps_the_channel_it_took_when_it_reads_narrow():
    """LeaderPerception re-chooses by side only when the side changes; after that
    the gap overlapping the last one is the lane, even when another fits better."""
    from fleetctl.core.decision_settings import PAPER_GEOMETRY, DecisionSettings, resolve_lengths
    from fleetctl.core.perception import LeaderPerception

    settings = resolve_lengths(DecisionSettings(), PAPER_GEOMETRY)
    p = LeaderPerception(Route(np.array([[0.0, 0.0], [100.0, 0.0]])), settings.corridor, settings.estimator)
    assert p._own_channel() is None  # nothing taken yet
    p._chosen = Gap(-16.4, -9.0, False, False)
    p.gaps = [Gap(-16.0, -9.5, False, False), Gap(-8.0, 16.4, False, False)]
    assert p._own_channel().n_lo == -16.0
    p.gaps = [Gap(-8.0, 16.4, False, False)]  # its channel is gone from the scan: no overlap, chosen afresh
    assert p._own_channel() is None


@given(st.floats(-50, 150), st.floats(-30, 30))
def test_route_frame_round_trip_on_a_bend(s, n):
    route = Route(np.array([[0.0, 0.0], [50.0, 0.0], [100.0, 50.0]]))
    # a point built from (s, n) on the first segment projects back to (s, n)
    if 0.0 <= s <= 45.0 and abs(n) < 5.0:
        ps, pn, _ = route.project(np.array([[s, n]]))
        assert abs(ps[0] - s) < 1e-9 and abs(pn[0] - n) < 1e-9
    x = np.array([[s, n]])
    ps, pn, _ = route.project(x)
    assert np.isfinite(ps[0]) and np.isfinite(pn[0])


# ------------------------------------------------ deep formations (sweep fixes)
def _paper_brain():
    from fleetctl.core.decision import DecisionBrain
    from fleetctl.core.decision_settings import PAPER_GEOMETRY, DecisionSettings
    from fleetctl.core.formations import FormationLibrary, paper_library_path
    from fleetctl.settings import load_toml

    lib = FormationLibrary.from_table(load_toml(paper_library_path()), source="paper")
    return DecisionBrain(lib, Route(np.array([[0.0, 0.0], [500.0, 0.0]])), DecisionSettings(), PAPER_GEOMETRY), lib


def test_a_column_runs_at_its_smallest_spacing_and_is_not_rescaled():
    """A column's width does not depend on its spacing; its depth does (and with
    it the time it takes to pass and fold out): it is entered at min_spacing and stays there
    while the width it is given moves about."""
    brain, lib = _paper_brain()
    g = brain.groups[0]
    changes = brain._formation_change(0.0, g, 4.0)  # only the column fits 4 m
    column = lib.get("column")
    assert [c.kind for c in changes] == ["reshape"] and g.formation == "column"
    assert g.spacing == column.min_spacing
    assert brain.target[:, 0].min() == -4 * column.min_spacing  # 12 m deep, not 20
    for i, width in enumerate((4.5, 4.2, 4.8, 4.1)):
        assert brain._formation_change(20.0 + i, g, width) == [] and g.spacing == column.min_spacing


def test_a_sub_fleet_ahead_of_its_place_waits_and_one_behind_catches_up_bounded():
    """While split: a lagging sub-fleet drives at most catch_up_mps faster; one far
    ahead of its place (its partner stalled) eases off to a stop instead of
    driving on alone (sweep seed 1, world 0109: one ran past the mission's end)."""
    from fleetctl.core.decision_settings import PAPER_GEOMETRY, DecisionSettings
    from fleetctl.core.interfaces import RangeScan
    from fleetctl.core.pilot import SubFleetPilot

    settings = DecisionSettings()
    bearings = np.radians(np.arange(-180, 180, 5))

    def speed(gap_m: float, half_road_m: float = 10.0) -> float:
        ranges = np.where(np.abs(np.abs(bearings) - np.pi / 2) < 0.05, half_road_m, np.nan)  # nothing ahead
        pilot = SubFleetPilot(Route(np.array([[-10.0, 0.0], [500.0, 0.0]])), settings, PAPER_GEOMETRY)
        pose, fp = np.array([0.0, 0.0, 0.0]), (1.0, 1.0)
        v = settings.cruise_speed_mps
        for k in range(200):  # 10 s: the smoother's ramps settle
            pilot.sense(RangeScan(0.05 * k, -math.pi, math.radians(5), ranges, 0.1, 60.0), pose, fp, None, 0.0, 3.0)
            v, _ = pilot.command(pose, (v, 0.0), 0.05, fp, 5.0, gap_m, spacing_floor_m=5.0)
        return v

    v0, up, gain = settings.cruise_speed_mps, settings.catch_up_mps, settings.catch_up_gain
    assert speed(0.0) == pytest.approx(v0, abs=0.05)
    assert speed(50.0) == pytest.approx(v0 + up, abs=0.05)  # behind: bounded catch-up
    assert speed(-1.0) == pytest.approx(v0 - gain, abs=0.05)  # a little ahead: eases off
    assert speed(-50.0) == pytest.approx(0.0, abs=1e-6)  # far ahead: it waits
    # squeezed in a 2.8 m road: ahead of its place it is held to v0 + gain * gap, not slowed
    # twice (the headway cap asks a speed: a sub-leader told to match the leader's
    # 1.1 m/s, its steering already slowed, crawled at 0.4 m/s: sweep seed 1, 0026)
    slow = speed(0.0, 1.4)
    assert 0.0 < slow < v0 - 2.0 * gain
    assert speed(-2.0, 1.4) == pytest.approx(slow, abs=0.01)
    assert speed(-(v0 - 0.5 * slow) / gain, 1.4) == pytest.approx(0.5 * slow, abs=0.01)


def test_a_slow_leader_turns_no_faster_than_its_followers_beside_it_can_follow():
    """spread_cap: a follower l metres beside a leader turning at w drives l * w
    faster or slower than it; a stopped leader with a follower 11 m out may turn
    only at 0.1 / 11 rad/s (it swung that follower into a wall at 0.03)."""
    from fleetctl.core.decision_settings import PAPER_GEOMETRY, DecisionSettings
    from fleetctl.core.pilot import SPREAD_CAP_SPEED_MPS, SPREAD_TURN_SLACK_MPS, SubFleetPilot

    pilot = SubFleetPilot(Route(np.array([[0.0, 0.0], [500.0, 0.0]])), DecisionSettings(), PAPER_GEOMETRY)
    half = 0.5 * PAPER_GEOMETRY.vehicle_width_m
    wide = (11.0 + half, half)  # a follower 11 m to the left
    assert pilot.spread_cap(wide, 0.0, 0.0) == pytest.approx(SPREAD_TURN_SLACK_MPS / 11.0)
    assert pilot.spread_cap(wide, 0.0, 0.3) == pytest.approx((0.3 + SPREAD_TURN_SLACK_MPS) / 11.0)
    assert pilot.spread_cap(wide, 0.0, SPREAD_CAP_SPEED_MPS) == math.inf  # at speed: the steering's own limits
    assert pilot.spread_cap((half, half), 0.0, 0.0) == math.inf  # alone: nobody beside or behind
    assert pilot.spread_cap((half, half), 10.0, 0.0) == pytest.approx(SPREAD_TURN_SLACK_MPS / 10.0)  # a column's tail 10 m behind


def test_the_remaining_path_of_a_staged_change_adds_its_stages():
    """remaining_path_m: each stage as long as its longest remaining path, stages one after another."""
    from fleetctl.core.formations import SlotTransition, remaining_path_m

    start = np.array([[0.0, -4.0], [0.0, 4.0], [0.0, -8.0]])
    target = np.array([[-4.0, 0.0], [-8.0, 0.0], [-12.0, 0.0]])
    tr = SlotTransition(start=start, target=target, stages=((0,), (1, 2)), path="x_then_y")
    assert remaining_path_m(start, tr) == pytest.approx(8.0 + max(8.0 + 4.0, 12.0 + 8.0))
    assert remaining_path_m(target, tr) == 0.0


def test_a_sub_leader_behind_another_sub_fleet_in_its_strip_keeps_its_distance():
    """_headway_capped: split from a column, sub-leader 1 stands 3 m behind the
    leader in its strip and is told to close the 3 m to its base place beside
    it; until it has moved aside it keeps min_spacing_m and the leader's speed
    (sweep seed 1, world 0193: it drove into the leader's back)."""
    from fleetctl.core.decision import SubFleet

    brain, lib = _paper_brain()
    brain.groups = [SubFleet(0, [3, 4], "split", 5.0, "left", brain.groups[0].pilot, 0.0),
                    SubFleet(1, [2], "split", 5.0, "right", brain.groups[0].pilot, 0.0)]
    v0, gain, keep = brain.s.cruise_speed_mps, brain.s.catch_up_gain, lib.spec.min_spacing_m
    speeds = np.full((5, 2), [v0, 0.0])
    far = [100.0, 50.0, 0.0]

    def told(leader_1_at, leader_speed=v0, leader_1_speed=v0):
        poses = np.array([[50.0, 0.0, 0.0], leader_1_at, far, far, far], dtype=float)
        speeds[0, 0], speeds[1, 0] = leader_speed, leader_1_speed
        gaps = {1: 3.0, 0: -3.0}
        return brain._headway_capped(gaps, poses, speeds)

    behind = [47.0, 0.0, 0.0]
    assert told(behind)[1] == pytest.approx(3.0 - keep)  # closes only to min_spacing_m
    assert told(behind, 0.0)[1] == pytest.approx(-v0 / gain + 3.0 - keep)  # the leader stopped: so does it
    assert told([47.0, -6.0, 0.0])[1] == 3.0  # moved aside: it closes the gap
    # the leader, behind a stopped sub-leader 1 in its strip, stops short of it too
    assert told([55.0, 0.0, 0.0], leader_1_speed=0.0)[0] == pytest.approx(-v0 / gain + 5.0 - keep)


def test_a_column_restores_only_once_its_slots_read_along_the_trail_fit_the_lane():
    """_fits_here: the slots behind the leader are read along its trail, so a
    column whose leader came back 8 m from a channel a moment ago would spread
    its rear followers across the trail where the leader was, past the wall
    (sweep seed 1, 0074 and 0196: a follower touched it).  The restore waits
    until the straight way to the base formation lies inside the lane there."""
    from fleetctl.core.perception import Lane

    def column_brain(trail_n):
        brain, lib = _paper_brain()
        g = brain.groups[0]
        brain._formation_change(0.0, g, 4.0)  # into the column, 12 m deep
        brain.slots, brain.tr = brain.target.copy(), None
        for k in range(400):  # 40 m of trail, lateral offset trail_n(x) (straight heading: small slopes)
            x = 0.1 * k
            brain.trail.add(x, trail_n(x), 0.0)
        brain.poses = np.zeros((lib.spec.vehicles, 3))
        brain.poses[0] = (40.0, trail_n(40.0), 0.0)
        g.pilot.perception.lane = Lane(-12.2, 12.2, 0.0)
        g.pilot.telemetry = {"n": trail_n(40.0)}
        return brain, g, lib.get("line_abreast")

    brain, g, base = column_brain(lambda x: 0.0)
    assert brain._fits_here(g, base, base.spec.spacing)  # 11 m a side around a straight trail, 12.2 m of lane
    # the leader was 9 m left until a metre ago, the column's rear still there:
    # follower 4, 12 m back, on its straight way to 10 m left, passes 11.5 m left of the route
    brain, g, base = column_brain(lambda x: 9.0 if x < 39.0 else 9.0 * (40.0 - x))
    assert not brain._fits_here(g, base, base.spec.spacing)  # its leader standing: the trail stays where it is
    # driving on at 2 m/s, the leader lays new trail under the rear slots before they spread
    brain.lead_speed = 2.0
    assert brain._fits_here(g, base, base.spec.spacing)
    g.pilot.clear_ahead_m = brain.s.stop_margin_m  # unless it must stop where it is (_change_cap holds it)
    assert not brain._fits_here(g, base, base.spec.spacing)


def test_a_fleet_settled_at_eq31s_spacing_is_no_longer_squeezed():
    """_settled: eq. 31 (factors with l_0 = w + spacing) asks no step smaller
    than the spacing the fleet holds and no change is under way; the pilot then
    slows it only inside the library's margin (squeeze_keep).  A fleet the walls
    press further, or one changing formation, is still squeezed."""
    from fleetctl.core.perception import Lane

    brain, lib = _paper_brain()
    g = brain.groups[0]
    g.pilot.telemetry = {"n": 0.0, "alpha_l": 0.0, "alpha_r": 0.0}
    base = lib.get("line_abreast")

    def settled_in(lane_width: float, spacing: float) -> bool:
        g.spacing = spacing
        g.pilot.perception.lane = Lane(-lane_width / 2, lane_width / 2, 0.0)
        return brain._settled(g)

    assert settled_in(60.0, base.spec.spacing)  # nothing near: nothing to squeeze
    # 5.0 m spacing, 22 m wide, in a 25 m lane: eq. 31 asks a good deal less
    assert not settled_in(25.0, base.spec.spacing)
    # at the spacing eq. 31 gives for that lane (its fixed point, narrower walls pressing less), it holds
    from fleetctl.core.influence import dynamic_spacing

    def asked(spacing):
        return dynamic_spacing(base.max_spacing, *g.pilot.factors_at(base.half_widths(spacing), spacing, False), brain.C,
                               base.min_spacing, brain.s.influence.spacing_rule)

    lo, hi = base.min_spacing, base.spec.spacing
    for _ in range(40):  # bisection: what eq. 31 asks falls as the spacing (and the width) grows
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if asked(mid) > mid else (lo, mid)
    spacing = lo
    assert base.min_spacing < spacing < base.spec.spacing - 0.5
    assert settled_in(25.0, spacing)
    brain.tr = brain.lib.transition("line_abreast", spacing, "narrowed", 3.0)  # a change under way
    assert not settled_in(25.0, spacing)


def test_room_made_for_a_widening_no_longer_asked_for_is_given_back():
    """make_room steers the leader with a wider footprint while a widening waits
    for room; once the lane no longer admits it, the footprint is the
    formation's own again (left set, a column in a 3.5 m channel was steered as
    6.4 m wide and crawled at v_min: sweep seed 1, 0157)."""
    brain, lib = _paper_brain()
    g = brain.groups[0]
    brain._formation_change(0.0, g, 4.0)  # into the column
    brain.slots, brain.tr = brain.target.copy(), None
    g.make_room = lib.get("narrowed").half_widths(3.0)  # a widening that was waiting for room
    assert brain._formation_change(30.0, g, 3.5) == [] and g.formation == "column"
    assert g.make_room is None


def test_slots_move_back_no_faster_than_a_moving_leader_drives():
    """_back_bound: a slot moves back at most at its leader's speed while the
    leader drives on (a follower may not reverse), unbounded once it stands
    (else a change needing slots behind never ends where the leader waits for it)."""
    from fleetctl.core.decision import STANDING_MPS

    brain, lib = _paper_brain()
    n = lib.spec.vehicles
    speeds = np.zeros((n, 2))
    speeds[0, 0] = 0.6
    assert np.allclose(brain._back_bound(speeds)[1:], 0.6)
    speeds[0, 0] = 0.5 * STANDING_MPS
    assert np.isinf(brain._back_bound(speeds)[1:]).all()


def test_a_fleet_that_fits_one_channel_as_it_is_takes_it_whole_instead_of_splitting():
    """_maybe_split: a column standing 3 cm across the right channel's edge is
    "in the way" of the obstacle, but it fits that 14 m channel as it is; split,
    its left sub-fleet had 20 m to cross to a channel it reached only at the
    obstacle's face (sweep seed 1, 0026).  A line abreast that fits neither splits."""
    from fleetctl.core.corridor import Gap
    from fleetctl.core.decision import SPLIT_CONFIRM_S
    from fleetctl.core.perception import CHANNEL_CONFIRM_SCANS, Lane

    def splits(formation: str) -> bool:
        brain, lib = _paper_brain()
        g = brain.groups[0]
        if formation != g.formation:
            brain._formation_change(0.0, g, 4.0)  # into the column
            brain.slots, brain.tr = brain.target.copy(), None
        p = g.pilot.perception
        p.lane = Lane(-18.7, -4.7, 0.0)
        p.gaps = [Gap(-18.7, -4.7, False, False), Gap(2.0, 18.7, False, False)]  # 14.0 / 16.7 m: the split fits
        poses = np.zeros((lib.spec.vehicles, 3))
        poses[0] = (40.0, -5.67, 0.0)
        for k in range(CHANNEL_CONFIRM_SCANS + int(2.0 * SPLIT_CONFIRM_S / 0.1)):
            p.counters["scans"] += 1
            change = brain._maybe_split(0.1 * k, g, poses)
            if change is not None:
                assert change.kind == "split" and 0.1 * k >= SPLIT_CONFIRM_S  # confirmed over SPLIT_CONFIRM_S
                return True
        return False

    assert not splits("column")
    assert splits("line_abreast")


def test_a_leader_held_slow_by_the_decision_maker_turns_as_slowly_as_its_speed_allows():
    """command(speed_cap_mps=...): the decision-maker's cap (a change to finish
    before the stop point) is applied before the turn is bounded by the speed
    (spread_cap).  Capped after, a leader held to 0.3 m/s on a bend turned as if
    at 2 m/s; its followers 20 m to each side would have had to reverse, stood,
    and were left behind (sweep seed 1, 0034)."""
    from fleetctl.core.decision_settings import PAPER_GEOMETRY, DecisionSettings
    from fleetctl.core.interfaces import RangeScan
    from fleetctl.core.pilot import SPREAD_TURN_SLACK_MPS, SubFleetPilot

    settings = DecisionSettings()
    route = Route(np.array([[-10.0, 0.0], [10.0, 0.0], [60.0, 40.0]]))  # bends left 39 degrees at x = 10
    bearings = np.radians(np.arange(-180, 180, 5))
    ranges = np.where(np.abs(np.abs(bearings) - np.pi / 2) < 0.05, 25.0, np.nan)
    wide = (20.0 + 1.0, 20.0 + 1.0)  # followers 20 m to each side
    for cap, bounded in ((0.3, True), (math.inf, False)):
        pilot = SubFleetPilot(route, settings, PAPER_GEOMETRY)
        pose, v, w, turns = np.array([8.0, 0.0, 0.0]), 0.3, 0.0, []
        for k in range(100):
            pilot.sense(RangeScan(0.05 * k, -math.pi, math.radians(5), ranges, 0.1, 60.0), pose, wide, None, 0.0, 3.0)
            v, w = pilot.command(pose, (v, w), 0.05, wide, 5.0, 0.0, speed_cap_mps=cap)
            turns.append(abs(w))
        limit = (0.3 + SPREAD_TURN_SLACK_MPS) / 20.0
        assert (max(turns) <= limit + 1e-9) == bounded, (max(turns), limit)


def test_a_blocked_fleet_keeps_its_margin_clear_ahead_and_stops_before_a_channel_it_only_squeezes_into():
    """_strip: a blocked fleet's stop strip carries the library's margin.  A blocked
    column's 2.5 m strip (footprint plus half the margin) fitted a 2.9 m channel
    its 3.0 m fit width did not, and it crept 30 m into it 0.3 m from the walls
    (sweep seed 1, 0082)."""
    from sim_backend.range_sensor import RangeSensor, RangeSensorSpec
    from sim_backend.world import Polyline, World, WorldSpec

    brain, lib = _paper_brain()
    g = brain.groups[0]
    brain._formation_change(0.0, g, 4.0)  # the column
    brain.slots, brain.tr = brain.target.copy(), None
    assert brain._strip(g) == brain._footprint(g)
    g.blocked = True
    pad = 0.5 * lib.spec.width_margin_m
    assert brain._strip(g) == pytest.approx(tuple(w + pad for w in brain._footprint(g)))

    half = 1.45  # a 2.9 m channel from x = 30: the column (2 m, 0.5 m margins) needs 3.0 m
    world = World(WorldSpec(boundaries=(Polyline(((-50.0, 7.0), (30.0, 7.0), (30.0, half), (200.0, half))),
                                        Polyline(((-50.0, -7.0), (30.0, -7.0), (30.0, -half), (200.0, -half))))))
    pose = np.array([20.0, 0.0, 0.0])  # 10 m before it: nearer, the sectors read the channel its true width
    scan = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0)).scan(pose, world, 0.0, np.random.default_rng(0))
    clear = {}
    for blocked in (False, True):
        g.blocked = blocked
        g.pilot.sense(scan, pose, brain._strip(g), None, 0.0, brain._fit_width(g))
        clear[blocked] = g.pilot.clear_ahead_m
    assert clear[False] == math.inf  # the strip fits the channel: nothing to stop for
    assert 10.0 <= clear[True] <= 13.0  # the channel's mouth, 10 m ahead (12.4 m as the 5-degree sectors place its walls)


@pytest.mark.parametrize("upper, lower, expect", [(1.5, -6.5, -0.5), (1.3, -1.3, 0.0), (0.9, -1.9, -0.5)])
def test_a_column_with_room_keeps_twice_the_margin_off_the_nearer_bound(upper, lower, expect):  # (lanes: 8 m, 2.6 m, 2.8 m)
    """The lateral equilibrium keeps up to 2 x width_margin_m off the nearer bound
    where the lane has room, else centres: held at the margin (the factors' d),
    a column in a 9.1 m channel crept through at 0.3 m/s, the noisy bound of the
    obstacle beside it slowing it and entering its strip (sweep seed 1, 0074)."""
    from fleetctl.core.decision_settings import PAPER_GEOMETRY, DecisionSettings
    from fleetctl.core.pilot import SubFleetPilot
    from sim_backend.range_sensor import RangeSensor, RangeSensorSpec
    from sim_backend.world import Polyline, World, WorldSpec

    world = World(WorldSpec(boundaries=(Polyline(((-100.0, upper), (300.0, upper))), Polyline(((-100.0, lower), (300.0, lower))))))
    settings = DecisionSettings()
    pilot = SubFleetPilot(Route(np.array([[-100.0, 0.0], [300.0, 0.0]])), settings, PAPER_GEOMETRY)
    pose, fp = np.array([0.0, expect, 0.0]), (1.0, 1.0)  # a column of the paper's 2 m vehicles
    scan = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0)).scan(pose, world, 0.0, np.random.default_rng(0))
    pilot.sense(scan, pose, fp, None, 0.0, 3.0)
    pilot.command(pose, (settings.cruise_speed_mps, 0.0), 0.05, fp, 3.0, 0.0, spacing_floor_m=3.0)
    assert pilot.telemetry["n_target"] == pytest.approx(expect, abs=0.06)
    if upper - lower - 2.0 >= 4.0 * 0.5:  # room for twice the margin a side: nothing slows it
        assert pilot.telemetry["alpha_l"] == 0.0 and pilot.telemetry["alpha_r"] == 0.0


def test_a_leader_standing_before_a_face_heads_as_steeply_as_its_lane_needs():
    """_steeper_turn: the heading asked for is the one that covers the lateral move
    before the stop point (up to MAX_STEEP_HEADING_DEG), not only its cap: steer's
    atan2(k e, v) with the usual gain asked for 35 degrees, and a column standing
    4.4 m before a block's face, its channel 9.5 m to the right, pointed 34 degrees
    off the road and stood there for good (sweep seed 1, 0034)."""
    from fleetctl.core.decision_settings import PAPER_GEOMETRY, DecisionSettings, resolve_lengths
    from fleetctl.core.influence import InfluenceSettings
    from fleetctl.core.pilot import MAX_STEEP_HEADING_DEG, SubFleetPilot

    settings = resolve_lengths(DecisionSettings(), PAPER_GEOMETRY)
    pilot = SubFleetPilot(Route(np.array([[-10.0, 0.0], [500.0, 0.0]])), settings, PAPER_GEOMETRY)
    pilot.clear_ahead_m = settings.stop_margin_m  # standing at its stop point
    for err, room in ((-9.5, 0.0), (-9.5, 8.0), (6.0, 12.0)):
        pilot.clear_ahead_m = settings.stop_margin_m + room
        st_ = pilot._steeper_turn(err, 0.0)
        want = min(math.degrees(math.atan2(1.3 * abs(err), max(room, 1.0))), MAX_STEEP_HEADING_DEG)
        def turn(heading_deg: float) -> float:  # w at that heading off the route (no route turn)
            return steer(0.0, math.radians(heading_deg), 0.0, -50.0, 50.0, 1.0, 1.0, 0.5, settings.cruise_speed_mps, 0.0,
                         InfluenceSettings(), st_, 1.0, err).w

        at = math.copysign(want, err)
        assert abs(turn(at)) < 1e-9, (err, room)  # held there: the heading asked for
        assert turn(at - math.copysign(5.0, err)) * err > 0.0  # short of it: turns on towards the lane
    assert MAX_STEEP_HEADING_DEG > 60.0  # 0034's channel needed 64 degrees
