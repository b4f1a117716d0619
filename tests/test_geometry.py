import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from fleetctl.core.geometry import guide_point, leader_to_world, relative_state, slot_pose_world, world_to_leader, wrap_angle
from fleetctl.core.prediction import integrate_unicycle, predict_leader, predict_leader_one

coord = st.floats(-1e3, 1e3, allow_nan=False)
angle = st.floats(-10.0, 10.0, allow_nan=False)


@given(coord, coord, angle, coord, coord)
def test_world_leader_round_trip(lx, ly, th, px, py):
    leader = np.array([lx, ly, th])
    pts = np.array([[px, py]])
    back = leader_to_world(world_to_leader(pts, leader), leader)
    assert np.allclose(back, pts, atol=1e-8 * (1 + abs(px) + abs(py) + abs(lx) + abs(ly)))


@given(coord, coord, angle, st.floats(-50, 50), st.floats(-50, 50), st.floats(0.1, 3.0))
def test_slot_pose_has_exactly_that_slot(lx, ly, th, sx, sy, d):
    leader = np.array([lx, ly, th])
    pose = slot_pose_world(np.array([sx, sy]), leader, d)
    rx, ry, e = relative_state(pose, leader, d)
    assert abs(rx - sx) < 1e-6 and abs(ry - sy) < 1e-6 and abs(e) < 1e-9


def test_leader_frame_axes():
    # a point 1 m ahead of a leader facing north lies at +y in the world; to its left is -x
    leader = np.array([10.0, 0.0, np.pi / 2])
    assert np.allclose(leader_to_world([1.0, 0.0], leader), [10.0, 1.0])
    assert np.allclose(leader_to_world([0.0, 1.0], leader), [9.0, 0.0])
    assert np.allclose(guide_point([0.0, 0.0, 0.0], 0.5), [0.5, 0.0])


@given(angle)
def test_wrap_angle_range_and_equivalence(a):
    w = float(wrap_angle(a))
    assert -np.pi <= w < np.pi
    assert abs(np.sin(w) - np.sin(a)) < 1e-9 and abs(np.cos(w) - np.cos(a)) < 1e-9


@given(st.floats(-5, 5), st.floats(-2, 2), st.floats(0, 2))
def test_unicycle_arc_matches_fine_euler(v, w, dt):
    exact = integrate_unicycle(np.array([1.0, 2.0, 0.3]), v, w, dt)
    p = np.array([1.0, 2.0, 0.3])
    steps = 4000
    for _ in range(steps):
        p = p + dt / steps * np.array([v * np.cos(p[2]), v * np.sin(p[2]), w])
    assert np.allclose(exact[:2], p[:2], atol=1e-3 * (1 + abs(v) * dt))
    assert abs(float(wrap_angle(exact[2] - p[2]))) < 1e-6


@given(coord, coord, angle, st.floats(-5, 5), st.floats(-2, 2), st.floats(0, 1))
def test_scalar_prediction_matches_vectorised(x, y, th, v, w, age):
    a = predict_leader(np.array([x, y, th]), v, w, 10.0, 10.0 + age, max_age_s=0.5)
    b = predict_leader_one((x, y, th), v, w, 10.0, 10.0 + age, max_age_s=0.5)
    assert np.allclose(a[:2], b[:2], atol=1e-9 * (1 + abs(x) + abs(y)))
    assert abs(float(wrap_angle(a[2] - b[2]))) < 1e-9


def test_slots_where_they_stand_places_heard_followers_and_falls_back_for_the_rest():
    from fleetctl.core.geometry import slots_where_they_stand

    poses = np.array([[0.0, 0.0, 0.0], [-5.0, 2.0, 0.0], [np.nan, np.nan, np.nan], [-3.0, -1.0, 0.0]])
    fallback = np.array([[0.0, 0.0], [9.0, 9.0], [7.0, 7.0], [6.0, 6.0]])
    slots, placed = slots_where_they_stand(np.array([-1, 0, 0, 2]), poses, 0.5, fallback)
    assert placed == [1] and np.allclose(slots[1], (-4.5, 2.0))
    assert np.allclose(slots[[0, 2, 3]], fallback[[0, 2, 3]])  # the leader, an unheard one, one whose leader is unheard
    assert np.allclose(fallback[1], (9.0, 9.0))  # the fallback is not written into
