"""Driver <-> emulated autopilot over real UDP on 127.0.0.1 (pymavlink on both
sides, no mocks): handshakes, motion, telemetry, timeouts, faults, signing."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from drivers.mavlink import LinkState
from drivers.mavlink.codec import load_dialect, new_packer, pack
from fleetctl.core.interfaces import HealthState, RangeScan
from mavlink_rig import KEY, drive, driver, vehicle, wait_for
from sim_backend.mavlink_faults import FaultSettings


def test_ardupilot_handshake_motion_and_pose():
    with vehicle() as (runner, ap), driver(ap.port) as d:
        assert d.health().state is HealthState.CONNECTING  # never OK before the autopilot is heard
        assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
        assert ap.custom_mode == 15 and ap.armed
        assert [s for _, s, _ in d.transitions] == [LinkState.HANDSHAKE, LinkState.ACTIVE]
        assert wait_for(lambda: d.pose() is not None)
        p0 = d.pose()
        assert (p0.x, p0.y, p0.theta) == pytest.approx((1.0, 2.0, 0.3), abs=1e-5)
        drive(d, 1.0, 0.5, 0.6)
        truth = runner.physics.pose[0].copy()
        assert truth[2] > 0.3 + 0.1  # positive w turned the vehicle counter-clockwise
        assert np.hypot(truth[0] - 1.0, truth[1] - 2.0) > 0.3  # and it moved forward
        assert wait_for(lambda: abs(d.pose().theta - runner.physics.pose[0, 2]) < 0.05)
        p = d.pose()
        assert p.v == pytest.approx(1.0, abs=0.05) and p.w == pytest.approx(0.5, abs=0.05)
        assert np.hypot(p.x - runner.physics.pose[0, 0], p.y - runner.physics.pose[0, 1]) < 0.1
        assert d.health().state is HealthState.OK


def test_px4_handshake_streams_setpoints_before_offboard():
    with vehicle(flavour="px4") as (runner, ap), driver(ap.port) as d:
        assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
        assert d.autopilot.flavour.value == "px4"
        assert (ap.custom_mode >> 16) & 0xFF == 6 and ap.armed
        assert ap.counters["rx_set_position_target_local_ned"] >= 2  # the pre-stream
        drive(d, 0.8, 0.0, 0.3)
        assert runner.physics.v[0] == pytest.approx(0.8)


def test_px4_refusal_without_stream_is_retried_until_accepted():
    """With no pre-stream the emulated PX4 says TEMPORARILY_REJECTED; the driver
    keeps streaming zeros and retries until OFFBOARD is granted."""
    with vehicle(flavour="px4", px4_prestream_s=0.5) as (_, ap), driver(ap.port, px4_prestream_s=0.0, ack_timeout_s=0.2, command_retries=10) as d:
        assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
        assert ap.counters["rx_command_long"] >= 3  # >= 2 refused mode requests + arm


def test_ardupilot_mode_refusal_is_a_fault_that_is_retried():
    with vehicle(flavour="ardupilot") as (_, ap), driver(ap.port, px4_prestream_s=0.0) as d:
        assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
        # a human switches to HOLD: the driver must not fight it (sticky FAULT)
        ap.custom_mode = 4
        assert wait_for(lambda: d.link_state is LinkState.FAULT)
        assert "left the control mode" in d.health().detail
        time.sleep(0.3)  # longer than the reconnect backoff: still not re-taken
        assert d.link_state is LinkState.FAULT and ap.custom_mode == 4


def test_guided_timeout_stops_the_vehicle():
    with vehicle(setpoint_timeout_s=0.3) as (runner, ap), driver(ap.port) as d:
        assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
        drive(d, 1.0, 0.0, 0.2)
        assert runner.physics.v_cmd[0] == pytest.approx(1.0)
        assert wait_for(lambda: ap.timeout_stops == 1)  # no more setpoints
        last, stopped = ap.stop_events[0]
        assert stopped - last >= 0.3
        assert wait_for(lambda: runner.physics.v_cmd[0] == 0.0)
        assert ap.custom_mode == 15  # Rover stops but stays in GUIDED


def test_heartbeat_loss_is_fault_and_link_recovers():
    with vehicle() as (_, ap), driver(ap.port, heartbeat_timeout_s=0.3) as d:
        assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
        ap.configure_faults(FaultSettings(drop_heartbeats=True))
        assert wait_for(lambda: d.link_state is LinkState.FAULT)
        h = d.health()
        assert h.state is HealthState.FAULT and "heartbeat lost" in h.detail
        d.command(1.0, 0.0, time.monotonic())
        assert d.health().counters["commands_dropped_inactive"] >= 1
        ap.configure_faults(FaultSettings())
        assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
        states = [s for _, s, _ in d.transitions]
        assert states[-3:] == [LinkState.FAULT, LinkState.HANDSHAKE, LinkState.ACTIVE]


def test_garbage_and_delay_from_the_autopilot_are_counted_and_survived():
    faults = FaultSettings(garbage_probability=0.5, delay_s=0.01, seed=3)
    with vehicle(faults=faults) as (_, ap), driver(ap.port) as d:
        assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
        assert wait_for(lambda: sum(v for k, v in d.health().counters.items() if k.startswith("rejected")) >= 10)
        assert d.health().state is HealthState.DEGRADED
        assert ap.faults.garbage_sent > 0
        assert LinkState.FAULT not in [s for _, s, _ in d.transitions]  # survived, never dropped the link


def test_signed_link_works_with_the_same_key():
    with vehicle(key=KEY) as (_, ap), driver(ap.port, key=KEY) as d:
        assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
        c = d.health().counters
        assert not any(k.startswith("rejected") for k in c if c[k])
        assert not any(k.startswith("rejected") for k in ap.counters)


def test_unsigned_autopilot_is_rejected_by_a_signing_driver():
    with vehicle() as (_, ap), driver(ap.port, key=KEY) as d:
        assert wait_for(lambda: d.health().counters.get("rejected_unsigned", 0) >= 5)
        assert d.link_state is LinkState.CONNECTING and d.autopilot is None


def test_autopilot_rejects_a_driver_with_the_wrong_key():
    with vehicle(key=bytes(32)) as (_, ap), driver(ap.port, key=KEY) as d:
        assert wait_for(lambda: ap.counters["rejected_signature"] >= 3)
        # nothing valid came from the driver, so the autopilot never answered it
        assert d.link_state is LinkState.CONNECTING and not ap.armed and ap.custom_mode == 0


def test_wrong_key_and_replayed_frames_are_rejected_over_udp():
    """A hand-made 'autopilot' socket sends a heartbeat signed with the wrong
    key, one authentic signed heartbeat, the very same bytes again (a replay),
    then a fresh one."""
    dialect = load_dialect("ardupilotmega")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    with driver(sock.getsockname()[1], key=KEY) as d:
        _, addr = sock.recvfrom(2048)  # the driver's heartbeat tells us where it is
        forger = new_packer(dialect, 1, 1, bytes(32))
        sock.sendto(pack(forger, forger.heartbeat_encode(10, 3, 1, 0, 3)), addr)
        assert wait_for(lambda: d.health().counters.get("rejected_bad_signature", 0) == 1)
        assert d.autopilot is None
        tx = new_packer(dialect, 1, 1, KEY)
        frame = pack(tx, tx.heartbeat_encode(10, 3, 1, 0, 3))
        sock.sendto(frame, addr)
        assert wait_for(lambda: d.autopilot is not None)
        sock.sendto(frame, addr)
        assert wait_for(lambda: d.health().counters.get("rejected_replay", 0) == 1)
        sock.sendto(pack(tx, tx.heartbeat_encode(10, 3, 1, 0, 3)), addr)
        assert wait_for(lambda: d.health().counters.get("rx_frames", 0) == 2)
    sock.close()


def test_obstacle_distance_and_distance_sensor_reach_scan():
    ranges = np.full(72, np.nan)
    ranges[36] = 4.2  # straight ahead with this layout
    ranges[54] = 7.5  # 90 deg to the left
    fixed = RangeScan(0.0, -math.pi, 2 * math.pi / 72, ranges, 0.2, 60.0)
    with vehicle(scan=lambda: fixed) as (_, ap), driver(ap.port) as d:
        assert wait_for(lambda: d.scan() is not None)
        s = d.scan()
        assert len(s.ranges_m) == 72
        got = {round(math.degrees(b)) % 360: r for b, r in zip(s.bearings_rad, s.ranges_m) if not math.isnan(r)}
        assert got == {0: pytest.approx(4.2), 90: pytest.approx(7.5)}


def test_outside_pymavlink_client_drives_the_emulator(monkeypatch):
    """A plain mavutil client, knowing nothing of this project, as a GCS would."""
    monkeypatch.setenv("MAVLINK20", "1")  # mavutil mutates these; monkeypatch restores them
    monkeypatch.setenv("MAVLINK_DIALECT", "ardupilotmega")
    from pymavlink import mavutil

    mavutil.set_dialect("ardupilotmega")
    with vehicle(pose=(0.0, 0.0, 0.0)) as (runner, ap):
        m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.port}", source_system=255)
        try:
            m.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, we speak first (like SITL, it answers)
            hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            assert hb is not None and hb.autopilot == 3 and hb.type == 10
            assert m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5) is not None
            m.mav.command_long_send(m.target_system, m.target_component, 176, 0, 1, 15, 0, 0, 0, 0, 0)
            ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
            assert (ack.command, ack.result) == (176, 0)
            m.mav.command_long_send(m.target_system, m.target_component, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
            assert (ack.command, ack.result) == (400, 0)
            assert wait_for(lambda: m.recv_match(type="HEARTBEAT", blocking=True, timeout=1).base_mode & 128)
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                m.mav.set_position_target_local_ned_send(0, m.target_system, m.target_component, 8, 0x05E7, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0)
                time.sleep(0.05)
            x, y, _ = runner.physics.pose[0]
            assert x > 0.2 and abs(y) < 1e-6  # facing east at theta 0: it drove east

            def moved_east():  # older queued telemetry is read first; look for the new position
                pos = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1)
                return pos is not None and pos.y > 0.2 and abs(pos.x) < 1e-3  # NED: east is +y

            assert wait_for(moved_east)
        finally:
            m.close()


@pytest.mark.parametrize("flavour, name", [("ardupilot", "GUID_TIMEOUT"), ("px4", "COM_OF_LOSS_T")])
def test_driver_shortens_the_setpoint_timeout_and_faults_if_it_is_changed_under_it(flavour, name):
    with vehicle(flavour=flavour) as (_, ap), driver(ap.port, setpoint_timeout_s=0.4) as d:
        assert ap.timeout_param == name
        assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
        assert ap.timeout_s == pytest.approx(0.4) and ap.counters["params_set"] == 1
        # a ground station (an allowed system id) puts the firmware default back
        gcs = new_packer(load_dialect("ardupilotmega"), 255, 190, None)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.sendto(pack(gcs, gcs.param_set_encode(1, 1, name.encode(), 3.0, 9)), ("127.0.0.1", ap.port))
            assert wait_for(lambda: d.link_state is LinkState.FAULT)
        assert f"{name} changed to 3 s under us" in d.health().detail


def test_driver_with_timeout_zero_leaves_the_autopilot_parameter_alone():
    with vehicle() as (_, ap), driver(ap.port, setpoint_timeout_s=0.0) as d:
        assert wait_for(lambda: d.link_state is LinkState.ACTIVE)
        assert ap.timeout_s == 3.0 and ap.counters["rx_param_set"] == 0
