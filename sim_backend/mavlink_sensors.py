"""Emulator side of the range telemetry: RangeScan -> OBSTACLE_DISTANCE / DISTANCE_SENSOR fields.

Written independently of ``drivers.mavlink.frames`` on purpose (the two sides
of the wire must not share a conversion, or one bug would cancel out).

OBSTACLE_DISTANCE (MAVLink common): up to 72 uint16 distances in cm, sector i
at ``angle_offset + i * increment_f`` degrees *clockwise* of forward in
MAV_FRAME_BODY_FRD; ``max_distance + 1`` = nothing in range, ``UINT16_MAX`` =
sector not used.  Fleet scans are counter-clockwise, so the order is reversed.
"""

from __future__ import annotations

import math
import socket
from collections import Counter
from dataclasses import dataclass

import numpy as np

from fleetctl.core.interfaces import RangeScan

SECTORS = 72
NOT_USED = 0xFFFF
MAV_FRAME_BODY_FRD = 12
MAV_DISTANCE_SENSOR_LASER = 0
MAV_SENSOR_ROTATION_NONE = 0  # forward


@dataclass(frozen=True)
class ObstacleFields:
    distances: list[int]
    increment_f: float
    angle_offset: float
    min_distance: int
    max_distance: int


def _cm_limits(scan: RangeScan) -> tuple[int, int]:
    max_cm = int(min(max(scan.max_range_m * 100.0, 1.0), NOT_USED - 2))
    min_cm = int(min(max(scan.min_range_m * 100.0, 0.0), max_cm))
    return min_cm, max_cm


def _to_cm(r: float, min_cm: int, max_cm: int) -> int:
    if not math.isfinite(r) or r * 100.0 > max_cm:
        return max_cm + 1  # no obstacle in range
    return int(min(max(round(r * 100.0), 0), max_cm))


def obstacle_fields(scan: RangeScan) -> ObstacleFields | None:
    ranges = np.asarray(scan.ranges_m, dtype=float)
    n = len(ranges)
    if n == 0 or not scan.increment_rad > 0.0:
        return None
    group = math.ceil(n / SECTORS)  # more samples than sectors: keep the nearest of each group
    m = math.ceil(n / group)
    padded = np.full(m * group, np.nan)
    padded[:n] = ranges
    blocks = padded.reshape(m, group)
    with np.errstate(all="ignore"):
        nearest = np.where(np.all(np.isnan(blocks), axis=1), np.nan, np.nanmin(np.where(np.isnan(blocks), np.inf, blocks), axis=1))
    inc_deg = math.degrees(scan.increment_rad) * group
    # centre of the last (most counter-clockwise) reduced sector, in clockwise degrees
    last_ccw = scan.first_bearing_rad + ((m - 1) * group + (group - 1) / 2.0) * scan.increment_rad
    offset = (-math.degrees(last_ccw) + 180.0) % 360.0 - 180.0
    min_cm, max_cm = _cm_limits(scan)
    dist = [_to_cm(r, min_cm, max_cm) for r in nearest[::-1]]
    dist += [NOT_USED] * (SECTORS - len(dist))
    return ObstacleFields(dist, inc_deg, offset, min_cm, max_cm)


def forward_distance_cm(scan: RangeScan) -> tuple[int, int, int] | None:
    """(current, min, max) in cm of the sample looking straight ahead, if any."""
    ranges = np.asarray(scan.ranges_m, dtype=float)
    if len(ranges) == 0:
        return None
    bearings = scan.first_bearing_rad + scan.increment_rad * np.arange(len(ranges))
    off = np.abs((bearings + np.pi) % (2 * np.pi) - np.pi)
    i = int(np.argmin(off))
    if off[i] > max(abs(scan.increment_rad), 1e-6):
        return None
    min_cm, max_cm = _cm_limits(scan)
    return _to_cm(float(ranges[i]), min_cm, max_cm), min_cm, max_cm


class ScanStreamer:
    """A scanner that reports over UDP on its own, not through an autopilot:
    OBSTACLE_DISTANCE (MAVLink 2, unsigned, this module's fields) sent to
    ``(host, port)`` at ``rate_hz``.  Stands in for the range sensor of a
    vehicle whose motors are on CAN; attached to the runner like hardware."""

    def __init__(self, provider, port: int, rate_hz: float, *, host: str = "127.0.0.1", system_id: int = 1,
                 component_id: int = 158):  # MAV_COMP_ID_PERIPHERAL
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        self.provider, self.target, self.period_s = provider, (host, port), 1.0 / rate_hz
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self._tx = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._next_s = -math.inf
        self.counters: Counter[str] = Counter()

    def step(self, now: float) -> None:
        if now < self._next_s:
            return
        self._next_s = now + self.period_s
        scan = self.provider()
        fields = obstacle_fields(scan) if scan is not None else None
        if fields is None:
            return
        msg = self._tx.obstacle_distance_encode(int(now * 1e6), MAV_DISTANCE_SENSOR_LASER, fields.distances, 0,
                                                fields.min_distance, fields.max_distance, fields.increment_f,
                                                fields.angle_offset, MAV_FRAME_BODY_FRD)
        try:
            self.sock.sendto(bytes(msg.pack(self._tx)), self.target)
            self.counters["tx"] += 1
        except OSError:  # nobody listening yet (ECONNREFUSED on loopback): the next scan tries again
            self.counters["tx_errors"] += 1
        self._tx.seq = (self._tx.seq + 1) % 256

    def close(self) -> None:
        self.sock.close()
