"""Slot transitions from wherever the vehicles stand keep them apart.

The distances are measured here on a fine time grid of the transition as the
decision layer runs it (``step_slots``), independently of the check inside
``clear_transition``."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fleetctl.core.formations import SlotTransition, step_slots
from fleetctl.core.staging import clear_transition

D = 0.5  # guide offset, m


def _axles(slots, leader_of, anchors):
    out = np.array(anchors, dtype=float)
    for i, lead in enumerate(leader_of):
        if lead >= 0:
            out[i] = out[lead] + slots[i] - (D, 0.0)
    return out


def closest_while_running(tr, leader_of, anchors, dt=0.01):
    cur = np.asarray(tr.start, dtype=float)
    best = math.inf
    for _ in range(200000):
        pts = _axles(cur, leader_of, anchors)
        diff = pts[:, None] - pts[None, :]
        dist = np.hypot(diff[..., 0], diff[..., 1]) + np.eye(len(pts)) * 1e9
        best = min(best, float(dist.min()))
        cur, _, done = step_slots(cur, tr, dt, 1.0)
        if done:
            break
    pts = _axles(cur, leader_of, anchors)
    assert np.allclose(cur, tr.target), "the transition ends on its target"
    return best


def test_followers_that_swap_sides_are_staged_apart():
    # a split in the middle of a restore (sweep seed 1, world 0000): vehicle 2
    # starts right of its new leader, 3 left and further back; 3 ends right of 2
    leader_of = np.array([-1, -1, 1, 1])
    anchors = np.array([[0.0, 0.0], [0.0, -3.0], [0.0, 0.0], [0.0, 0.0]])
    start = np.array([[0.0, 0.0], [0.0, 0.0], [-3.1, -1.2], [-6.2, 1.4]])
    target = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, -2.4], [0.0, -4.8]])
    straight = SlotTransition(start=start, target=target, stages=(), path="straight")
    assert closest_while_running(straight, leader_of, anchors) < 1.5  # vehicles 0.9 m wide touched, lagging their slots
    planned = clear_transition(straight, leader_of, anchors, D, 2.0)
    assert planned is not straight
    assert closest_while_running(planned, leader_of, anchors) >= 2.0 - 0.2


def test_column_split_does_not_send_the_tail_through_the_middle():
    # a 3-vehicle column splits: 1 leads its own sub-fleet, 2 (behind 1) moves up beside 0
    leader_of = np.array([-1, -1, 0])
    anchors = np.array([[0.0, 0.0], [-3.5, 0.0], [0.0, 0.0]])
    start = np.array([[0.0, 0.0], [0.0, 0.0], [-6.5, 0.0]])
    target = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 2.5]])
    straight = SlotTransition(start=start, target=target, stages=(), path="straight")
    assert closest_while_running(straight, leader_of, anchors) < 1.5
    planned = clear_transition(straight, leader_of, anchors, D, 2.0)
    assert closest_while_running(planned, leader_of, anchors) >= 2.0 - 0.2


def test_a_clear_plan_is_kept_as_asked():
    leader_of = np.array([-1, 0, 0])
    anchors = np.zeros((3, 2))
    start = np.array([[0.0, 0.0], [0.0, -5.0], [0.0, 5.0]])
    tr = SlotTransition(start=start, target=start * 0.6, stages=((1,),), path="x_then_y")
    assert clear_transition(tr, leader_of, anchors, D, 2.0) is tr


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 5), st.randoms(use_true_random=False))
def test_never_closer_than_the_plan_asked_for(followers, rnd):
    """Whatever the start and target (each a set of places min_spacing apart),
    the plan chosen keeps the vehicles at least as far apart as the one asked
    for (give or take the check's step, 0.2 m at 2 m of clearance)."""
    n = followers + 1
    leader_of = np.array([-1] + [0] * followers)
    anchors = np.zeros((n, 2))
    grid = [(x, y) for x in (-12.0, -9.0, -6.0, -3.0, 0.0) for y in (-6.0, -3.0, 0.0, 3.0, 6.0) if (x, y) != (0.0, 0.0)]
    start = np.vstack([[0.0, 0.0], rnd.sample(grid, followers)])
    target = np.vstack([[0.0, 0.0], rnd.sample(grid, followers)])
    start[1:, 0] += D  # slots are guide points: the axles on the grid, 3 m apart
    target[1:, 0] += D
    asked = SlotTransition(start=start, target=target, stages=(), path="straight")
    planned = clear_transition(asked, leader_of, anchors, D, 2.0)
    got = closest_while_running(planned, leader_of, anchors, dt=0.02)
    assert got >= closest_while_running(asked, leader_of, anchors, dt=0.02) - 0.2


def test_the_search_is_bounded_when_no_plan_keeps_them_apart(monkeypatch):
    """A column of nine reversing its order at a clearance no plan keeps: at most
    MAX_CHECKS plans and stage trials are checked (unbounded, 0.7 s on the
    2-core machine), and what comes back still goes from the same slots to the
    same slots."""
    import fleetctl.core.staging as staging

    calls = []
    room = staging._room_along
    monkeypatch.setattr(staging, "_room_along", lambda *a: calls.append(1) or room(*a))
    start = np.vstack([[0.0, 0.0], [[-10.0 * (i + 1), 0.0] for i in range(8)]])
    target = np.vstack([[0.0, 0.0], [[-10.0 * (8 - i), 0.0] for i in range(8)]])
    asked = SlotTransition(start=start, target=target)
    planned = staging.clear_transition(asked, np.array([-1] + [0] * 8), np.zeros((9, 2)), D, 0.5)
    assert 0 < len(calls) <= staging.MAX_CHECKS
    assert np.array_equal(planned.start, start) and np.array_equal(planned.target, target)
    assert sorted(r for st in planned.all_stages() for r in st) == list(range(9))


def _offset_trail_walls(slots: np.ndarray, tau=None, duration=0.0) -> float:
    """A lane whose left wall is 11 m from the leader's path, with the path
    the slots behind are read along lying 0.4 m further left per metre back
    (the leader came back from a channel on the left, and stands): room to that wall."""
    lx, ly = slots[:, 1:, 0], slots[:, 1:, 1]
    n = ly + 0.4 * np.maximum(-lx, 0.0)
    return float((11.0 - n).min())


def test_a_plan_that_leaves_the_lane_is_refused_for_one_that_keeps_inside():
    # a column follower 20 m back moves up beside its leader: sideways first
    # takes it across the trail where it is, 18 m left of the path there
    leader_of = np.array([-1, 0])
    anchors = np.zeros((2, 2))
    start, target = np.array([[0.0, 0.0], [-20.0, 0.0]]), np.array([[0.0, 0.0], [0.0, 10.0]])
    sideways = SlotTransition(start=start, target=target, stages=(), path="y_then_x")
    assert clear_transition(sideways, leader_of, anchors, D, 2.0) is sideways  # no walls given: kept
    planned = clear_transition(sideways, leader_of, anchors, D, 2.0, _offset_trail_walls)
    assert planned.path != "y_then_x"
    cur, worst = start.copy(), math.inf
    for _ in range(100000):  # the room, measured on the motion step_slots gives it
        worst = min(worst, _offset_trail_walls(cur[None]))
        cur, _, done = step_slots(cur, planned, 0.01, 1.0)
        if done:
            break
    assert worst >= -1e-6


def test_walls_already_breached_at_the_start_do_not_refuse_every_plan():
    # a follower starting past the wall may still move: no plan is judged
    # worse than where it stands, and the one asked for is kept when it does not get worse
    leader_of = np.array([-1, 0])
    anchors = np.zeros((2, 2))
    start, target = np.array([[0.0, 0.0], [0.0, 12.0]]), np.array([[0.0, 0.0], [0.0, 8.0]])
    asked = SlotTransition(start=start, target=target, stages=(), path="straight")
    assert _offset_trail_walls(start[None]) < 0.0
    assert clear_transition(asked, leader_of, anchors, D, 2.0, _offset_trail_walls) is asked


def _line7_fold():
    """The shipped line7 library's line abreast -> column, as the decision layer asks for it."""
    from fleetctl.core.formations import FormationLibrary, paper_library_path
    from fleetctl.settings import load_toml

    lib = FormationLibrary.from_table(load_toml(paper_library_path().with_name("line7.toml")))
    tr = lib.transition("line_abreast", 5.0, "column", 5.0)
    start, target = (np.vstack([[0.0, 0.0], a + (D, 0.0)]) for a in (tr.start, tr.target))
    return SlotTransition(start=start, target=target, stages=tuple(tuple(r + 1 for r in st) for st in tr.stages), path=tr.path)


def test_with_no_time_for_the_library_staging_the_quickest_clear_plan_is_taken():
    # sweep seed 1, world 0159: the pairs dropping back one after the other
    # took 90 m of slot path with an obstacle 55 m ahead
    from fleetctl.core.formations import remaining_path_m

    asked = _line7_fold()
    leader_of, anchors = np.array([-1] + [0] * 6), np.zeros((7, 2))
    staged_s = remaining_path_m(asked.start, asked)
    assert clear_transition(asked, leader_of, anchors, D, 3.0, within_s=staged_s + 1.0) is asked  # time enough: as the library says
    quick = clear_transition(asked, leader_of, anchors, D, 3.0, within_s=20.0)
    assert remaining_path_m(quick.start, quick) < 0.75 * staged_s
    assert np.array_equal(quick.target, asked.target)
    assert closest_while_running(quick, leader_of, anchors, dt=0.02) >= 3.0 - 0.25
