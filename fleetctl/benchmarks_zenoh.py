"""Zenoh latency benchmarks (``fleetctl bench``), both measured in one run.

Three real Zenoh sessions on loopback: a router (the stand-in for zenohd) and
two clients connected to it, ``a`` (the leader's) and ``b`` (a follower's).

* ``zenoh_raw_rtt_us``: plain ping-pong, ``a`` puts a 64-byte payload, ``b``'s
  subscriber puts it back, ``a``'s subscriber takes the time: a round trip
  through the router twice;
* ``zenoh_cmd_latency_us``: ``a`` publishes the leader's
  :class:`~fleetctl.core.messages.VehicleState` (encoded as on the wire), a
  follower :class:`~fleetctl.node.vehicle.VehicleNode` on ``b`` decodes and
  checks it, and the follower's next tick (started as soon as the state is
  in: the time a 20 Hz loop would add on average, 25 ms, is left out) runs
  the control law and calls its driver's ``command``; from the publish to
  that call, one way.

Samples alternate between the two (same machine load for both), after a
warm-up; {p50, p99} in microseconds.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from fleetctl.core.control import ControllerGains, VehicleLimits
from fleetctl.core.follower import FollowerController
from fleetctl.core.interfaces import Health, HealthState, PoseEstimate
from fleetctl.core.messages import FormationCommand, VehicleState, encode_formation, encode_vehicle_state
from fleetctl.node.vehicle import VehicleNode
from fleetctl.transport.keys import FleetKeys
from fleetctl.transport.zenoh_bus import ZenohBus

WARMUP = 20
WAIT_S = 1.0  # a sample that takes longer is lost, and counted


class RecordingDriver:
    """The follower's driver: holds its vehicle in its slot, notes when it is commanded."""

    def __init__(self, clock=time.monotonic):
        self.clock = clock
        self.commanded = threading.Event()
        self.command_s = 0.0

    def pose(self) -> PoseEstimate:
        return PoseEstimate(self.clock(), -0.5, -5.0, 0.0, 1.0, 0.0)

    def command(self, v: float, w: float, stamp_s: float) -> None:
        self.command_s = time.perf_counter()
        self.commanded.set()

    def stop(self) -> None:
        pass

    def health(self) -> Health:
        return Health(HealthState.OK)


def _percentiles(samples: list[float]) -> dict:
    if not samples:
        return {"p50": None, "p99": None}
    us = np.asarray(samples) * 1e6
    return {"p50": round(float(np.percentile(us, 50)), 1), "p99": round(float(np.percentile(us, 99)), 1)}


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bench_zenoh_latency(args) -> dict:
    samples = 100 if getattr(args, "quick", False) else 1000
    ep = f"tcp/127.0.0.1:{_free_tcp_port()}"
    buses = [ZenohBus.open("router", listen=[ep])]
    try:
        a = ZenohBus.open("client", connect=[ep])
        buses.append(a)
        b = ZenohBus.open("client", connect=[ep])
        buses.append(b)
        return _measure(a, b, samples)
    finally:
        for bus in reversed(buses):
            bus.close()


def _measure(a: ZenohBus, b: ZenohBus, samples: int) -> dict:
    keys = FleetKeys("bench")
    pong = threading.Event()
    arrived = [0.0]

    def on_pong(_payload: bytes) -> None:
        arrived[0] = time.perf_counter()
        pong.set()

    subs = [b.subscribe("bench/ping", lambda p: b.publish("bench/pong", p)), a.subscribe("bench/pong", on_pong)]
    driver = RecordingDriver()
    limits = VehicleLimits()
    follower = VehicleNode(1, 2, driver, driver, b, keys, FollowerController(ControllerGains(), limits), limits).start()
    try:
        time.sleep(0.5)  # subscriptions reach the router
        a.publish(keys.formation(1), encode_formation(FormationCommand(0, 1, time.monotonic(), 1, 0, 0.0, -5.0)))
        rtt, cmd, lost = [], [], 0
        payload = bytes(64)
        for k in range(WARMUP + samples):
            pong.clear()
            t0 = time.perf_counter()
            a.publish("bench/ping", payload)
            got_rtt = pong.wait(WAIT_S)
            got_cmd, dt = _one_command(a, keys, follower, driver, k)
            if k < WARMUP:
                continue
            if got_rtt:
                rtt.append(arrived[0] - t0)
            if got_cmd:
                cmd.append(dt)
            lost += (not got_rtt) + (not got_cmd)
            time.sleep(0.002)
    finally:
        follower.close()
        for s in subs:
            s.close()
    return {"zenoh_raw_rtt_us": _percentiles(rtt), "zenoh_cmd_latency_us": _percentiles(cmd),
            "zenoh_bench_samples": samples, "zenoh_bench_lost": lost}


def _one_command(a: ZenohBus, keys: FleetKeys, follower: VehicleNode, driver: RecordingDriver, seq: int) -> tuple[bool, float]:
    before = follower.counters["leader_accepted"]
    driver.commanded.clear()
    state = VehicleState(0, seq + 1, time.monotonic(), 0.0, 0.0, 0.0, 1.0, 0.0)
    t0 = time.perf_counter()
    a.publish(keys.state(0), encode_vehicle_state(state))
    end = t0 + WAIT_S
    while follower.counters["leader_accepted"] == before:
        if time.perf_counter() > end:
            return False, 0.0
        time.sleep(0)  # poll, giving the GIL to the callback thread at once (a spin would hold it 5 ms)
    follower.tick()
    if not driver.commanded.is_set():
        return False, 0.0
    return True, driver.command_s - t0
