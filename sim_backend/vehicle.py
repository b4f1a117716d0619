"""Unicycle vehicles with optional actuator dynamics, vectorised over a fleet.

State per vehicle: axle pose (x, y, theta) and actual body speeds (v, w).
Each physics step the actual speeds move towards the commanded ones through a
first-order lag (time constant ``tau``; 0 = perfect speed control, the paper's
assumption), then acceleration limits clip the change, then the pose moves
along the exact arc for that step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleetctl.core.prediction import integrate_unicycle
from fleetctl.settings import field


@dataclass(frozen=True)
class ActuatorModel:
    tau_s: float = field(0.0, ge=0.0, le=10.0, doc="first-order speed lag; 0 = perfect speed control")
    accel_max_mps2: float | None = field(None, gt=0.0, doc="linear acceleration limit; absent = none")
    yaw_accel_max_radps2: float | None = field(None, gt=0.0, doc="yaw acceleration limit; absent = none")


class FleetPhysics:
    """Vehicles 0..n-1. ``command`` sets setpoints; ``step`` advances physics."""

    def __init__(self, poses: np.ndarray, actuator: ActuatorModel, v0: np.ndarray | None = None):
        self.pose = np.array(poses, dtype=float).reshape(-1, 3)
        n = len(self.pose)
        self.v = np.zeros(n) if v0 is None else np.array(v0, dtype=float)
        self.w = np.zeros(n)
        self.v_cmd = self.v.copy()
        self.w_cmd = np.zeros(n)
        self.actuator = actuator

    @property
    def n(self) -> int:
        return len(self.pose)

    def command(self, index: np.ndarray | slice | int, v: np.ndarray | float, w: np.ndarray | float) -> None:
        self.v_cmd[index] = v
        self.w_cmd[index] = w

    def step(self, dt: float) -> None:
        a = self.actuator
        if a.tau_s > 0.0:
            alpha = 1.0 - math.exp(-dt / a.tau_s)
            v_new = self.v + (self.v_cmd - self.v) * alpha
            w_new = self.w + (self.w_cmd - self.w) * alpha
        else:
            v_new, w_new = self.v_cmd.copy(), self.w_cmd.copy()
        if a.accel_max_mps2 is not None:
            lim = a.accel_max_mps2 * dt
            v_new = self.v + np.clip(v_new - self.v, -lim, lim)
        if a.yaw_accel_max_radps2 is not None:
            lim = a.yaw_accel_max_radps2 * dt
            w_new = self.w + np.clip(w_new - self.w, -lim, lim)
        # trapezoidal speeds over the step keep the lagged model second-order accurate
        v_mid = 0.5 * (self.v + v_new) if a.tau_s > 0.0 or a.accel_max_mps2 else v_new
        w_mid = 0.5 * (self.w + w_new) if a.tau_s > 0.0 or a.yaw_accel_max_radps2 else w_new
        self.pose = integrate_unicycle(self.pose, v_mid, w_mid, dt)
        self.v, self.w = v_new, w_new
