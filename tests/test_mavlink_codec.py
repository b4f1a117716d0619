"""MAVLink driver codec: frame conversions, setpoint encoding, signing checks and
decoder robustness (no network round trips here; see test_mavlink_link.py)."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.mavlink import frames
from drivers.mavlink.codec import (
    TYPE_MASK_VELOCITY_YAW_RATE,
    Framer,
    SignatureVerifier,
    encode_velocity_yaw_rate,
    load_dialect,
    new_packer,
    pack,
)
from drivers.mavlink.driver import MavlinkDriver
from fleetctl.core.interfaces import RangeScan
from sim_backend import mavlink_sensors

D = load_dialect("ardupilotmega")
KEY = bytes(range(32))
angles = st.floats(-math.pi, math.pi, allow_nan=False)
coords = st.floats(-1e5, 1e5, allow_nan=False)


def test_type_mask_is_rovers_velocity_and_yaw_rate_mask():
    assert TYPE_MASK_VELOCITY_YAW_RATE == 0x05E7 == 1511
    ignored = {name for bit, name in enumerate("x y z vx vy vz ax ay az force yaw yaw_rate".split()) if TYPE_MASK_VELOCITY_YAW_RATE >> bit & 1}
    assert ignored == {"x", "y", "z", "vz", "ax", "ay", "az", "yaw"}


def test_setpoint_frame_decodes_with_plain_pymavlink_as_body_velocity_and_cw_yaw_rate():
    tx = new_packer(D, 245, 191, None)
    vx, yaw_rate = frames.command_to_mavlink(1.25, 0.4)  # CCW turn in the fleet frame
    buf = encode_velocity_yaw_rate(tx, 7, 1, 1234, vx, yaw_rate)
    assert buf[0] == 0xFD  # MAVLink 2
    parser = D.MAVLink(None)
    (msg,) = parser.parse_buffer(buf)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.target_system, msg.coordinate_frame, msg.type_mask) == (7, 8, 0x05E7)
    assert msg.vx == pytest.approx(1.25) and msg.vy == 0.0
    assert msg.yaw_rate == pytest.approx(-0.4)  # NED: negative = counter-clockwise


@given(coords, coords, angles)
def test_enu_ned_round_trip(x, y, theta):
    n, e, yaw = frames.enu_to_ned(x, y, theta)
    assert (n, e) == (y, x)
    x2, y2, th2 = frames.ned_to_enu(n, e, yaw)
    assert (x2, y2) == (x, y)
    assert abs(frames.wrap(th2 - theta)) < 1e-9


@pytest.mark.parametrize(
    "theta, yaw",
    [(0.0, math.pi / 2), (math.pi / 2, 0.0), (math.pi, -math.pi / 2), (-math.pi / 2, -math.pi)],
)
def test_headings(theta, yaw):
    """East is yaw 90 deg, north is yaw 0, west is yaw -90, south is +-180."""
    assert abs(frames.wrap(frames.enu_to_ned(0, 0, theta)[2] - yaw)) < 1e-12


@given(st.floats(0, 10), angles)
def test_body_speed_from_ned_velocity(v, theta):
    vn, ve = v * math.sin(theta), v * math.cos(theta)  # fleet heading theta from east
    yaw = frames.enu_to_ned(0, 0, theta)[2]
    assert frames.body_speed_from_ned(vn, ve, yaw) == pytest.approx(v, abs=1e-9)


def test_obstacle_distance_semantics():
    d = [65535] * 72
    d[0], d[1], d[2], d[3] = 150, 1001, 50, 65535  # 1.5 m; none in range; below min; unknown
    d[4] = 300
    scan = frames.obstacle_distance_to_scan(0.0, d, 10.0, -20.0, 100, 1000, frames.MAV_FRAME_BODY_FRD, None)
    assert len(scan.ranges_m) == 5 and scan.increment_rad == pytest.approx(math.radians(10))
    by_cw_deg = {round(-math.degrees(b)): r for b, r in zip(scan.bearings_rad, scan.ranges_m)}
    assert by_cw_deg[-20] == pytest.approx(1.5)  # 20 deg left of forward = CCW +20
    assert math.isnan(by_cw_deg[-10]) and math.isnan(by_cw_deg[0]) and math.isnan(by_cw_deg[10])
    assert by_cw_deg[20] == pytest.approx(3.0)


def test_north_referenced_obstacle_distance_needs_and_uses_yaw():
    d = [200] + [65535] * 71
    assert frames.obstacle_distance_to_scan(0.0, d, 5.0, 0.0, 10, 500, frames.MAV_FRAME_GLOBAL, None) is None
    scan = frames.obstacle_distance_to_scan(0.0, d, 5.0, 0.0, 10, 500, frames.MAV_FRAME_GLOBAL, math.pi / 2)
    # vehicle faces east; the obstacle due north is 90 deg to its left (CCW +90)
    assert scan.first_bearing_rad == pytest.approx(math.pi / 2)


@given(st.lists(st.one_of(st.just(math.nan), st.floats(0.3, 59.0)), min_size=1, max_size=200), st.integers(0, 359))
def test_emulator_and_driver_scan_conversions_agree(ranges, first_deg):
    """The emulator's RangeScan->OBSTACLE_DISTANCE and the driver's inverse are
    written separately; a scan through both comes back (to cm, nearest per sector)."""
    n = len(ranges)
    inc = 2 * math.pi / max(n, 8)
    scan = RangeScan(0.0, math.radians(first_deg) - math.pi, inc, np.array(ranges), 0.2, 60.0)
    f = mavlink_sensors.obstacle_fields(scan)
    back = frames.obstacle_distance_to_scan(0.0, f.distances, f.increment_f, f.angle_offset, f.min_distance, f.max_distance, frames.MAV_FRAME_BODY_FRD, None)
    group = math.ceil(n / 72)
    assert len(back.ranges_m) == math.ceil(n / group)
    assert abs(frames.wrap(back.first_bearing_rad - (scan.first_bearing_rad + (group - 1) / 2 * inc))) < 1e-4
    for j, r in enumerate(back.ranges_m):
        block = np.array(ranges[j * group : (j + 1) * group])
        if np.all(np.isnan(block)):
            assert math.isnan(r)
        else:
            assert r == pytest.approx(np.nanmin(block), abs=0.006)


def _signed_heartbeat(key: bytes, sysid: int = 1, timestamp: int | None = None) -> bytes:
    tx = new_packer(D, sysid, 1, key)
    msg = tx.heartbeat_encode(10, 3, 1, 15, 4)
    if timestamp is not None:  # pymavlink's own pack: ours never signs behind the wall clock
        tx.signing.timestamp = timestamp
        return bytes(msg.pack(tx))
    return pack(tx, msg)


def test_signing_accepts_authentic_rejects_wrong_key_replay_and_unsigned():
    framer = Framer(D, SignatureVerifier(KEY))
    good = _signed_heartbeat(KEY)
    assert len(framer.feed(good, datagram=True)) == 1
    assert framer.feed(good, datagram=True) == []  # the same frame again
    assert framer.counters["rejected_replay"] == 1
    assert framer.feed(_signed_heartbeat(bytes(32)), datagram=True) == []
    assert framer.counters["rejected_bad_signature"] == 1
    unsigned = pack(new_packer(D, 1, 1, None), D.MAVLink_heartbeat_message(10, 3, 1, 15, 4, 3))
    assert framer.feed(unsigned, datagram=True) == []
    assert framer.counters["rejected_unsigned"] == 1


def test_forged_frame_cannot_lock_out_the_genuine_stream():
    """pymavlink records a stream's timestamp before checking the signature;
    we must not: a wrong-key frame from the future changes nothing."""
    framer = Framer(D, SignatureVerifier(KEY))
    future = SignatureVerifier(KEY).timestamp + 10**9
    framer.feed(_signed_heartbeat(bytes(32), timestamp=future), datagram=True)
    assert len(framer.feed(_signed_heartbeat(KEY), datagram=True)) == 1


def test_stale_new_stream_is_rejected():
    framer = Framer(D, SignatureVerifier(KEY))
    old = SignatureVerifier(KEY).timestamp - 10 * 60 * 100_000  # ten minutes ago
    assert framer.feed(_signed_heartbeat(KEY, timestamp=old), datagram=True) == []
    assert framer.counters["rejected_stale_timestamp"] == 1


@pytest.fixture(scope="module")
def idle_driver():
    """A real driver whose autopilot is fed by hand: its socket points at the
    discard port, and no I/O thread runs, so ``feed`` is the only input."""
    d = MavlinkDriver("udpout:127.0.0.1:9", start=False)
    hb = pack(new_packer(D, 1, 1, None), D.MAVLink_heartbeat_message(10, 3, 1, 0, 3, 3))
    assert d.feed(hb) == 1 and d.autopilot is not None
    yield d
    d.close()


def _rejected(d: MavlinkDriver) -> int:
    return sum(v for k, v in d.health().counters.items() if k.startswith("rejected"))


@given(st.binary(max_size=600))
def test_random_bytes_never_raise(idle_driver, data):
    before = _rejected(idle_driver)
    handled = idle_driver.feed(data)
    if handled == 0 and data:
        assert _rejected(idle_driver) > before


@given(st.integers(1, 60))
def test_truncated_frames_are_counted(idle_driver, cut):
    tx = new_packer(D, 1, 1, None)
    frame = pack(tx, tx.local_position_ned_encode(1, 1.0, 2.0, 0.0, 0.1, 0.2, 0.0))
    cut = min(cut, len(frame) - 1)
    before = idle_driver.health().counters.get("rejected_truncated", 0)
    assert idle_driver.feed(frame[:cut]) == 0
    assert idle_driver.health().counters["rejected_truncated"] == before + 1


@given(st.sampled_from([math.nan, math.inf, -math.inf, 1e30]), st.integers(0, 3))
def test_non_finite_telemetry_is_rejected_and_pose_unchanged(idle_driver, bad, which):
    tx = new_packer(D, 1, 1, None)
    idle_driver.feed(pack(tx, tx.local_position_ned_encode(1, 5.0, 6.0, 0.0, 0.0, 0.0, 0.0)))
    idle_driver.feed(pack(tx, tx.attitude_encode(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
    good = idle_driver.pose()
    vals = [5.0, 6.0, 0.0, 0.0]
    vals[which] = bad
    before = idle_driver.health().counters.get("rejected_bad_local_position_ned", 0)
    idle_driver.feed(pack(tx, tx.local_position_ned_encode(2, vals[0], vals[1], 0.0, vals[2], vals[3], 0.0)))
    assert idle_driver.health().counters["rejected_bad_local_position_ned"] == before + 1
    assert (idle_driver.pose().x, idle_driver.pose().y) == (good.x, good.y) == (6.0, 5.0)


def test_environment_cannot_change_the_wire_format():
    """MAVLINK20 unset, MAVLINK_DIALECT=minimal and MAV_IGNORE_CRC=1 (read by
    pymavlink at import) must not make the driver speak MAVLink 1, lose
    messages or accept bad CRCs."""
    code = (
        "from pymavlink import mavutil\n"  # let pymavlink set its globals from this environment first
        "from drivers.mavlink.codec import *\n"
        "d = load_dialect('ardupilotmega'); tx = new_packer(d, 1, 1, None)\n"
        "f = bytearray(encode_velocity_yaw_rate(tx, 1, 1, 0, 1.0, 0.0))\n"
        "assert f[0] == 0xFD, f[0]\n"
        "fr = Framer(d); assert len(fr.feed(bytes(f), datagram=True)) == 1\n"
        "f[20] ^= 0xFF; assert fr.feed(bytes(f), datagram=True) == [] and fr.counters['rejected_bad_crc'] >= 1\n"
        "print('ok')\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    env.update(MAVLINK_DIALECT="minimal", MAV_IGNORE_CRC="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
