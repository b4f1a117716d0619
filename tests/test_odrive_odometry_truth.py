"""Odometry of a CAN vehicle agrees with the simulator's ground truth when the
real-time runner's ticks are late: the emulated encoders turn for the time that
really passed, so the body must move by exactly what its wheels did, not by
the runner's nominal physics step (the launch's followers used to end 0.003 rad
off in heading after the narrowing reshape and drift sideways from then on)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from drivers.odrive_can import BusConfig, OdriveCanConfig, OdriveCanDriver
from sim_backend.odrive_axis import AxisConfig
from sim_backend.odrive_emulator import attach_can_vehicles
from sim_backend.realtime import RealtimeRunner, RealtimeSpec
from sim_backend.vehicle import ActuatorModel

_channels = itertools.count()
DT = 0.01
START = (3.0, -2.0, 0.4)


def _late_ticks(seconds: float, rng: np.random.Generator) -> list[float]:
    """Tick times of a runner on a loaded machine: on schedule on average, but
    jittered by up to 15 ms, and one 0.2 s stall in the middle of a turn."""
    ticks, k = [], 0
    while k * DT < seconds:
        t = k * DT + (0.2 if k == 150 else 0.0) + float(rng.uniform(0.0, 0.015))
        ticks.append(max(t, ticks[-1] if ticks else 0.0))
        k += 21 if k == 150 else 1  # the runner skips the steps it missed
    return ticks


class _Truth:
    """Attached after the emulator: the ground pose at a tick once the wheels have moved it
    (the runner's physics step afterwards only predicts the next tick)."""

    def __init__(self, runner: RealtimeRunner):
        self.physics, self.pose = runner.physics, None

    def step(self, now: float) -> None:
        self.pose = self.physics.pose[0].copy()

    def close(self) -> None:
        pass


def _drive_s_curve(runner: RealtimeRunner, ticks: list[float], ch: str) -> OdriveCanDriver:
    clock = [ticks[0]]
    drv = OdriveCanDriver(OdriveCanConfig(bus=BusConfig(interface="virtual", channel=ch), start_pose=START),
                          clock=lambda: clock[0], threaded=False)
    next_cmd = -math.inf
    for t in ticks:
        clock[0] = t
        runner.tick(t)
        drv.poll()
        if t >= next_cmd:  # the node's 20 Hz control loop: turn one way, then back
            drv.command(1.2, 0.6 * math.sin(2.0 * math.pi * t / 3.0), t)
            next_cmd = t + 0.05
    for _ in range(3):  # the last estimates in flight
        drv.poll()
    return drv


@pytest.mark.parametrize("seed", [0, 1])
def test_odometry_matches_the_ground_truth_through_late_ticks_and_a_stall(seed):
    ch = f"odrive-truth-{seed}-{next(_channels)}"
    actuator = ActuatorModel(tau_s=0.2, accel_max_mps2=3.0)  # the narrowing scenario's vehicle
    runner = RealtimeRunner(RealtimeSpec(1, np.array([START]), actuator, DT))
    ticks = _late_ticks(4.0, np.random.default_rng(seed))
    attach_can_vehicles(runner, "virtual", ch, now_s=ticks[0], axis_config=AxisConfig(tau_s=actuator.tau_s),
                        no_slip=True)
    probe = _Truth(runner)
    runner.attach(0, probe)
    drv = _drive_s_curve(runner, ticks, ch)
    try:
        est, truth = drv.pose(), probe.pose
        assert est is not None and drv.counters.get("odometry_jumps", 0) == 0
        assert math.hypot(truth[0] - START[0], truth[1] - START[1]) > 3.0  # it really drove the curve
        assert abs(math.remainder(est.theta - truth[2], math.tau)) < 1e-4
        assert math.hypot(est.x - truth[0], est.y - truth[1]) < 0.01
    finally:
        drv.close()
        runner.close()
