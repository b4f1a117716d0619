"""A slot behind the leader read along its trail (core/trail.py): rigid on a
straight trail, on the leader's own path on a curve, still while it turns on the spot."""

import math

import numpy as np
import pytest

from hypothesis import given, settings, strategies as st

from fleetctl.core.control import ControllerGains, VehicleLimits
from fleetctl.core.follower import FollowerController
from fleetctl.core.interfaces import PoseEstimate
from fleetctl.core.messages import FormationCommand, VehicleState
from fleetctl.core.prediction import integrate_unicycle_one
from fleetctl.core.trail import MIN_SPAN_M, MIN_STEP_M, LeaderTrail, slots_along_path


def slot(trail, leader, lx, ly):
    """The slot (l_x*, l_y*) the trail gives a follower of ``leader`` (its rate left out)."""
    return trail.slot_and_rate(leader, 0.0, 0.0, lx, ly, 0.0, 0.0)[:2]


def world_point(leader, offset):
    x, y, th = leader
    return x + offset[0] * math.cos(th) - offset[1] * math.sin(th), y + offset[0] * math.sin(th) + offset[1] * math.cos(th)


def drive_arc(radius, arc_m, step_m=0.05):
    """A leader on a left-hand circle about (0, radius) from the origin, heading +x: its poses."""
    poses, s = [], 0.0
    while s <= arc_m + 1e-9:
        a = s / radius
        poses.append((radius * math.sin(a), radius * (1.0 - math.cos(a)), a))
        s += step_m
    return poses


@settings(max_examples=60, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(0.5, 30.0), st.floats(-10.0, 10.0), st.floats(0.05, 1.0))
def test_on_a_straight_trail_the_slot_is_rigid(heading, depth, ly, step):
    trail = LeaderTrail()
    c, s = math.cos(heading), math.sin(heading)
    d = 0.0
    while d < depth + 10.0:
        trail.add(d * c, d * s, heading)
        d += step
    here = (d * c, d * s, heading)
    lx2, ly2 = slot(trail, here, -depth, ly)
    assert math.isclose(lx2, -depth, abs_tol=1e-6) and math.isclose(ly2, ly, abs_tol=1e-6)


@settings(max_examples=60, deadline=None)
@given(st.floats(8.0, 80.0), st.floats(1.0, 20.0), st.floats(-3.0, 3.0))
def test_on_a_circle_the_slot_lies_on_the_leader_path(radius, depth, ly):
    """|l_x*| back along the arc, l_y* across it: (radius - l_y*) from the centre, |l_x*| of arc behind."""
    trail = LeaderTrail()
    poses = drive_arc(radius, depth + 15.0)
    for p in poses:
        trail.add(*p)
    here = poses[-1]
    px, py = world_point(here, slot(trail, here, -depth, ly))
    assert math.isclose(math.hypot(px, py - radius), radius - ly, abs_tol=0.02)
    back = here[2] - depth / radius  # the angle on the circle |l_x*| of arc back
    assert math.isclose(math.atan2(px, radius - py), back, abs_tol=0.02 / radius + 1e-3)
    # the rigid slot is on the tangent, about depth^2 / (2 radius) off the path: what the trail removes
    rx, ry = world_point(here, (-depth, 0.0))
    assert math.isclose(math.hypot(rx, ry - radius) - radius, math.hypot(radius, depth) - radius, rel_tol=1e-6)


def test_a_leader_turning_on_the_spot_leaves_its_column_standing():
    trail = LeaderTrail()
    for k in range(200):
        trail.add(0.1 * k, 0.0, 0.0)
    at = (19.9, 0.0)
    before = world_point((*at, 0.0), slot(trail, (*at, 0.0), -8.0, 0.0))
    for th in (0.3, 0.9, 1.6, -2.5):
        trail.add(*at, th)  # reported while standing: not a new point
        after = world_point((*at, th), slot(trail, (*at, th), -8.0, 0.0))
        assert math.dist(before, after) < 1e-9
    assert math.isclose(before[0], 11.9, abs_tol=1e-9)


