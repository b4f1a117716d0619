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

from fleetctl.core.prediction import integrate_unicycle, integrate_unicycle_one
from fleetctl.settings import field

# Up to this many vehicles a physics step runs vehicle by vehicle in plain floats:
# numpy's per-call overhead makes the array step about 3x slower at 5 vehicles
# and breaks even near 15 (both give the same numbers to the bit).
SCALAR_STEP_MAX_VEHICLES = 12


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
        if len(self.pose) <= SCALAR_STEP_MAX_VEHICLES:  # self.n, without the property's call
            try:
                self._step_scalar(dt)
                return
            except ValueError:  # an infinite speed or angle (math raises): numpy's NaN semantics for this step
                pass
        self._step_arrays(dt)

    def _step_scalar(self, dt: float) -> None:
        """:meth:`_step_arrays` vehicle by vehicle: the same operations in the same order."""
        a = self.actuator
        flat, vs, ws = [], [], []  # poses as one flat list: numpy builds a 1-D array from it 4x faster than (n, 3) from tuples
        if not a.tau_s > 0.0 and a.accel_max_mps2 is None and a.yaw_accel_max_radps2 is None:
            # perfect speed control (no lag, no limit): the speeds are the commands, held over the step,
            # as below with v_new = v_mid = v_cmd, without the per-vehicle bookkeeping of the general case
            for (x, y, th), v_cmd, w_cmd in zip(self.pose.tolist(), self.v_cmd.tolist(), self.w_cmd.tolist()):
                flat.extend(integrate_unicycle_one(x, y, th, v_cmd, w_cmd, dt))
            self.pose = np.fromiter(flat, float, len(flat)).reshape(-1, 3)  # as np.array(flat), without its shape discovery: 40 % cheaper
            self.v, self.w = self.v_cmd.copy(), self.w_cmd.copy()
            return
        lag = a.tau_s > 0.0
        alpha = 1.0 - math.exp(-dt / a.tau_s) if lag else 0.0
        v_lim = a.accel_max_mps2 * dt if a.accel_max_mps2 is not None else None
        w_lim = a.yaw_accel_max_radps2 * dt if a.yaw_accel_max_radps2 is not None else None
        v_trapezoid = lag or bool(a.accel_max_mps2)
        w_trapezoid = lag or bool(a.yaw_accel_max_radps2)
        for (x, y, th), v, w, v_cmd, w_cmd in zip(self.pose.tolist(), self.v.tolist(), self.w.tolist(), self.v_cmd.tolist(), self.w_cmd.tolist()):
            v_new, w_new = (v + (v_cmd - v) * alpha, w + (w_cmd - w) * alpha) if lag else (v_cmd, w_cmd)
            if v_lim is not None:
                v_new = v + min(max(v_new - v, -v_lim), v_lim)
            if w_lim is not None:
                w_new = w + min(max(w_new - w, -w_lim), w_lim)
            v_mid = 0.5 * (v + v_new) if v_trapezoid else v_new
            w_mid = 0.5 * (w + w_new) if w_trapezoid else w_new
            flat.extend(integrate_unicycle_one(x, y, th, v_mid, w_mid, dt))
            vs.append(v_new)
            ws.append(w_new)
        self.pose = np.fromiter(flat, float, len(flat)).reshape(-1, 3)
        self.v, self.w = np.fromiter(vs, float, len(vs)), np.fromiter(ws, float, len(ws))

    def _step_arrays(self, dt: float) -> None:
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
