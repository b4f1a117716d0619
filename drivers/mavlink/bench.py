"""Benchmark of one follower control cycle on the MAVLink driver's code path:
decode a fleet VehicleState, step the FollowerController, and encode the
driver's SET_POSITION_TARGET_LOCAL_NED frame (bytes only, no socket).

Reported as medians of per-iteration ``perf_counter_ns`` timings; the parts
are timed separately too so a slow total can be attributed.
"""

from __future__ import annotations

import statistics
import time

from drivers.mavlink import frames
from drivers.mavlink.codec import encode_velocity_yaw_rate, load_dialect, new_packer
from fleetctl.core.control import ControllerGains, VehicleLimits
from fleetctl.core.follower import FollowerController
from fleetctl.core.interfaces import PoseEstimate
from fleetctl.core.messages import FormationCommand, VehicleState, decode, encode_vehicle_state


def bench_mavlink_follower_cycle(args) -> dict:
    n = 2000 if getattr(args, "quick", False) else 10000
    ctrl = FollowerController(ControllerGains(), VehicleLimits())
    ctrl.on_slot(FormationCommand(0, 0, 0.0, 1, 0, lx=-5.0, ly=3.0))
    tx = new_packer(load_dialect("ardupilotmega"), 245, 191, None)
    own = PoseEstimate(0.0, -4.0, 2.5, 0.1, 1.0, 0.0)
    payloads = [encode_vehicle_state(VehicleState(0, i, 1.0 + 0.01 * i, 0.01 * i, 0.0, 0.05, 1.0, 0.02)) for i in range(n)]
    total, t_decode, t_step, t_encode = [], [], [], []
    clock = time.perf_counter_ns
    for i, payload in enumerate(payloads):
        now = 1.0 + 0.01 * i + 0.02
        t0 = clock()
        ctrl.on_leader_state(decode(payload))
        t1 = clock()
        cmd = ctrl.step(now, own)
        t2 = clock()
        vx, yaw_rate = frames.command_to_mavlink(cmd.v, cmd.w)
        encode_velocity_yaw_rate(tx, 1, 1, i, vx, yaw_rate)
        t3 = clock()
        total.append(t3 - t0)
        t_decode.append(t1 - t0)
        t_step.append(t2 - t1)
        t_encode.append(t3 - t2)
    us = lambda xs: round(statistics.median(xs) / 1000.0, 2)  # noqa: E731
    return {
        "follower_cycle_us_median_mavlink": us(total),
        "follower_cycle_mavlink_breakdown_us_median": {"decode": us(t_decode), "follower_step": us(t_step), "encode_setpoint": us(t_encode)},
        "follower_cycle_mavlink_iterations": n,
    }
