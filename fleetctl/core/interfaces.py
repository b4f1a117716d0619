"""Small typed interfaces between the core, the nodes and the drivers.

A node program holds one :class:`MotionDriver`, one :class:`PoseSource` and,
on a leader, one :class:`RangeSource`.  Drivers (``drivers``) and the SITL
emulators (``sim_backend``) implement them; the core never imports either.
Drivers are found by name through :mod:`fleetctl.registry`.

Frames: every pose is in the fleet's world frame (x east, y north, theta
counter-clockwise from east, radians); every scan is in the vehicle's body frame
(x forward, y left, bearings counter-clockwise from forward).  Drivers convert
from their wire conventions (NED, FRD, clockwise bearings) at the boundary.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Mapping, NamedTuple, Protocol, runtime_checkable

import numpy as np


class HealthState(enum.Enum):
    """Driver state. There is no "unknown is fine": a driver that has not yet
    heard from its hardware reports CONNECTING, never OK."""

    CONNECTING = "connecting"
    OK = "ok"
    DEGRADED = "degraded"  # working, but counters of rejected input are rising
    FAULT = "fault"  # hardware said error, or went silent; motion not possible
    STOPPED = "stopped"  # closed by us


@dataclass(frozen=True)
class Health:
    state: HealthState
    detail: str = ""
    counters: Mapping[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.state is HealthState.OK


class PoseEstimate(NamedTuple):
    """A stamped pose in the world frame, with body speeds when the source knows them.

    Immutable; a named tuple because every vehicle builds two per control tick
    (the source's, and the node's prediction to "now"), in a third of the time
    a frozen dataclass takes."""

    stamp_s: float
    x: float
    y: float
    theta: float
    v: float = math.nan
    w: float = math.nan

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])


@dataclass(frozen=True)
class RangeScan:
    """A planar range scan in the body frame, sectors like MAVLink OBSTACLE_DISTANCE.

    ``ranges_m[i]`` is the distance seen in the sector centred at bearing
    ``first_bearing_rad + i * increment_rad`` (counter-clockwise from forward);
    NaN means "no return in range" (not zero, not max range: the estimator must
    tell an open road from a blind sensor).
    """

    stamp_s: float
    first_bearing_rad: float
    increment_rad: float
    ranges_m: np.ndarray
    min_range_m: float
    max_range_m: float

    @property
    def bearings_rad(self) -> np.ndarray:
        return self.first_bearing_rad + self.increment_rad * np.arange(len(self.ranges_m))


@runtime_checkable
class MotionDriver(Protocol):
    """Commands body speed v (m/s, forward) and yaw rate w (rad/s, CCW)."""

    name: str

    def command(self, v: float, w: float, stamp_s: float) -> None:
        """Send one setpoint. Called at the control rate; this call is what
        feeds the hardware's watchdog, so telemetry must never call it."""

    def stop(self) -> None:
        """Command zero motion now (best effort, never raises)."""

    def health(self) -> Health: ...

    def close(self) -> None: ...


@runtime_checkable
class PoseSource(Protocol):
    def pose(self) -> PoseEstimate | None:
        """Latest pose, or None if none has been received yet."""


@runtime_checkable
class RangeSource(Protocol):
    def scan(self) -> RangeScan | None:
        """Latest scan, or None if none has been received yet."""
