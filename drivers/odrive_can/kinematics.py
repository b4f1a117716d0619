"""Differential-drive kinematics and wheel odometry for one motor per wheel.

Motor turns/s relate to wheel rim speed through the gear ratio (motor turns
per wheel turn) and the wheel radius; a per-side sign says which way the motor
must spin to drive that wheel forward (mirror-mounted motors usually need
-1 on one side).  Body speeds (v forward, w counter-clockwise) map to rim
speeds ``v -/+ w * track / 2`` for left/right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleetctl.core.prediction import integrate_unicycle
from fleetctl.settings import field


@dataclass(frozen=True)
class DiffDriveGeometry:
    wheel_radius_m: float = field(0.1, gt=0.0, le=5.0, doc="wheel radius (m)")
    track_width_m: float = field(0.5, gt=0.0, le=20.0, doc="distance between wheel contact points (m)")
    gear_ratio: float = field(1.0, gt=0.0, le=1000.0, doc="motor turns per wheel turn")
    left_sign: int = field(1, choices=(1, -1), doc="+1 if positive motor turns drive the left wheel forward")
    right_sign: int = field(1, choices=(1, -1), doc="+1 if positive motor turns drive the right wheel forward")

    @property
    def metres_per_motor_turn(self) -> float:
        return 2.0 * math.pi * self.wheel_radius_m / self.gear_ratio


def body_to_motor(v: float, w: float, g: DiffDriveGeometry) -> tuple[float, float]:
    """(left, right) motor speeds in turns/s for body speeds (v, w)."""
    half = 0.5 * g.track_width_m
    k = 1.0 / g.metres_per_motor_turn
    return g.left_sign * (v - w * half) * k, g.right_sign * (v + w * half) * k


def motor_to_body(left: float, right: float, g: DiffDriveGeometry) -> tuple[float, float]:
    """Body (v, w) from (left, right) motor speeds in turns/s (or motor turn deltas -> metres, radians)."""
    m = g.metres_per_motor_turn
    sl, sr = g.left_sign * left * m, g.right_sign * right * m
    return 0.5 * (sl + sr), (sr - sl) / g.track_width_m


def limit_motor_speeds(left: float, right: float, limit: float) -> tuple[float, float, bool]:
    """Scale both wheels by one factor so neither exceeds ``limit``: keeps the
    commanded curvature (clipping each wheel alone would turn a gentle arc into
    a spin)."""
    peak = max(abs(left), abs(right))
    if peak <= limit:
        return left, right, False
    s = limit / peak
    return left * s, right * s, True


class WheelOdometry:
    """Dead reckoning from the two motors' position estimates.

    The two estimates arrive in separate frames; a step is integrated once both
    wheels have reported since the last step, from the change in motor turns
    (positions, not speeds, so dropped frames cost no distance).  A jump larger
    than ``max_step_turns`` (an axis reboot resets its position, float32
    positions lose resolution far from zero) re-baselines instead of teleporting
    the vehicle, and is counted.
    """

    def __init__(self, geometry: DiffDriveGeometry, start_pose: tuple[float, float, float], max_step_turns: float):
        self.g = geometry
        self.pose = np.array(start_pose, dtype=float)
        self.max_step_turns = max_step_turns
        self._base: list[float] | None = None
        self._latest: list[float | None] = [None, None]
        self._fresh = [False, False]
        self.steps = 0
        self.jumps = 0

    def update(self, side: int, pos_turns: float) -> bool:
        """Record one wheel's position (side 0 = left, 1 = right); True if the pose moved."""
        self._latest[side] = pos_turns
        self._fresh[side] = True
        if not (self._fresh[0] and self._fresh[1]):
            return False
        latest = [float(self._latest[0]), float(self._latest[1])]  # both set once both are fresh
        self._fresh = [False, False]
        base, self._base = self._base, latest
        if base is None:
            return False  # first pair: the baseline, no motion yet
        dl, dr = latest[0] - base[0], latest[1] - base[1]
        if max(abs(dl), abs(dr)) > self.max_step_turns:
            self.jumps += 1
            return False
        ds, dth = motor_to_body(dl, dr, self.g)
        # constant-curvature arc over the step: exact for a constant (v, w)
        self.pose = integrate_unicycle(self.pose, ds, dth, 1.0)
        self.steps += 1
        return True
