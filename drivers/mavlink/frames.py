"""Conversions between MAVLink's frames and the fleet's (pure functions).

World frame.  MAVLink's LOCAL_NED has x north, y east, z down and yaw measured
from north, clockwise seen from above.  The fleet's world frame is ENU-like:
x east, y north, theta from east, counter-clockwise.  So

    x_enu = y_ned (east)        y_enu = x_ned (north)
    theta_enu = pi/2 - yaw_ned  (wrapped to [-pi, pi))

and the map is its own inverse (swap the axes back, yaw = pi/2 - theta).

Body frame.  MAVLink's BODY_NED / BODY_FRD has x forward, y right, z down, so
a positive yaw rate turns right (clockwise from above).  The fleet's body
frame is x forward, y left, w counter-clockwise, hence ``yaw_rate = -w`` and
bearings flip sign: a sensor sector at ``a`` degrees clockwise of forward is
at ``-a`` in fleet bearings.
"""

from __future__ import annotations

import math

import numpy as np

from fleetctl.core.interfaces import RangeScan

UINT16_MAX = 0xFFFF
MAV_FRAME_GLOBAL = 0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def ned_to_enu(north: float, east: float, yaw_ned: float) -> tuple[float, float, float]:
    return east, north, wrap(math.pi / 2.0 - yaw_ned)


def enu_to_ned(x: float, y: float, theta: float) -> tuple[float, float, float]:
    return y, x, wrap(math.pi / 2.0 - theta)


def body_speed_from_ned(vn: float, ve: float, yaw_ned: float) -> float:
    """Forward speed: the NED ground velocity projected on the heading."""
    return vn * math.cos(yaw_ned) + ve * math.sin(yaw_ned)


def command_to_mavlink(v: float, w: float) -> tuple[float, float]:
    """Fleet (v forward, w CCW) to MAVLink body (vx forward, yaw_rate clockwise)."""
    return v, -w


def obstacle_distance_to_scan(
    stamp_s: float,
    distances_cm,
    increment_deg: float,
    angle_offset_deg: float,
    min_cm: int,
    max_cm: int,
    frame: int,
    yaw_ned: float | None,
) -> RangeScan | None:
    """OBSTACLE_DISTANCE to a body-frame :class:`RangeScan`, or None if unusable.

    MAVLink semantics: ``distances[i]`` (cm) is the sector at ``angle_offset +
    i * increment`` degrees *clockwise*; ``UINT16_MAX`` = unknown / not used,
    ``max_distance + 1`` = no obstacle in range.  Both become NaN, as do values
    outside [min_distance, max_distance].  Sectors are referenced to forward
    for MAV_FRAME_BODY_FRD and to north for MAV_FRAME_GLOBAL / LOCAL_NED (the
    default); a north-referenced scan needs the current yaw to be rotated into
    the body.  Trailing unused sectors are cut, and the array is reversed so
    the scan's increment is positive (counter-clockwise).
    """
    d = np.asarray(distances_cm, dtype=float)
    if not (math.isfinite(increment_deg) and math.isfinite(angle_offset_deg)) or increment_deg <= 0.0:
        return None
    if max_cm <= 0 or min_cm > max_cm:
        return None
    used = np.nonzero(d != UINT16_MAX)[0]
    if len(used) == 0:
        return None
    n = min(int(used[-1]) + 1, int(math.floor(360.0 / increment_deg + 1e-9)))
    if n < 1:
        return None
    d = d[:n]
    ranges = np.where((d >= min_cm) & (d <= max_cm), d / 100.0, np.nan)
    offset_cw = angle_offset_deg
    if frame in (MAV_FRAME_GLOBAL, MAV_FRAME_LOCAL_NED):
        if yaw_ned is None:
            return None
        offset_cw -= math.degrees(yaw_ned)  # north-referenced -> forward-referenced
    elif frame != MAV_FRAME_BODY_FRD:
        return None
    last_cw = offset_cw + (n - 1) * increment_deg
    return RangeScan(
        stamp_s=stamp_s,
        first_bearing_rad=wrap(-math.radians(last_cw)),
        increment_rad=math.radians(increment_deg),
        ranges_m=ranges[::-1].copy(),
        min_range_m=min_cm / 100.0,
        max_range_m=max_cm / 100.0,
    )


# MAV_SENSOR_ORIENTATION 0..7 are yaw rotations of 45 deg steps, clockwise:
# 0 forward, 2 right (yaw 90), 4 back, 6 left (yaw 270).
DISTANCE_SENSOR_SECTORS = 8


def distance_sensors_to_scan(stamp_s: float, readings: dict[int, tuple[float, float, float]]) -> RangeScan | None:
    """Latest DISTANCE_SENSOR reading per horizontal orientation -> 8-sector scan.

    ``readings[orientation] = (range_m or NaN, min_m, max_m)``.  Sector k is at
    ``k * 45`` degrees counter-clockwise, i.e. orientation ``(8 - k) % 8``.
    """
    if not readings:
        return None
    ranges = np.full(DISTANCE_SENSOR_SECTORS, np.nan)
    lo, hi = math.inf, 0.0
    for orient, (r, mn, mx) in readings.items():
        ranges[(DISTANCE_SENSOR_SECTORS - orient) % DISTANCE_SENSOR_SECTORS] = r
        lo, hi = min(lo, mn), max(hi, mx)
    return RangeScan(stamp_s, 0.0, 2.0 * math.pi / DISTANCE_SENSOR_SECTORS, ranges, lo, hi)