def test_a_short_trail_reads_straight_back_from_its_first_pose():
    trail = LeaderTrail()
    trail.add(3.0, 4.0, 0.5)
    assert all(math.isclose(a, b, abs_tol=1e-12) for a, b in zip(slot(trail, (3.0, 4.0, 0.5), -6.0, 2.0), (-6.0, 2.0)))
    assert slot(trail, (9.0, 9.0, 1.0), 0.0, -5.0) == (0.0, -5.0)  # beside the leader: rigid
    assert slot(trail, (9.0, 9.0, 1.0), 2.5, 1.0) == (2.5, 1.0)  # ahead of it: rigid


def test_a_pose_that_is_no_place_is_not_a_point():
    trail = LeaderTrail()
    trail.add(0.0, 0.0, 0.0)
    for bad in ((math.nan, 1.0, 0.0), (1.0, math.inf, 0.0), (1.0, 1.0, math.nan)):
        trail.add(*bad)
    assert len(trail) == 1


def test_the_trail_keeps_only_what_the_deepest_slot_needs():
    trail = LeaderTrail()
    x = 0.0
    for _ in range(20000):
        x += 0.05
        trail.add(x, 0.0, 0.0)
        slot(trail, (x, 0.0, 0.0), -80.0, 0.0)
    kept = len(trail)
    assert 80.0 <= kept * MIN_STEP_M <= 2.0 * (80.0 + 5.0) + 1.0  # the span and its margin, dropped in slices of one span
    short = LeaderTrail()
    for k in range(20000):
        short.add(0.05 * k, 0.0, 0.0)
    assert len(short) * MIN_STEP_M <= 2.0 * MIN_SPAN_M + 1.0


def column_on_a_curve(slot_frame):
    """A leader on a 25 m circle, a follower 10 m behind it: the follower's worst distance off the leader's path."""
    limits = VehicleLimits(guide_offset_m=0.5, v_max_mps=5.0, w_max_radps=2.0)
    fc = FollowerController(ControllerGains(k1=1.0, k2=1.0, slot_frame=slot_frame), limits, leader_timeout_s=0.3)
    fc.on_slot(FormationCommand(0, 1, 0.0, 1, 0, -10.0, 0.0))
    radius, v, dt = 25.0, 1.5, 0.05
    lead = (0.0, 0.0, 0.0)
    own = (-10.5, 0.0, 0.0)  # its guide point on the slot, on the straight approach
    for k in range(int(12.0 / dt)):  # straight first
        lead = integrate_unicycle_one(*lead, v, 0.0, dt)
        own = _follow(fc, k * dt, lead, v, 0.0, own, dt)
    centre = (lead[0], lead[1] + radius)
    worst, t0 = 0.0, 12.0
    for k in range(int(40.0 / dt)):
        t = t0 + k * dt
        lead = integrate_unicycle_one(*lead, v, v / radius, dt)
        own = _follow(fc, t, lead, v, v / radius, own, dt)
        if k * dt > 10.0:  # the tail is on the circle too by then
            gx, gy = own[0] + 0.5 * math.cos(own[2]), own[1] + 0.5 * math.sin(own[2])
            worst = max(worst, abs(math.hypot(gx - centre[0], gy - centre[1]) - radius))
    return worst


def _follow(fc, t, lead, v, w, own, dt):
    fc.on_leader_state(VehicleState(0, int(t / dt) + 1, t, *lead, v, w))
    cmd = fc.step(t, PoseEstimate(t, *own, 0.0, 0.0))
    assert not cmd.stale
    return integrate_unicycle_one(*own, cmd.v, cmd.w, dt)


def test_a_column_follower_drives_in_its_leader_tracks_on_a_curve():
    """Rigid, 10 m back on a 25 m circle is on the tangent, sqrt(25^2 + 10^2) - 25 = 1.9 m off the path
    (outside it; inside where the leader leaves the curve); along the trail it is on the path."""
    assert column_on_a_curve("trail") < 0.1
    assert column_on_a_curve("rigid") > 1.5


