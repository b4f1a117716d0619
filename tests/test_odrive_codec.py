"""Property tests: differential-drive kinematics round trips, odometry, and
fuzzing of the driver's frame handling (no exception, rejects counted)."""

from __future__ import annotations

import math
import struct

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.odrive_can import BusConfig, DiffDriveGeometry, OdriveCanConfig, OdriveCanDriver
from drivers.odrive_can import protocol as p
from drivers.odrive_can.kinematics import WheelOdometry, body_to_motor, limit_motor_speeds, motor_to_body
from fleetctl.core.prediction import integrate_unicycle

geometries = st.builds(
    DiffDriveGeometry,
    wheel_radius_m=st.floats(0.02, 1.0),
    track_width_m=st.floats(0.1, 3.0),
    gear_ratio=st.floats(0.5, 100.0),
    left_sign=st.sampled_from((1, -1)),
    right_sign=st.sampled_from((1, -1)),
)
speeds = st.floats(-5.0, 5.0)


@given(geometries, speeds, speeds)
def test_body_motor_round_trip(g, v, w):
    left, right = body_to_motor(v, w, g)
    v2, w2 = motor_to_body(left, right, g)
    assert v2 == pytest.approx(v, abs=1e-9) and w2 == pytest.approx(w, abs=1e-9)


@given(geometries, speeds)
def test_straight_line_spins_wheels_equally_forward(g, v):
    left, right = body_to_motor(v, 0.0, g)
    assert g.left_sign * left == pytest.approx(g.right_sign * right)
    assert g.left_sign * left * v >= 0.0
    # one wheel turn (gear_ratio motor turns) covers the wheel's circumference
    assert abs(left) == pytest.approx(abs(v) * g.gear_ratio / (2 * math.pi * g.wheel_radius_m))


@given(speeds, speeds, st.floats(0.1, 10.0))
def test_limit_keeps_ratio_and_bound(left, right, limit):
    l2, r2, clipped = limit_motor_speeds(left, right, limit)
    assert max(abs(l2), abs(r2)) <= limit * (1 + 1e-12)
    assert clipped == (max(abs(left), abs(right)) > limit)
    assert l2 * right == pytest.approx(r2 * left, abs=1e-9)


@given(geometries, st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.integers(1, 50))
def test_odometry_matches_exact_unicycle_arc(g, v, w, steps):
    dt = 0.02
    odo = WheelOdometry(g, (1.0, 2.0, 0.3), max_step_turns=1e6)
    left_rate, right_rate = body_to_motor(v, w, g)
    for k in range(steps + 1):  # the first pair is the baseline
        odo.update(0, left_rate * k * dt)
        odo.update(1, right_rate * k * dt)
    want = integrate_unicycle(np.array([1.0, 2.0, 0.3]), v, w, steps * dt)
    assert odo.steps == steps
    assert np.allclose(odo.pose[:2], want[:2], atol=1e-7)
    assert math.isclose(math.remainder(odo.pose[2] - want[2], 2 * math.pi), 0.0, abs_tol=1e-7)


def test_odometry_waits_for_both_wheels_and_rebaselines_on_jumps():
    g = DiffDriveGeometry(0.1, 0.5, 1.0, 1, 1)
    odo = WheelOdometry(g, (0.0, 0.0, 0.0), max_step_turns=5.0)
    odo.update(0, 0.0), odo.update(1, 0.0)
    assert not odo.update(0, 1.0) and not odo.update(0, 2.0)  # left twice, right silent: no step
    assert odo.update(1, 2.0) and odo.pose[0] == pytest.approx(2 * 2 * math.pi * 0.1)
    x = odo.pose[0]
    odo.update(0, 1000.0), odo.update(1, 2.0)  # a rebooted axis: not a 600 m leap
    assert odo.jumps == 1 and odo.pose[0] == x


# --- fuzzing the driver's receive path


@pytest.fixture(scope="module")
def driver():
    cfg = OdriveCanConfig(bus=BusConfig(interface="virtual", channel="fuzz"), left_node_id=2, right_node_id=3)
    bus = can.Bus(interface="virtual", channel="fuzz-private")  # nobody else on it
    d = OdriveCanDriver(cfg, bus=bus, clock=lambda: 0.0, threaded=False)
    yield d
    d.close()
    bus.shutdown()


frames = st.builds(
    lambda arb, ext, remote, err, data, dlc_delta: (arb, ext, remote, err, data, dlc_delta),
    st.one_of(st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF), st.sampled_from([2 << 5 | 1, 2 << 5 | 9, 3 << 5 | 9])),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.one_of(st.binary(max_size=8),
              st.tuples(st.floats(allow_nan=True, allow_infinity=True, width=32),
                        st.floats(allow_nan=True, allow_infinity=True, width=32)).map(lambda t: struct.pack("<2f", *t))),
    st.sampled_from([0, 0, 0, 1, -1]),
)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames)
def test_fuzzed_frames_never_raise_and_are_accounted(driver, frame):
    arb, ext, remote, err, data, dlc_delta = frame
    if not ext:
        arb &= 0x7FF
    msg = can.Message(arbitration_id=arb, is_extended_id=ext, is_remote_frame=remote and not err,
                      is_error_frame=err, data=data, check=False)
    msg.dlc = max(0, len(data) + dlc_delta)
    before = sum(driver.counters.values())
    driver.handle_frame(msg)
    after = driver.counters
    assert sum(after.values()) > before  # every frame is accounted for (odometry jumps add a second count)
    assert after.get("internal_errors", 0) == 0
    pose = driver.pose()
    if pose is not None:
        assert all(math.isfinite(c) for c in (pose.x, pose.y, pose.theta, pose.v, pose.w))


def test_decoder_rejects_by_reason():
    with pytest.raises(p.FrameError) as e:
        p.decode(2 << 5 | 9, struct.pack("<2f", math.nan, 0.0))
    assert e.value.reason == "non_finite"
    with pytest.raises(p.FrameError) as e:
        p.decode(2 << 5 | 1, b"\x00" * 7)
    assert e.value.reason == "bad_dlc"
    with pytest.raises(p.FrameError) as e:
        p.decode(2 << 5 | 0x1F, b"")
    assert e.value.reason == "unknown_cmd"
    with pytest.raises(p.FrameError) as e:
        p.decode(0x800, b"")
    assert e.value.reason == "bad_id"
    assert p.decode(2 << 5 | 0x0D, bytes(8)) is None  # a Set_Input_Vel echo is not an error
    assert p.decode(2 << 5 | 9, b"", is_remote=True) is None


def test_bench_reports_the_can_follower_cycle():
    import argparse

    from drivers.odrive_can.bench import bench_can_follower_cycle

    out = bench_can_follower_cycle(argparse.Namespace(quick=True))
    assert out["follower_cycle_can_iterations"] >= 2000
    assert out["follower_cycle_us_median_can"] > 0.0  # a figure, not a speed requirement
