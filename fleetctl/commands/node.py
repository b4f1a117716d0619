"""``fleetctl node ROLE SCENARIO``: one vehicle's node program (or a Zenoh router).

* ``leader``: the scenario's brain (scripted route) drives this vehicle and
  publishes LeaderState and FormationCommand;
* ``follower --id I``: follows the leader in slot I of the scenario;
* ``router``: a Zenoh router for a bench without zenohd.

Drivers: ``--driver mavlink --url udpout:127.0.0.1:PORT`` (e.g. against
``fleetctl sitl``), or ``--driver odrive-can --can-interface ... --can-channel
...`` (node ids 2I, 2I+1 as ``fleetctl sitl --can-interface`` emulates them;
odometry starts at the scenario's start pose of vehicle I).  Zenoh: ``--zenoh-config
FILE`` (see deploy/zenoh/vehicle.json5) or ``--connect``/``--listen`` endpoints;
multicast scouting is never used.

``--clock``: ``monotonic`` when every node runs on one machine; ``wall`` for
vehicles on separate computers, which must then be time-synchronised
(chrony/PTP): the followers' 300 ms watchdog compares the leader's stamps with
their own clock.  Runs until SIGINT/SIGTERM or ``--duration``; prints one JSON
line of counters at exit.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time

from fleetctl.settings import SettingsError
from fleetctl.transport.keys import FleetKeys

CLOCKS = {"monotonic": time.monotonic, "wall": time.time}


def register(sub) -> None:
    p = sub.add_parser("node", help="run one vehicle's leader or follower node (or a Zenoh router)")
    p.add_argument("role", choices=("leader", "follower", "router"))
    p.add_argument("scenario", nargs="?", default="formation-keeping", help="built-in name or scenario TOML (brain, gains, slots)")
    p.add_argument("--id", type=int, default=None, help="vehicle index (leader: 0, followers: 1..n-1)")
    p.add_argument("--fleet", default="default", help="fleet name in the Zenoh keys fleet/<fleet>/...")
    p.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file (multicast scouting must be off)")
    p.add_argument("--mode", choices=("peer", "client"), default="client",
                   help="Zenoh mode without --zenoh-config (a peer needs --listen)")
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--driver", choices=("mavlink", "odrive-can"), default="mavlink")
    p.add_argument("--url", default=None, help="MAVLink URL (default udpout:127.0.0.1:5760+10*ID, as fleetctl sitl)")
    p.add_argument("--can-interface", choices=("socketcan", "virtual", "udp_multicast"), default="socketcan")
    p.add_argument("--can-channel", default="can0")
    p.add_argument("--rate-hz", type=float, default=20.0, help="control rate (default 20 Hz)")
    p.add_argument("--clock", choices=tuple(CLOCKS), default="monotonic")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.set_defaults(func=run)


def _check(args, vehicles: int | None) -> None:
    where = "fleetctl node"
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0.0):
        raise SettingsError(where, "--duration", "must be a positive number of seconds")
    if not (math.isfinite(args.rate_hz) and 1.0 <= args.rate_hz <= 200.0):
        raise SettingsError(where, "--rate-hz", "must be in [1, 200]")
    try:
        FleetKeys(args.fleet)
    except ValueError as exc:
        raise SettingsError(where, "--fleet", str(exc)) from None
    if vehicles is None:
        return
    if args.role == "leader" and args.id not in (None, 0):
        raise SettingsError(where, "--id", "the scripted-route leader is vehicle 0")
    if args.role == "follower" and (args.id is None or not 1 <= args.id < vehicles):
        raise SettingsError(where, "--id", f"a follower of this scenario is 1..{vehicles - 1}")


def _bus(args):
    import zenoh

    from fleetctl.transport.zenoh_bus import ZenohBus, ZenohConfigError, config_from_file, session_config

    try:
        if args.zenoh_config:
            return ZenohBus(config_from_file(args.zenoh_config))
        mode = "router" if args.role == "router" else args.mode
        return ZenohBus(session_config(mode, connect=args.connect, listen=args.listen))
    except (ZenohConfigError, zenoh.ZError) as exc:  # ZError: e.g. the router is not reachable
        raise SettingsError("fleetctl node", "--zenoh-config" if args.zenoh_config else "--connect/--listen", str(exc)) from None


def _driver(args, scenario, vid: int, clock):
    if args.driver == "mavlink":
        from drivers.mavlink import MavlinkDriver

        url = args.url or f"udpout:127.0.0.1:{5760 + 10 * vid}"
        try:
            return MavlinkDriver(url, clock=clock)
        except ValueError as exc:
            raise SettingsError("fleetctl node", "--url", str(exc)) from None
    from drivers.odrive_can import BusConfig, BusOpenError, OdriveCanConfig, OdriveCanDriver

    start = tuple(float(c) for c in scenario.initial_poses()[vid])
    cfg = OdriveCanConfig(bus=BusConfig(interface=args.can_interface, channel=args.can_channel),
                          left_node_id=2 * vid, right_node_id=2 * vid + 1, start_pose=start)
    try:
        return OdriveCanDriver(cfg, clock=clock)
    except BusOpenError as exc:
        raise SettingsError("fleetctl node", "--can-interface", str(exc)) from None


def _build(args, scenario, bus, clock):
    """(node, driver) wired to ``bus``: subscriptions for a follower, publish for the leader."""
    keys = FleetKeys(args.fleet)  # checked in _check
    vid = 0 if args.role == "leader" else args.id
    driver = _driver(args, scenario, vid, clock)
    if args.role == "leader":
        from fleetctl.brains import build_brain
        from fleetctl.node.leader import LeaderNode

        return LeaderNode(build_brain(scenario), driver, driver, bus.publish, keys=keys, clock=clock), driver
    from fleetctl.core.follower import FollowerController
    from fleetctl.node.follower import FollowerNode

    ctl = FollowerController(scenario.controller, scenario.vehicle.limits,
                             compensate_latency=scenario.sim.latency_compensation, leader_timeout_s=0.3)
    node = FollowerNode(ctl, driver, driver, clock, vehicle_id=vid)
    bus.subscribe(keys.leader_state, node.on_leader_payload)
    bus.subscribe(keys.formation, node.on_formation_payload)
    return node, driver


def run(args) -> int:
    from fleetctl.node.loop import RateLoop
    from fleetctl.scenario import load_scenario

    scenario = None if args.role == "router" else load_scenario(args.scenario)
    _check(args, None if scenario is None else scenario.vehicle_count)
    clock = CLOCKS[args.clock]
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    bus = node = driver = loop = None
    report = {"role": args.role, "id": args.id}
    try:
        bus = _bus(args)
        if scenario is not None:
            node, driver = _build(args, scenario, bus, clock)
            loop = RateLoop(node.tick, args.rate_hz, on_error=node.stop_motion, on_exit=node.stop_motion,
                            name=f"{args.role}-{args.id or 0}").start()
        end = math.inf if args.duration is None else time.monotonic() + args.duration
        while not stop.wait(min(0.5, max(0.0, end - time.monotonic()))) and time.monotonic() < end:
            pass  # short waits: the signal handler runs between them
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if loop is not None:
            loop.stop()
            report |= {"node": dict(node.counters), "loop": dict(loop.counters), "driver": driver.health().state.value}
        if driver is not None:
            driver.close()
        if bus is not None:
            bus.close()
    report["bus"] = dict(bus.counters)
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":  # until the CLI registers it: python -m fleetctl.commands.node ...
    import argparse

    _p = argparse.ArgumentParser(prog="fleetctl")
    register(_p.add_subparsers(dest="command", required=True))
    _a = _p.parse_args(["node", *sys.argv[1:]])
    try:
        sys.exit(run(_a))
    except SettingsError as _exc:
        print(f"fleetctl: error: {_exc}", file=sys.stderr)
        sys.exit(2)