def test_a_new_leader_starts_a_new_trail():
    fc = FollowerController(ControllerGains(), VehicleLimits(), leader_timeout_s=0.3)
    for k in range(50):
        fc.on_leader_state(VehicleState(0, k + 1, 0.1 * k, 0.5 * k, 0.0, 0.0, 5.0, 0.0))
    assert len(fc.trail) > 10
    fc.new_leader()
    assert fc.leader is None and len(fc.trail) == 0
    assert FollowerController(ControllerGains(slot_frame="rigid"), VehicleLimits()).trail is None


@settings(max_examples=40, deadline=None)
@given(st.floats(8.0, 80.0), st.floats(-20.0, 3.0), st.floats(-3.0, 3.0), st.floats(5.0, 40.0))
def test_the_metrics_read_the_recorded_path_as_the_follower_reads_its_trail(radius, lx, ly, arc):
    """slots_along_path (metrics, ground truth) and LeaderTrail.slot (the follower, live) agree."""
    poses = drive_arc(radius, arc, step_m=0.05)
    trail = LeaderTrail()
    for p in poses:
        trail.add(*p)
    live = slot(trail, poses[-1], lx, ly)
    bx, by = slots_along_path(np.array(poses), np.array([len(poses) - 1]), np.array([lx]), np.array([ly]))
    assert math.isclose(bx[0], live[0], abs_tol=0.01) and math.isclose(by[0], live[1], abs_tol=0.01)


def test_the_rate_is_the_slot_s_own_motion_in_the_leader_frame():
    """Fed forward, the rate must be d/dt of the slot the trail gives: checked against a finite
    difference where the leader has turned into a curve and the slot is still on the straight."""
    v, radius, dt = 2.0, 20.0, 0.01
    trail, lead, t = LeaderTrail(), (0.0, 0.0, 0.0), 0.0
    series = []
    while t < 18.0:
        w = 0.0 if t < 10.0 else v / radius
        lead = integrate_unicycle_one(*lead, v, w, dt)
        trail.add(*lead)
        t += dt
        if t > 12.0:
            series.append((trail.slot_and_rate(lead, v, w, -10.0, 1.5, 0.0, 0.0)))
    for a, b in zip(series[100:-100:50], series[101:-99:50]):
        fd = ((b[0] - a[0]) / dt, (b[1] - a[1]) / dt)
        assert math.isclose(a[2], fd[0], abs_tol=0.03) and math.isclose(a[3], fd[1], abs_tol=0.03)
    assert max(abs(r[3]) for r in series) > 0.2  # the check saw a moving slot
    # on the steady curve (the slot on the arc too) and on a straight trail the slot holds still in the leader's frame
    assert abs(series[-1][2]) < 0.02 and abs(series[-1][3]) < 0.02
    straight = LeaderTrail()
    for k in range(200):
        straight.add(0.1 * k, 0.0, 0.0)
    assert straight.slot_and_rate((19.9, 0.0, 0.0), v, 0.0, -8.0, 2.0, 0.0, 0.0)[2:] == (0.0, 0.0)


def test_a_moving_slot_moves_along_and_across_the_trail_there():
    trail = LeaderTrail()
    for p in drive_arc(15.0, 30.0):
        trail.add(*p)
    here = drive_arc(15.0, 30.0)[-1]
    lx, ly, rx, ry = trail.slot_and_rate(here, 0.0, 0.0, -10.0, 0.0, -0.5, 0.0)  # the slot dropping back
    delta = -10.0 / 15.0  # the trail's heading 10 m back, less the leader's
    assert math.isclose(rx, -0.5 * math.cos(delta), abs_tol=0.01) and math.isclose(ry, -0.5 * math.sin(delta), abs_tol=0.01)


