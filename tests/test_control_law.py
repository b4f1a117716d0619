"""The control law: exact exponential convergence without saturation, bounded
error with it, and the scalar and vectorised forms agree."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleetctl.core.control import ControllerGains, VehicleLimits, follower_law, follower_law_one
from fleetctl.core.geometry import relative_state, slot_pose_world
from fleetctl.core.prediction import integrate_unicycle

UNLIMITED = VehicleLimits(guide_offset_m=0.5, v_max_mps=50.0, v_min_mps=-50.0, w_max_radps=20.0)


def simulate(gains, limits, follower, slot, v_l, w_l, duration, dt=0.001):
    """Closed loop with a fine step so the continuous-time law is what is tested."""
    leader = np.array([0.0, 0.0, 0.0])
    f = np.array(follower, dtype=float)
    errs = []
    for k in range(int(duration / dt)):
        out = follower_law(f[None], leader, v_l, w_l, np.array([slot]), gains, limits)
        lx, ly, _ = relative_state(f, leader, limits.guide_offset_m)
        errs.append((k * dt, slot[0] - lx, slot[1] - ly))
        f = integrate_unicycle(f, out.v[0], out.w[0], dt)
        leader = integrate_unicycle(leader, v_l, w_l, dt)
    return np.array(errs)


@given(
    st.floats(0.5, 3.0), st.floats(0.5, 3.0),
    st.floats(-3.0, 3.0), st.floats(-3.0, 3.0),
    st.floats(0.2, 2.0), st.floats(-0.1, 0.1),
)
def test_unsaturated_error_decays_like_exp_minus_k_t(k1, k2, dx, dy, v_l, w_l):
    gains = ControllerGains(k1, k2)
    slot = (0.0, -5.0)
    start = slot_pose_world(np.array([slot[0] + dx, slot[1] + dy]), np.zeros(3), 0.5)
    errs = simulate(gains, UNLIMITED, start, slot, v_l, w_l, duration=1.0)
    t, ex, ey = errs[:, 0], errs[:, 1], errs[:, 2]
    # z' = -K z  =>  e_x(t) = e_x(0) exp(-k1 t), e_y likewise; Euler step error only
    tol = 0.01 * (abs(dx) + abs(dy)) + 1e-3
    assert np.allclose(ex, ex[0] * np.exp(-k1 * t), atol=tol)
    assert np.allclose(ey, ey[0] * np.exp(-k2 * t), atol=tol)


@settings(max_examples=40)
@given(st.floats(-20.0, 20.0), st.floats(-20.0, 20.0), st.floats(-3.0, 3.0))
def test_saturated_error_stays_bounded_and_shrinks(dx, dy, dth):
    limits = VehicleLimits(guide_offset_m=0.5, v_max_mps=5.0, v_min_mps=0.0, w_max_radps=2.0)
    slot = (0.0, -5.0)
    start = slot_pose_world(np.array([slot[0] + dx, slot[1] + dy]), np.zeros(3), 0.5)
    start[2] += dth
    # a follower ahead of its slot may not reverse: it waits for the leader (1 m/s)
    duration = max(dx, 0.0) / 1.0 + 20.0
    errs = simulate(ControllerGains(1.0, 1.0), limits, start, slot, 1.0, 0.0, duration=duration, dt=0.02)
    norm = np.hypot(errs[:, 1], errs[:, 2])
    # bounded: never farther than the start plus the distance the leader can open up
    # while the follower turns around (1 m/s for pi / w_max seconds), and converging
    assert norm.max() <= norm[0] + 1.0 * np.pi / 2.0 + 1.0
    assert norm[-1] < 0.05


def test_saturation_respects_limits_and_flags():
    limits = VehicleLimits(guide_offset_m=0.5, v_max_mps=5.0, v_min_mps=0.0, w_max_radps=1.0)
    poses = np.array([[-100.0, 0.0, 0.0], [100.0, 0.0, 0.0], [0.0, 50.0, 0.0], [0.0, -5.0, 0.0]])
    slots = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.5, 0.0]])
    out = follower_law(poses, np.zeros(3), 1.0, 0.0, slots, ControllerGains(), limits)
    assert np.all(out.v <= 5.0) and np.all(out.v >= 0.0) and np.all(np.abs(out.w) <= 1.0)
    assert out.v[0] == 5.0 and out.saturated[0]  # far behind: full speed
    assert out.v[1] == 0.0 and out.saturated[1]  # far ahead: wait, never reverse


@given(
    st.lists(st.floats(-100, 100), min_size=3, max_size=3), st.lists(st.floats(-100, 100), min_size=3, max_size=3),
    st.floats(-5, 5), st.floats(-1, 1), st.floats(-20, 20), st.floats(-20, 20), st.floats(-1, 1), st.floats(-1, 1),
)
def test_scalar_law_equals_vectorised_law(fp, lp, v, w, sx, sy, rx, ry):
    gains, limits = ControllerGains(1.3, 0.7), VehicleLimits()
    vec = follower_law(np.array([fp]), np.array(lp), v, w, np.array([[sx, sy]]), gains, limits, np.array([[rx, ry]]))
    one = follower_law_one(tuple(fp), tuple(lp), v, w, (sx, sy), gains, limits, (rx, ry))
    assert one[0] == pytest.approx(vec.v[0], abs=1e-9) and one[1] == pytest.approx(vec.w[0], abs=1e-9)
    assert one[2] == bool(vec.saturated[0])


def test_slot_rate_feed_forward_removes_tracking_lag():
    """A slot moving at constant rate is tracked with lag rate/k without the
    feed-forward, and with (almost) none with it."""
    gains, dt = ControllerGains(1.0, 1.0), 0.002
    lags = {}
    for use_ff in (False, True):
        f = slot_pose_world(np.array([0.0, -5.0]), np.zeros(3), 0.5)
        leader = np.zeros(3)
        for k in range(int(8.0 / dt)):
            t = k * dt
            slot = np.array([[0.0, -5.0 + 0.3 * t]])
            rate = np.array([[0.0, 0.3]]) if use_ff else None
            out = follower_law(f[None], leader, 1.0, 0.0, slot, gains, UNLIMITED, rate)
            f = integrate_unicycle(f, out.v[0], out.w[0], dt)
            leader = integrate_unicycle(leader, 1.0, 0.0, dt)
        _, ly, _ = relative_state(f, leader, 0.5)
        lags[use_ff] = abs((-5.0 + 0.3 * 8.0) - ly)
    assert lags[False] > 0.25
    assert lags[True] < 0.01
