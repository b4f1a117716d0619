"""A CAN vehicle as ``fleetctl sitl`` / ``fleetctl launch`` emulate it: the
body moves as its wheels turn (no slip), so the driver's wheel odometry agrees
with the ground truth; with the physics' own speed lag on top of the axes'
(the old model) the odometry drifted by what the lag swallowed."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from drivers.odrive_can import BusConfig, OdriveCanConfig, OdriveCanDriver
from sim_backend.odrive_axis import AxisConfig
from sim_backend.odrive_emulator import CanVehicleEmulator, WheelParams
from sim_backend.vehicle import ActuatorModel, FleetPhysics


def _drive(no_slip: bool, channel: str) -> float:
    clock = [0.0]
    physics = FleetPhysics(np.zeros((1, 3)), ActuatorModel(tau_s=0.2, accel_max_mps2=3.0))
    emu_bus, drv_bus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    emu = CanVehicleEmulator(emu_bus, 0, 1, WheelParams(), physics, 0, axis_config=AxisConfig(tau_s=0.2, watchdog_timeout_s=0.0),
                             no_slip=no_slip)
    drv = OdriveCanDriver(OdriveCanConfig(bus=BusConfig(interface="virtual", channel=channel)), bus=drv_bus,
                          clock=lambda: clock[0], threaded=False)
    try:
        dt = 0.01
        for k in range(3000):  # 30 s: speed changes and turns, where a lag shows
            t = clock[0] = k * dt
            v = 1.5 + math.sin(0.7 * t)
            w = 0.4 * math.sin(0.3 * t)
            if k % 5 == 0:
                drv.command(v, w, t)
            emu.step(t)
            drv.poll()
            if k < 2999:  # after the last estimates the physics' step would only predict the next tick
                physics.step(dt)
        p = drv.pose()
        return float(np.hypot(p.x - physics.pose[0, 0], p.y - physics.pose[0, 1]))
    finally:
        drv.close()
        emu.close()
        emu_bus.shutdown()
        drv_bus.shutdown()


def test_wheel_odometry_agrees_with_the_ground_when_the_wheels_move_the_body():
    drift_no_slip = _drive(True, "no-slip")
    drift_lagged = _drive(False, "lagged")
    print(f"\nodometry vs truth after 30 s: no slip {drift_no_slip:.3f} m, physics lag on top {drift_lagged:.3f} m")
    assert drift_no_slip < 0.001
    assert drift_lagged > 4 * drift_no_slip  # the old model: encoders and ground disagree
