"""A CAN vehicle's scanner: the emulator's OBSTACLE_DISTANCE stream
(sim_backend.mavlink_sensors.ScanStreamer) read by the odrive-can driver's
scanner source (drivers.odrive_can.scanner) over real loopback UDP."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.odrive_can.scanner import ScannerConfig, UdpScanSource
from fleetctl.core.interfaces import RangeScan
from fleetctl.scenario import load_scenario
from sim_backend.mavlink_sensors import ScanStreamer
from sim_backend.range_sensor import RangeSensor
from sim_backend.world import World


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_scan(source: UdpScanSource, timeout_s: float = 3.0) -> RangeScan | None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        scan = source.scan()
        if scan is not None:
            return scan
        time.sleep(0.01)
    return None


def test_a_scan_of_the_narrowing_road_crosses_the_wire_sector_by_sector():
    sc = load_scenario("narrowing")
    sensor = RangeSensor(sc.sensor)
    world = World(sc.world)
    pose = sc.initial_poses()[0]
    truth = sensor.scan(pose, world, 0.0, np.random.default_rng(1))
    port = _free_udp_port()
    source = UdpScanSource(ScannerConfig(udp_port=port, system_id=1))
    streamer = ScanStreamer(lambda: truth, port, sc.sensor.rate_hz, system_id=1)
    try:
        streamer.step(time.monotonic())
        got = _wait_scan(source)
    finally:
        streamer.close()
        source.close()
    assert got is not None and source.counters["scans"] == 1
    assert len(got.ranges_m) == len(truth.ranges_m) == 72
    # same bearings (within float32 degrees), ranges to the centimetre, the same sectors without a return
    bearing = lambda s: (s.first_bearing_rad + s.increment_rad * np.arange(len(s.ranges_m)) + np.pi) % (2 * np.pi) - np.pi
    assert np.allclose(np.sort(bearing(got)), np.sort(bearing(truth)), atol=1e-4)
    order_got, order_truth = np.argsort(bearing(got)), np.argsort(bearing(truth))
    a, b = got.ranges_m[order_got], truth.ranges_m[order_truth]
    assert np.array_equal(np.isnan(a), np.isnan(b)) and np.isfinite(a).sum() > 10
    assert np.nanmax(np.abs(a - b)) <= 0.006


def test_frames_from_another_system_and_stale_scans_are_not_scans():
    port = _free_udp_port()
    now = [100.0]
    source = UdpScanSource(ScannerConfig(udp_port=port, system_id=3, fresh_s=0.5), clock=lambda: now[0])
    scan = RangeScan(0.0, -np.pi, 2 * np.pi / 72, np.full(72, 10.0), 0.2, 60.0)
    try:
        other = ScanStreamer(lambda: scan, port, 10.0, system_id=2)
        other.step(0.0)
        ours = ScanStreamer(lambda: scan, port, 10.0, system_id=3)
        time.sleep(0.05)
        assert source.scan() is None and source.counters["rejected_system_id"] == 1
        ours.step(0.0)
        time.sleep(0.05)
        assert source.scan() is not None
        now[0] += 0.6  # nothing new for longer than fresh_s
        assert source.scan() is None
    finally:
        other.close(), ours.close(), source.close()


@given(st.lists(st.binary(min_size=0, max_size=300), min_size=1, max_size=20))
def test_garbage_datagrams_are_counted_never_raised(datagrams):
    source = UdpScanSource.__new__(UdpScanSource)  # no socket: feed the datagram path directly
    from collections import Counter

    from drivers.mavlink.codec import Framer, load_dialect

    source.config = ScannerConfig(udp_port=1)
    source.counters = Counter()
    source._framer = Framer(load_dialect("ardupilotmega"))
    source._latest = None
    for data in datagrams:
        source._on_datagram(b"\xfd" + data, 1.0)  # start with the MAVLink 2 marker: reach the framer's checks
    assert source._latest is None
    assert source.counters.get("scans", 0) == 0


def test_the_odrive_driver_reports_its_scanner_as_a_range_source():
    import can

    from drivers.odrive_can import BusConfig, OdriveCanConfig, OdriveCanDriver

    port = _free_udp_port()
    scan = RangeScan(0.0, -np.pi, 2 * np.pi / 72, np.full(72, 7.5), 0.2, 60.0)
    bus = can.Bus(interface="virtual", channel=f"scanner-{port}")
    drv = OdriveCanDriver(OdriveCanConfig(bus=BusConfig(interface="virtual", channel="x"), scanner=ScannerConfig(udp_port=port)),
                          bus=bus, threaded=False)
    streamer = ScanStreamer(lambda: scan, port, 10.0)
    try:
        assert drv.scan() is None
        streamer.step(0.0)
        end = time.monotonic() + 3.0
        got = None
        while got is None and time.monotonic() < end:
            got = drv.scan()
            time.sleep(0.01)
        assert got is not None and np.allclose(got.ranges_m, 7.5)
        assert drv.counters["scanner_scans"] == 1
    finally:
        streamer.close()
        drv.close()
        bus.shutdown()
    with pytest.raises(OSError):  # the port is still ours until close: a second listener is refused
        a = UdpScanSource(ScannerConfig(udp_port=port))
        try:
            UdpScanSource(ScannerConfig(udp_port=port))
        finally:
            a.close()
