"""WreckGuard: a silent vehicle in a moving vehicle's path within its stopping distance."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, strategies as st

from fleetctl.core.wrecks import WreckGuard

GUARD = WreckGuard(radius_m=1.0, decel_mps2=2.0, margin_m=0.5, reaction_s=0.5)


def _one(x, y, th, v):
    return np.array([[x, y, th]]), np.array([[v, 0.0]])


def test_stopping_distance_is_reaction_plus_braking_plus_margin():
    assert math.isclose(GUARD.stopping_distance(2.0), 1.0 + 1.0 + 0.5)
    assert GUARD.stopping_distance(-1.0) == GUARD.margin_m


def test_a_wreck_ahead_in_the_lane_within_reach_is_a_hazard_and_the_nearest_is_named():
    poses, speeds = _one(0.0, 0.0, 0.0, 2.0)  # stopping distance 2.5 m; footprints touch at 2 m
    assert GUARD.hazard(poses, speeds, {7: (4.4, 0.3), 8: (4.0, -1.0)})[:2] == (0, 8)
    assert GUARD.hazard(poses, speeds, {7: (4.6, 0.0)}) is None  # 2.6 m of gap: not yet
    assert GUARD.hazard(poses, speeds, {7: (3.0, 2.6)}) is None  # beside, with room
    assert GUARD.hazard(poses, speeds, {7: (-3.0, 0.0)}) is None  # behind


def test_unknown_poses_and_the_wreck_itself_are_skipped():
    poses = np.array([[np.nan, np.nan, np.nan], [0.0, 0.0, 0.0]])
    speeds = np.array([[np.nan, np.nan], [0.0, 0.0]])
    vehicle, wreck, gap = GUARD.hazard(poses, speeds, {0: (2.2, 0.0)})
    assert (vehicle, wreck) == (1, 0) and math.isclose(gap, 0.2)
    assert GUARD.hazard(poses, speeds, {1: (0.0, 0.0)}) is None


@given(st.floats(-math.pi, math.pi), st.floats(0.0, 5.0), st.floats(-30.0, 30.0), st.floats(-30.0, 30.0))
def test_the_hazard_does_not_depend_on_where_the_world_is_turned(heading, speed, wx, wy):
    """The same scene rotated about the vehicle gives the same answer."""
    poses, speeds = _one(0.0, 0.0, 0.0, speed)
    base = GUARD.hazard(poses, speeds, {1: (wx, wy)})
    c, s = math.cos(heading), math.sin(heading)
    turned = GUARD.hazard(np.array([[0.0, 0.0, heading]]), speeds, {1: (c * wx - s * wy, s * wx + c * wy)})
    if base is None or turned is None:
        # only a scene right on an edge may flip
        along, across = wx, wy
        edge = min(abs(abs(across) - 2.5), abs(along - 2.0 - GUARD.stopping_distance(speed)), abs(along))
        assert base == turned or edge < 1e-6
    else:
        assert base[:2] == turned[:2] and math.isclose(base[2], turned[2], abs_tol=1e-9)


def test_the_hold_latches_on_a_hazard_freezes_followers_where_they_stand_and_clears_when_heard_again():
    from fleetctl.core.fleet import FleetPlan
    from fleetctl.core.wrecks import WreckHold

    hold = WreckHold(GUARD, guide_offset_m=0.5)
    poses = np.array([[0.0, 0.0, 0.0], [-5.0, 0.3, 0.0], [np.nan, np.nan, np.nan]])
    speeds = np.array([[2.0, 0.0], [2.0, 0.0], [np.nan, np.nan]])
    assert hold.update(poses, speeds, {2: (10.0, 0.0)}) == [] and not hold.holding  # 8 m of gap: far enough
    events = hold.update(poses, speeds, {2: (4.0, 0.0)})
    assert [e[:2] for e in events] == [("wreck-stop", 2)] and hold.holding
    plan = FleetPlan(leader_of=np.array([-1, 0, 0]), slots=np.array([[0.0, 0.0], [-3.0, 0.0], [-6.0, 0.0]]),
                     slot_rate=np.ones((3, 2)), target_slots=np.zeros((3, 2)), leader_cmd={0: (2.0, 0.0)}, in_transition=True)
    frozen = hold.frozen(plan, poses)
    assert np.allclose(frozen.slots[1], (-4.5, 0.3))  # guide points: d = 0.5 m ahead of the axles
    assert np.allclose(frozen.slots[2], (-6.0, 0.0))  # unknown: as planned
    assert not frozen.slot_rate.any() and not frozen.in_transition
    assert hold.update(poses, np.zeros((3, 2)), {2: (4.0, 0.0)}) == [] and hold.holding  # stopped, still held
    assert [e[0] for e in hold.update(poses, speeds, {})] == ["wreck-clear"] and not hold.holding
