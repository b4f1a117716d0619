"""End to end in real time: node programs drive emulated vehicles through the
real drivers, leader state and formation cross real Zenoh sessions.

* SITL in-process (the ``fleetctl sitl`` runner on a thread): five emulated
  ArduPilot Rovers on UDP 127.0.0.1, and ODrive axes for vehicles 3 and 4 on
  a python-can ``virtual`` channel (attached after the autopilots, so the
  wheels are what move those two);
* vehicle 0: the VehicleNode that leads (scripted route) through a MavlinkDriver;
  vehicles 1-2: following VehicleNodes through MavlinkDrivers; vehicles 3-4:
  following VehicleNodes through OdriveCanDrivers (pose from wheel odometry);
* Zenoh: a router session on 127.0.0.1 (the stand-in for zenohd), the leader
  and two followers as peers, two followers as clients.

Judged on the simulator's ground truth (never on the drivers' estimates):
no collisions, settled within 20 s, and after settling a slot error of
RMS <= 0.10 m and max <= 0.30 m.  The lockstep run holds 0.01 m RMS; real time
adds what lockstep does not have: 10 Hz MAVLink telemetry (own pose up to
0.1 s old), dead-reckoned odometry, 20 Hz loops that are not phase-locked to
the 50 Hz physics, and scheduling jitter of seven threads on two cores.
Measured on a 2-core machine: settled in ~2.3 s, RMS 0.021 m, max 0.15 m
(see docs/runtime.md).
"""

from __future__ import annotations

import argparse
import itertools
import os
import socket
import time
from importlib import resources

import can
import numpy as np
import pytest

from drivers.mavlink import MavlinkDriver, MavlinkSettings
from drivers.odrive_can import BusConfig, OdriveCanConfig, OdriveCanDriver
from fleetctl.brains import build_brain
from fleetctl.commands import sitl
from fleetctl.core.follower import FollowerController
from fleetctl.core.geometry import relative_state
from fleetctl.core.interfaces import HealthState
from fleetctl.metrics import formation_errors, settling_time
from fleetctl.node.vehicle import VehicleNode
from fleetctl.node.loop import RateLoop
from fleetctl.scenario import parse_scenario
from fleetctl.settings import load_toml
from fleetctl.transport.keys import FleetKeys
from fleetctl.transport.zenoh_bus import ZenohBus
from sim_backend.odrive_emulator import CanVehicleEmulator, WheelParams, fleet_node_ids
from test_mavlink_sitl import _free_base_port  # tests/ is on sys.path (pytest rootdir conftest)
from zenoh_sessions import wait_until

pytestmark = pytest.mark.slow

ROUTE_S = 30.0  # wall seconds from the leader's first setpoint
CONTROL_HZ = 20.0
SETTLE_TOL_M = 0.15  # lockstep: 0.10 m; a little more for real-time jitter
SETTLE_MAX_S = 20.0
RMS_MAX_M = 0.10
PEAK_MAX_M = 0.30
MAVLINK_FOLLOWERS, CAN_FOLLOWERS = (1, 2), (3, 4)
_channels = itertools.count()


def _scenario():
    """formation-keeping, shortened: followers start 1.5 m behind / 0.5 m beside
    their slots, and the S-route is compressed into ROUTE_S seconds."""
    with resources.as_file(resources.files("fleetctl.scenarios") / "formation-keeping.toml") as p:
        table = load_toml(p)
    table["sim"]["duration_s"] = ROUTE_S
    del table["fleet"]["follower_starts"]
    table["fleet"]["start_offset_m"] = [-1.5, 0.5]
    table["route"]["segments"] = [
        {"duration_s": 8.0, "v_mps": 1.0},
        {"duration_s": 10.0, "v_mps": 0.8, "w_radps": 0.04},
        {"duration_s": 2.0, "v_mps": 1.0},
        {"duration_s": 10.0, "v_mps": 0.8, "w_radps": -0.04},
    ]
    return parse_scenario(table, source="test:formation-keeping-short")


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class TruthRecorder:
    """Attached to the runner like hardware: samples the physics' true poses."""

    def __init__(self, physics, every: int = 5):
        self.physics, self.every = physics, every
        self.t: list[float] = []
        self.poses: list[np.ndarray] = []
        self._n = 0

    def step(self, now: float) -> None:
        self._n += 1
        if self._n % self.every == 0:
            self.t.append(now)
            self.poses.append(self.physics.pose.copy())  # step() replaces the array: a consistent snapshot

    def close(self) -> None:
        pass


