"""``fleetctl sitl SCENARIO --base-port P``: the scenario's vehicles in real time,
each behind an emulated autopilot on MAVLink 2 at UDP 127.0.0.1:P+10*i
(vehicle 0 is the leader), like a fleet of ArduPilot Rover SITL instances.

At start one JSON line per vehicle names its endpoints; then it runs until
SIGINT/SIGTERM or ``--duration`` and exits cleanly (0).  Other emulators (CAN)
attach per vehicle through :meth:`sim_backend.realtime.RealtimeRunner.attach`
in :func:`build`.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time

import numpy as np

from fleetctl.settings import SettingsError

PORT_STRIDE = 10


def register(sub) -> None:
    p = sub.add_parser("sitl", help="serve the scenario's vehicles as emulated MAVLink autopilots in real time")
    p.add_argument("scenario", help="built-in name or path to a scenario TOML")
    p.add_argument("--base-port", type=int, default=5760, help="vehicle i listens on UDP 127.0.0.1:BASE+10*i (default 5760)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--flavour", choices=("ardupilot", "px4"), default="ardupilot", help="autopilot to emulate")
    p.add_argument("--signing-key", default=None, help="file with the 32-byte MAVLink 2 signing key (raw or hex)")
    p.add_argument("--can-interface", choices=("socketcan", "virtual", "udp_multicast"), default=None,
                   help="also emulate two ODrive axes per vehicle on this python-can interface (nodes 2i, 2i+1)")
    p.add_argument("--can-channel", default="can0", help="CAN channel (can0/vcan0, a virtual name, a multicast group)")
    p.set_defaults(func=run)


def _check(args) -> None:
    if not 1 <= args.base_port <= 65535:
        raise SettingsError("fleetctl sitl", "--base-port", "must be a UDP port 1..65535")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0.0):
        raise SettingsError("fleetctl sitl", "--duration", "must be a positive number of seconds")


def build(scenario, args):
    """The runner with one autopilot per vehicle (and the leader's range sensor)."""
    from sim_backend.mavlink_autopilot import AutopilotSettings, MavlinkAutopilot
    from sim_backend.range_sensor import RangeSensor, RangeSensorSpec
    from sim_backend.realtime import RealtimeRunner, spec_from_scenario
    from sim_backend.world import World

    spec = spec_from_scenario(scenario)
    last_port = args.base_port + PORT_STRIDE * (spec.vehicle_count - 1)
    if last_port > 65535:
        raise SettingsError("fleetctl sitl", "--base-port", f"{spec.vehicle_count} vehicles need ports up to {last_port}")
    key = None
    if args.signing_key:
        from drivers.mavlink.config import read_signing_key  # the key file format only

        key = read_signing_key(args.signing_key)  # errors are SettingsError naming the file
    runner = RealtimeRunner(spec)
    world = World(scenario.world)
    sensor = RangeSensor(RangeSensorSpec())
    rng = np.random.default_rng(scenario.seed)

    def leader_scan():
        return sensor.scan(runner.physics.pose[0], world, time.monotonic(), rng)

    for i in range(spec.vehicle_count):
        ap = MavlinkAutopilot(
            runner.physics, i, port=args.base_port + PORT_STRIDE * i,
            settings=AutopilotSettings(flavour=args.flavour, system_id=min(i + 1, 255)),
            scan_provider=leader_scan if i == 0 else None, signing_key=key,
        )
        runner.attach(i, ap)
    if getattr(args, "can_interface", None):  # after the autopilots: with CAN, the wheels move the vehicle
        from sim_backend.odrive_emulator import attach_can_vehicles

        try:
            attach_can_vehicles(runner, args.can_interface, args.can_channel)
        except Exception as exc:  # python-can raises OSError or CanError subclasses
            runner.close()
            raise SettingsError("fleetctl sitl", "--can-interface",
                                f"cannot open {args.can_interface} channel {args.can_channel!r}: {exc}") from None
    return runner


def run(args) -> int:
    from fleetctl.scenario import load_scenario

    from fleetctl.inputs import check_run

    _check(args)
    scenario = load_scenario(args.scenario)
    check_run(scenario, args.signing_key)  # before any port is opened
    try:
        runner = build(scenario, args)
    except OSError as exc:  # port in use
        print(f"fleetctl sitl: cannot open UDP ports from {args.base_port}: {exc}", file=sys.stderr)
        return 2
    for i in range(runner.spec.vehicle_count):
        port = args.base_port + PORT_STRIDE * i
        line = {
            "vehicle": i,
            "role": "leader" if i == 0 else "follower",
            "system_id": min(i + 1, 255),
            "flavour": args.flavour,
            "mavlink_listen": f"udp:127.0.0.1:{port}",
            "connect": f"udpout:127.0.0.1:{port}",
            "signed": bool(args.signing_key),
        }
        print(json.dumps(line), flush=True)
    stop = threading.Event()
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        runner.run(stop, args.duration)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        runner.close()
    print(f"fleetctl sitl: stopped after {runner.ticks} physics steps", file=sys.stderr)
    return 0