def test_a_held_slot_is_read_where_the_vehicle_stands():
    """A hold freezes each follower's slot where it stands in the leader's frame: read along a
    bent trail that is another place, and two followers drove into each other (a leader killed
    during the narrowing's restore)."""
    def command(held):
        fc = FollowerController(ControllerGains(), VehicleLimits(), leader_timeout_s=0.3)
        for k, p in enumerate(drive_arc(15.0, 30.0)):
            fc.on_leader_state(VehicleState(0, k + 1, 0.01 * k, *p, 0.0, 0.0))
        fc.on_slot(FormationCommand(0, 1, 0.0, 1, 0, -8.0, 0.0, held=held))
        lead = fc.leader
        stand = world_point((lead.x, lead.y, lead.theta), (-8.0, 0.0))  # its guide point on the rigid slot
        own = PoseEstimate(lead.stamp_s, stand[0] - 0.5 * math.cos(lead.theta), stand[1] - 0.5 * math.sin(lead.theta), lead.theta, 0.0, 0.0)
        return fc.step(lead.stamp_s, own)
    assert abs(command(True).v) < 1e-9 and abs(command(True).w) < 1e-9  # it stays where it stands
    assert abs(command(False).v) + abs(command(False).w) > 0.1  # along the trail it would drive off


def test_a_leader_that_backs_up_starts_a_new_trail():
    """Its old track is ahead of the slot, not behind it: re-read, a slot 8 m back came out 2 m ahead."""
    trail = LeaderTrail()
    for k in range(100):
        trail.add(0.2 * k, 0.0, 0.0)
    for k in range(1, 26):
        trail.add(19.8 - 0.2 * k, 0.0, 0.0)  # backing up 5 m, heading still +x
    lx, ly = slot(trail, (14.8, 0.0, 0.0), -8.0, 0.0)
    assert math.isclose(lx, -8.0, abs_tol=1e-9) and math.isclose(ly, 0.0, abs_tol=1e-9)


def test_a_pivot_does_not_spike_the_fed_forward_rate():
    trail = LeaderTrail()
    for k in range(100):
        trail.add(0.1 * k, 0.0, 0.0)
    trail.add(9.9 + 0.21 * math.cos(1.0), 0.21 * math.sin(1.0), 1.0)  # a 1 rad pivot, then 0.21 m on
    _, _, rx, ry = trail.slot_and_rate((9.9 + 0.25 * math.cos(1.0), 0.25 * math.sin(1.0), 1.0), 1.0, 0.0, -0.1, 2.0, 0.0, 0.0)
    assert math.hypot(rx, ry) <= 3.0  # the point moves at most twice the leader's speed, plus the frame's turn


def test_points_back_are_the_slots_behind_read_along_the_trail():
    # the decision-maker checks slots against the walls where its followers
    # will read them: points_back plus l_y* across is slot_and_rate's point
    trail = LeaderTrail()
    for k in range(200):  # 20 m straight, then 0.05 rad/m to the left
        x = 0.1 * k
        trail.add(x, 0.0 if x <= 10.0 else 0.025 * (x - 10.0) ** 2, 0.0 if x <= 10.0 else math.atan(0.05 * (x - 10.0)))
    leader = (20.0, 2.5, math.atan(0.5))
    for depth, ly in ((1.0, 0.0), (6.0, 2.0), (14.0, -3.0), (80.0, 1.0)):
        px, py, th = trail.points_back(leader, np.array([depth]))[0]
        qx, qy, _, _ = trail.slot_and_rate(leader, 0.0, 0.0, -depth, ly, 0.0, 0.0)
        c, s = math.cos(leader[2]), math.sin(leader[2])
        world = (leader[0] + qx * c - qy * s, leader[1] + qx * s + qy * c)
        assert world == pytest.approx((px - ly * math.sin(th), py + ly * math.cos(th)), abs=1e-9)
    assert trail.points_back(leader, np.array([0.0]))[0] == pytest.approx(leader)
    empty = LeaderTrail()  # no trail yet: rigid, straight back along the heading
    assert empty.points_back((1.0, 2.0, math.pi / 2), np.array([3.0]))[0] == pytest.approx((1.0, -1.0, math.pi / 2))
