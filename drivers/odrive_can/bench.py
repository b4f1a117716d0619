"""Benchmark of one follower control cycle ending in CAN frames.

A cycle: decode a fleet VehicleState payload, ``FollowerController.step``,
then body (v, w) -> two Set_Input_Vel ``can.Message`` objects (built, not
sent: the bus is not what is measured).  Medians of per-iteration times, with
the three parts also timed on their own so a slow total can be attributed.
"""

from __future__ import annotations

import statistics
import time

import can

from drivers.odrive_can import protocol as p
from drivers.odrive_can.kinematics import DiffDriveGeometry, body_to_motor, limit_motor_speeds
from fleetctl.core.control import ControllerGains, VehicleLimits
from fleetctl.core.follower import FollowerController
from fleetctl.core.interfaces import PoseEstimate
from fleetctl.core.messages import FormationCommand, VehicleState, decode, encode_vehicle_state

ITERATIONS = 2000
DT = 0.02


def _frames(v: float, w: float, g: DiffDriveGeometry) -> list[can.Message]:
    left, right, _ = limit_motor_speeds(*body_to_motor(v, w, g), 50.0)
    out = []
    for node, vel in ((0, left), (1, right)):
        arb, data = p.set_input_vel(node, vel)
        out.append(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
    return out


def bench_can_follower_cycle(args) -> dict:
    n = ITERATIONS * (1 if getattr(args, "quick", False) else 5)
    payloads = [encode_vehicle_state(VehicleState(0, i, i * DT, 0.01 * i, 0.0, 0.0, 1.0, 0.1)) for i in range(n)]
    ctrl = FollowerController(ControllerGains(), VehicleLimits())
    ctrl.on_slot(FormationCommand(0, 0, 0.0, 1, 0, -1.5, 1.0))
    own = PoseEstimate(0.0, -1.4, 0.9, 0.05)
    g = DiffDriveGeometry(0.15, 0.6, 10.0, 1, -1)
    total, t_dec, t_step, t_enc = [], [], [], []
    clock = time.perf_counter_ns
    for i, payload in enumerate(payloads):
        now = i * DT + 0.03
        t0 = clock()
        msg = decode(payload)
        t1 = clock()
        ctrl.on_leader_state(msg)  # type: ignore[arg-type]
        cmd = ctrl.step(now, own)
        t2 = clock()
        frames = _frames(cmd.v, cmd.w, g)
        t3 = clock()
        total.append(t3 - t0)
        t_dec.append(t1 - t0)
        t_step.append(t2 - t1)
        t_enc.append(t3 - t2)
    if len(frames) != 2 or cmd.stale:  # the loop must have measured real work
        raise RuntimeError("benchmark set-up error: follower command was stale")
    med = lambda xs: round(statistics.median(xs) / 1000.0, 2)  # noqa: E731  ns -> us
    return {
        "follower_cycle_us_median_can": med(total),
        "follower_cycle_can_decode_us_median": med(t_dec),
        "follower_cycle_can_step_us_median": med(t_step),
        "follower_cycle_can_encode_us_median": med(t_enc),
        "follower_cycle_can_iterations": n,
    }