def test_followers_keep_their_slots_through_both_drivers_over_zenoh():
    sc = _scenario()
    n = sc.vehicle_count
    d = sc.vehicle.guide_offset_m
    base = _free_base_port(n)
    args = argparse.Namespace(base_port=base, flavour="ardupilot", signing_key=None, can_interface=None)
    runner = sitl.build(sc, args)
    channel = f"node-sitl-{os.getpid()}-{next(_channels)}"
    for i in CAN_FOLLOWERS:  # after the autopilots: the last writer of a tick moves the vehicle
        runner.attach(i, CanVehicleEmulator(can.Bus(interface="virtual", channel=channel), *fleet_node_ids(i),
                                            WheelParams(), runner.physics, i, now_s=time.monotonic(), seed=i,
                                            close_bus=True))
    truth = TruthRecorder(runner.physics)
    runner.attach(0, truth)
    start = sc.initial_poses()
    keys = FleetKeys("sitl")
    router_ep = f"tcp/127.0.0.1:{_free_tcp_port()}"
    buses, drivers, loops = [], {}, []
    thread, stop = runner.start_thread()
    try:
        buses.append(ZenohBus.open("router", listen=[router_ep]))
        follower_buses = {}
        for i in range(1, n):
            mode = "peer" if i % 2 else "client"
            follower_buses[i] = ZenohBus.open(mode, connect=[router_ep],
                                              listen=["tcp/127.0.0.1:0"] if mode == "peer" else [])
            buses.append(follower_buses[i])
        leader_bus = ZenohBus.open("peer", connect=[router_ep], listen=["tcp/127.0.0.1:0"])
        buses.append(leader_bus)
        # drivers last, right before the loops: an ODrive axis armed and then left
        # without Set_Input_Vel for 0.5 s latches its watchdog error
        settings = MavlinkSettings(heartbeat_period_s=0.2, ack_timeout_s=0.3)
        for i in (0, *MAVLINK_FOLLOWERS):
            drivers[i] = MavlinkDriver(f"udpout:127.0.0.1:{base + 10 * i}", settings=settings)
        for i in CAN_FOLLOWERS:
            left, right = fleet_node_ids(i)
            cfg = OdriveCanConfig(bus=BusConfig(interface="virtual", channel=channel), left_node_id=left,
                                  right_node_id=right, start_pose=tuple(float(c) for c in start[i]))
            drivers[i] = OdriveCanDriver(cfg)
        followers = {}
        for i, bus in follower_buses.items():
            ctl = FollowerController(sc.controller, sc.vehicle.limits, leader_timeout_s=0.3)
            followers[i] = VehicleNode(i, n, drivers[i], drivers[i], bus, keys, ctl, sc.vehicle.limits).start()
        ctl = FollowerController(sc.controller, sc.vehicle.limits, leader_timeout_s=0.3)
        leader = VehicleNode(0, n, drivers[0], drivers[0], leader_bus, keys, ctl, sc.vehicle.limits, brain=build_brain(sc)).start()
        # followers first: their stop commands feed the ODrive watchdogs while the leader arms
        for i, node in followers.items():
            loops.append(RateLoop(node.tick, CONTROL_HZ, on_error=node.stop_motion, on_exit=node.stop_motion,
                                  name=f"follower-{i}").start())
        loops.append(RateLoop(leader.tick, CONTROL_HZ, on_error=leader.stop_motion, on_exit=leader.stop_motion,
                              name="leader").start())
        wait_until(lambda: leader.route_start_s is not None, "the leader's autopilot to accept control", 15.0, poll_s=0.05)
        wait_until(lambda: time.monotonic() - leader.route_start_s >= ROUTE_S, "the route", ROUTE_S + 5.0, poll_s=0.05)
        health = {i: drv.health() for i, drv in drivers.items()}
    finally:
        for loop in loops:
            loop.stop()
        for bus in buses:
            bus.close()
        for drv in drivers.values():
            drv.close()
        stop.set()
        thread.join(5.0)
        runner.close()

    assert runner.hardware_errors == 0
    for i, h in health.items():
        assert h.state in (HealthState.OK, HealthState.DEGRADED), (i, h.detail)
    for i, node in followers.items():
        c = node.counters
        assert c["leader_accepted"] > 50 and c["formation_accepted"] > 5, (i, dict(c))
        assert c["commands"] > 0.5 * ROUTE_S * CONTROL_HZ, (i, dict(c))
        assert not any(k.startswith(("leader_bad", "formation_bad")) for k in c), (i, dict(c))
    for i in CAN_FOLLOWERS:
        assert drivers[i].counters["encoder_estimates"] > 100  # their pose really was wheel odometry

    t = np.array(truth.t) - leader.route_start_s
    poses = np.array(truth.poses)
    keep = t >= 0.0
    t, poses = t[keep], poses[keep]
    assert np.hypot(*(poses[-1, 0, :2] - poses[0, 0, :2])) > 20.0  # the leader did drive the route
    lx, ly, _ = relative_state(poses[:, 1:], poses[:, :1], d)
    slots = sc.fleet.slots()
    err = np.hypot(lx - slots[:, 0], ly - slots[:, 1])
    gaps = [np.hypot(*(poses[:, a, :2] - poses[:, b, :2]).T).min() for a in range(n) for b in range(a + 1, n)]
    settle = settling_time(t, err, SETTLE_TOL_M)
    rms, peak = formation_errors(t, err, np.zeros(len(t), bool), settle)
    after = t >= (settle if settle is not None else 0.0)
    per = {i: (round(float(np.sqrt(np.mean(err[after, i - 1] ** 2))), 4), round(float(err[after, i - 1].max()), 4))
           for i in range(1, n)}
    print(f"\nsettle {settle} s, RMS {rms} m, max {peak} m, min gap {min(gaps):.2f} m, per follower (rms, max) {per}")
    print({i: dict(node.counters) for i, node in followers.items()}, dict(leader.counters))
    assert min(gaps) > sc.vehicle.width_m, "collision"
    assert settle is not None and settle <= SETTLE_MAX_S, settle
    assert rms <= RMS_MAX_M and peak <= PEAK_MAX_M, (rms, peak, per)
