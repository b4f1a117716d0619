"""A differential-drive vehicle's two ODrive axes on a python-can bus, for SITL.

:class:`CanVehicleEmulator` joins a left and a right :class:`EmulatedAxis`
to a bus and to one vehicle of a :class:`~sim_backend.vehicle.FleetPhysics`:
each ``step(now_s)`` it answers the frames waiting on the bus, advances both
wheels, writes the resulting body (v, w) into the physics as that vehicle's
command and sends the frames due (Heartbeat, Get_Encoder_Estimates).  It reads
nothing back from the physics: the encoders integrate the emulated wheel
speeds, as real encoders know nothing of the world either.  With ``no_slip``
the body moves exactly as its wheels turned: each step the emulator moves its
vehicle's pose along the arc of the two wheels' position changes (the axes
integrate the time that really passed, which on a late or stalled tick of a
real-time runner is not the runner's nominal physics step).

Node ids for a fleet on one bus: vehicle ``i`` has its left axis at node
``2*i`` and its right axis at node ``2*i + 1`` (:func:`fleet_node_ids`).
CANSimple has 64 node ids (0..63), so one bus carries at most 32 vehicles;
a larger fleet uses one channel per group of 32 (or per vehicle, as real
vehicles each have their own bus).  Vehicles sharing one python-can bus
object are stepped with :func:`step_shared`, which reads the bus once per
tick and hands every frame to every vehicle.

Fault injection (attributes, switched at run time): per axis ``faults``
(drop heartbeats, mute, motor error flag) and ``inject_error(bits)``; per
vehicle ``drop_probability`` and ``delay_s`` for everything sent,
``bus_off`` (answers nothing, discards what it hears and sends error frames
with the Linux CAN_ERR_BUSOFF class, as a local controller would report) and
``garbage_per_step`` (random frames from this vehicle's node ids).

This module does not import ``drivers``: it has its own codec
(:mod:`sim_backend.odrive_frames`).
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import json
import math
import random
import struct
import sys
import time
from collections import Counter
from dataclasses import dataclass

import can
import numpy as np

from fleetctl.conventions import can_node_ids
from fleetctl.core.prediction import integrate_unicycle
from fleetctl.settings import field
from sim_backend import odrive_frames as f
from sim_backend.odrive_axis import AxisConfig, EmulatedAxis
from sim_backend.vehicle import ActuatorModel, FleetPhysics

MAX_RX_PER_STEP = 10_000  # bound the work of one step whatever floods the bus


fleet_node_ids = can_node_ids  # (left, right) node ids of a vehicle on a shared bus: the fleet's convention


@dataclass(frozen=True)
class WheelParams:
    wheel_radius_m: float = field(0.1, gt=0.0, le=5.0)
    track_width_m: float = field(0.5, gt=0.0, le=20.0)
    gear_ratio: float = field(1.0, gt=0.0, le=1000.0, doc="motor turns per wheel turn")
    left_sign: int = field(1, choices=(1, -1))
    right_sign: int = field(1, choices=(1, -1))

    def body_speeds(self, left_turns_s: float, right_turns_s: float) -> tuple[float, float]:
        k = 2.0 * math.pi * self.wheel_radius_m / self.gear_ratio
        vl, vr = self.left_sign * left_turns_s * k, self.right_sign * right_turns_s * k
        return 0.5 * (vl + vr), (vr - vl) / self.track_width_m


class CanVehicleEmulator:
    def __init__(
        self,
        bus: can.BusABC,
        left_node: int,
        right_node: int,
        wheels: WheelParams,
        physics: FleetPhysics | None,
        index: int,
        *,
        axis_config: AxisConfig = AxisConfig(),
        now_s: float = 0.0,
        seed: int = 0,
        close_bus: bool = False,
        no_slip: bool = False,
    ):
        if left_node == right_node or not (0 <= left_node <= 63 and 0 <= right_node <= 63):
            raise ValueError(f"node ids must be distinct and in 0..63, got {left_node}, {right_node}")
        self.bus = bus
        self.wheels = wheels
        self.physics = physics
        self.index = index
        self.left = EmulatedAxis(left_node, axis_config, now_s)
        self.right = EmulatedAxis(right_node, axis_config, now_s)
        self._axes = {left_node: self.left, right_node: self.right}
        self.counts: Counter[str] = Counter()
        self.drop_probability = 0.0
        self.delay_s = 0.0
        self.bus_off = False
        self.garbage_per_step = 0
        self._rng = random.Random(seed)
        self._pending: list[tuple[float, int, can.Message]] = []
        self._seq = itertools.count()
        self._next_error_frame_s = now_s
        self._closed = False
        self._close_bus = close_bus
        self.no_slip = no_slip
        # no slip: the ground pose this emulator moves by its wheels, and the wheel positions it last moved it by
        self._ground = np.array(physics.pose[index], dtype=float) if physics is not None else None
        self._moved_by = (self.left.pos, self.right.pos)

    @property
    def body_speeds(self) -> tuple[float, float]:
        return self.wheels.body_speeds(self.left.vel, self.right.vel)

    def step(self, now_s: float, frames: list[can.Message] | None = None) -> None:
        """Advance to ``now_s``. Reads the bus itself unless ``frames`` (already
        read from it, see :func:`step_shared`) are given."""
        if self._closed:
            return
        out: list[tuple[int, int, bytes]] = []
        for msg in drain(self.bus, self.counts) if frames is None else frames:
            if self.bus_off:
                self.counts["rx_lost_bus_off"] += 1
                continue
            out += self._on_frame(msg, now_s)
        for axis in (self.left, self.right):
            out += [(axis.node, cmd, data) for cmd, data in axis.advance(now_s)]
        if self.physics is not None:
            v, w = self.body_speeds
            self.physics.command(self.index, v, w)
            if self.no_slip:
                self._move_by_wheels(v, w)
        if self.bus_off:
            self._send_bus_off_report(now_s)
        else:
            for node, cmd, data in out:
                self._queue(can.Message(arbitration_id=f.frame_id(node, cmd), data=data, is_extended_id=False), now_s)
            for _ in range(self.garbage_per_step):
                self._queue(self._garbage(), now_s)
        self._flush(now_s)

    def _move_by_wheels(self, v: float, w: float) -> None:
        """The body moves as its wheels turned since the last step, whatever time the physics thinks passed.

        The axes' velocity loop is the actuator, so the physics' own lag must not come on top (the
        encoders would disagree with the ground by what the lag swallowed: 0.7 m of odometry drift over
        the 380 m of narrowing).  Nor may the physics' fixed step decide how far the body went: a
        real-time runner ticks late on a loaded machine (and skips after a stall) while the wheels turn
        for the time that really passed; integrating w over the nominal step instead left the launch's
        outer followers 0.003 rad off in heading after the narrowing reshape, drifting sideways at
        0.3 cm/s from then on.  The physics' step after this one only predicts the pose to the next
        tick (what the scanner and truth log read there); this step replaces that prediction.
        """
        moved = (self.left.pos, self.right.pos)
        ds, dth = self.wheels.body_speeds(moved[0] - self._moved_by[0], moved[1] - self._moved_by[1])  # metres, radians
        self._moved_by = moved
        self._ground = integrate_unicycle(self._ground, ds, dth, 1.0)
        self.physics.pose[self.index] = self._ground
        self.physics.v[self.index] = v
        self.physics.w[self.index] = w

    def close(self) -> None:
        """Stop the vehicle in the physics; shut the bus down only if ``close_bus``."""
        if self._closed:
            return
        self._closed = True
        if self.physics is not None:
            self.physics.command(self.index, 0.0, 0.0)
        if self._close_bus:
            self.bus.shutdown()

    # --- internals

    def _on_frame(self, msg: can.Message, now_s: float) -> list[tuple[int, int, bytes]]:
        if msg.is_error_frame or msg.is_extended_id or not 0 <= msg.arbitration_id <= 0x7FF:
            self.counts["rx_not_cansimple"] += 1
            return []
        node, cmd = f.split(msg.arbitration_id)
        axis = self._axes.get(node)
        if axis is None:
            return []  # another vehicle's node
        replies = axis.receive(cmd, bytes(msg.data), msg.is_remote_frame, now_s)
        return [] if axis.faults.mute else [(node, c, d) for c, d in replies]

    def _queue(self, msg: can.Message, now_s: float) -> None:
        if self.drop_probability > 0.0 and self._rng.random() < self.drop_probability:
            self.counts["tx_dropped"] += 1
            return
        heapq.heappush(self._pending, (now_s + self.delay_s, next(self._seq), msg))

    def _flush(self, now_s: float) -> None:
        while self._pending and self._pending[0][0] <= now_s:
            _, _, msg = heapq.heappop(self._pending)
            try:
                self.bus.send(msg)
                self.counts["tx"] += 1
            except (can.CanError, OSError, ValueError):
                self.counts["tx_errors"] += 1

    def _send_bus_off_report(self, now_s: float) -> None:
        if now_s < self._next_error_frame_s:
            return
        self._next_error_frame_s = now_s + self.left.cfg.heartbeat_period_s
        self._pending.clear()  # a bus-off controller loses its transmit queue
        err = can.Message(arbitration_id=f.CAN_ERR_BUSOFF, is_error_frame=True, is_extended_id=False, dlc=8,
                          data=bytes(8))
        try:
            self.bus.send(err)
            self.counts["tx_error_frames"] += 1
        except (can.CanError, OSError, ValueError):
            self.counts["tx_errors"] += 1

    def _garbage(self) -> can.Message:
        r = self._rng
        node = r.choice(tuple(self._axes))
        cmd = r.randrange(32)
        kind = r.randrange(3)
        if kind == 0:  # right id, NaN / inf floats
            data = struct.pack("<2f", r.choice((math.nan, math.inf, -math.inf)), math.nan)
            cmd = f.CMD_ENCODER_ESTIMATES
        elif kind == 1:  # wrong length
            data = bytes(r.randrange(256) for _ in range(r.choice((0, 1, 3, 5, 7))))
            cmd = r.choice((f.CMD_HEARTBEAT, f.CMD_ENCODER_ESTIMATES))
        else:  # any cmd, random bytes
            data = bytes(r.randrange(256) for _ in range(r.randrange(9)))
        self.counts["tx_garbage"] += 1
        return can.Message(arbitration_id=f.frame_id(node, cmd), data=data, is_extended_id=False)


def drain(bus: can.BusABC, counts: Counter[str]) -> list[can.Message]:
    """Every frame waiting on ``bus`` (at most MAX_RX_PER_STEP), without blocking."""
    frames: list[can.Message] = []
    for _ in range(MAX_RX_PER_STEP):  # attempts, not frames: a bus that only raises must not hang us
        try:
            msg = bus.recv(0.0)
        except (can.CanError, OSError, ValueError):  # e.g. an undecodable udp_multicast datagram
            counts["recv_errors"] += 1
            continue
        if msg is None:
            break
        frames.append(msg)
    return frames


def step_shared(bus: can.BusABC, vehicles: list[CanVehicleEmulator], now_s: float, counts: Counter[str]) -> None:
    """Step vehicles that share one bus object: read it once, give every vehicle
    every frame (each keeps those for its own node ids)."""
    frames = drain(bus, counts)
    for v in vehicles:
        v.step(now_s, frames)


def attach_can_vehicles(runner, interface: str, channel: str, *, wheels: WheelParams = WheelParams(),
                        axis_config: AxisConfig = AxisConfig(), now_s: float | None = None,
                        vehicles: list[int] | None = None, bus_kwargs_of=None, no_slip: bool = False,
                        **bus_kwargs) -> list[CanVehicleEmulator]:
    """Give every vehicle (or those in ``vehicles``) of a
    :class:`sim_backend.realtime.RealtimeRunner` its two ODrive axes on
    (interface, channel), node ids by :func:`fleet_node_ids`.

    Each vehicle gets its own bus object on the same channel (python-can
    delivers every frame to each), so the runner can step them independently;
    ``bus_kwargs_of(i)`` adds per-vehicle bus arguments (a udp_multicast port
    per vehicle: its own bus, as on a real vehicle).  Attach after any other
    hardware that writes the vehicle's speeds: the last writer of a tick wins,
    and with CAN attached the wheels are what move it; with ``no_slip`` the
    body's speeds are its wheels' (give ``axis_config`` the vehicle's lag).
    """
    now = time.monotonic() if now_s is None else now_s
    out = []
    try:
        for i in range(runner.spec.vehicle_count) if vehicles is None else vehicles:
            extra = bus_kwargs_of(i) if bus_kwargs_of is not None else {}
            bus = can.Bus(interface=interface, channel=channel, **bus_kwargs, **extra)
            emu = CanVehicleEmulator(bus, *fleet_node_ids(i), wheels, runner.physics, i, axis_config=axis_config,
                                     now_s=now, seed=i, close_bus=True, no_slip=no_slip)
            runner.attach(i, emu)
            out.append(emu)
    except BaseException:
        for emu in out:
            emu.close()
        raise
    return out


def main(argv: list[str] | None = None) -> int:
    """Run emulated vehicles in real time on a bus (for tests across processes and manual runs)."""
    ap = argparse.ArgumentParser(prog="python -m sim_backend.odrive_emulator", description=__doc__.split("\n")[0])
    ap.add_argument("--can-interface", default="virtual")
    ap.add_argument("--can-channel", default="fleet")
    ap.add_argument("--port", type=int, default=None, help="udp_multicast port")
    ap.add_argument("--vehicles", type=int, default=1)
    ap.add_argument("--duration", type=float, default=5.0, help="seconds of wall time")
    ap.add_argument("--rate-hz", type=float, default=500.0)
    ap.add_argument("--watchdog", type=float, default=AxisConfig().watchdog_timeout_s, help="axis watchdog timeout (s), 0 disables")
    a = ap.parse_args(argv)
    if not 1 <= a.vehicles <= 32 or a.rate_hz <= 0 or not 0 < a.duration <= 3600:
        ap.error("need 1..32 vehicles, a positive rate and a duration in (0, 3600] s")
    kw = {"port": a.port} if a.port is not None and a.can_interface == "udp_multicast" else {}
    bus = can.Bus(interface=a.can_interface, channel=a.can_channel, **kw)
    physics = FleetPhysics(np.zeros((a.vehicles, 3)), ActuatorModel())
    t0 = time.monotonic()
    cfg = AxisConfig(watchdog_timeout_s=a.watchdog)
    emus = [CanVehicleEmulator(bus, *fleet_node_ids(i), WheelParams(), physics, i, axis_config=cfg, now_s=0.0)
            for i in range(a.vehicles)]
    dt = 1.0 / a.rate_hz
    last = 0.0
    bus_counts: Counter[str] = Counter()
    try:
        while (now := time.monotonic() - t0) < a.duration:
            step_shared(bus, emus, now, bus_counts)
            physics.step(now - last)
            last = now
            time.sleep(dt)
    finally:
        for e in emus:
            e.close()
        bus.shutdown()
    report = [{"pose": physics.pose[i].tolist(), "axis_error": [e.left.axis_error, e.right.axis_error],
               "counts": dict(e.counts)} for i, e in enumerate(emus)]
    json.dump(report, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
