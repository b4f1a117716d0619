"""``fleetctl sitl SCENARIO --base-port P``: the scenario's vehicles in real time,
each behind an emulated autopilot on MAVLink 2 at UDP 127.0.0.1:P+10*i
(vehicle 0 is the leader), like a fleet of ArduPilot Rover SITL instances.
``--tcp`` also serves vehicle i on TCP 127.0.0.1:P+10*i, as ArduPilot SITL
does on 5760+10*i; ``--gcs udp:HOST:PORT`` streams every vehicle's telemetry
to a ground station as well.  Ports follow :mod:`fleetctl.conventions`.

Every vehicle's autopilot serves OBSTACLE_DISTANCE and DISTANCE_SENSOR from
the scenario's ``[sensor]`` (at its rate; none without one), so whichever
vehicle leads (a promoted sub-fleet leader too) has its scans.  With
``--can-interface`` the vehicles named by ``--can-vehicles`` (default all)
get two ODrive axes each (nodes 2i, 2i+1; on ``udp_multicast`` vehicle i has
its own bus on port ``--can-port``+i; ``--can-watchdog`` sets the axes'
watchdog, default the commissioned board's 0.25 s) and their scanner reports
on its own: OBSTACLE_DISTANCE to UDP 127.0.0.1:BASE+10*i+5.  ``--truth-log FILE`` writes
the true poses of every physics step as JSON lines (``fleetctl launch``
judges the run on them).

At start one JSON line per vehicle names its endpoints; then every
``--status-period`` seconds (and once at the end) one JSON status line per
vehicle (``"t"``: seconds since start, pose, mode, armed, peers, counters).  It
runs until SIGINT/SIGTERM or ``--duration`` and exits cleanly (0).  Other
emulators (CAN) attach per vehicle through
:meth:`sim_backend.realtime.RealtimeRunner.attach` in :func:`build`.
"""

from __future__ import annotations

import ipaddress
import json
from pathlib import Path
import math
import signal
import sys
import threading
import time

import numpy as np

from fleetctl.conventions import last_port, mavlink_port, scan_port
from fleetctl.settings import SettingsError


def register(sub) -> None:
    p = sub.add_parser("sitl", help="serve the scenario's vehicles as emulated MAVLink autopilots in real time")
    p.add_argument("scenario", help="built-in name or path to a scenario TOML")
    p.add_argument("--base-port", type=int, default=5760, help="vehicle i listens on UDP 127.0.0.1:BASE+10*i (default 5760)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--flavour", choices=("ardupilot", "px4"), default="ardupilot", help="autopilot to emulate")
    p.add_argument("--signing-key", default=None, help="file with the 32-byte MAVLink 2 signing key (raw or hex) of every vehicle")
    p.add_argument("--signing-keys", default=None, metavar="DIR",
                   help="per-vehicle signing keys: vehicle i's is DIR/vehicle-i.key (what fleetctl launch generates)")
    p.add_argument("--tcp", action="store_true", help="also serve vehicle i on TCP 127.0.0.1:BASE+10*i, like ArduPilot SITL")
    p.add_argument("--gcs", default=None, metavar="udp:HOST:PORT", help="also stream every vehicle's telemetry to this ground station")
    p.add_argument("--command-sysids", default="245,255", metavar="ID,ID",
                   help="MAVLink system ids whose frames the autopilots believe (default 245 = our drivers, 255 = a GCS)")
    p.add_argument("--status-period", type=float, default=5.0, help="seconds between JSON status lines (default 5)")
    p.add_argument("--can-interface", choices=("socketcan", "virtual", "udp_multicast"), default=None,
                   help="also emulate two ODrive axes per vehicle on this python-can interface (nodes 2i, 2i+1)")
    p.add_argument("--can-channel", default="can0", help="CAN channel (can0/vcan0, a virtual name, a multicast group)")
    p.add_argument("--can-port", type=int, default=None, help="udp_multicast: vehicle i's bus is on UDP port CAN_PORT+i")
    p.add_argument("--can-vehicles", default=None, metavar="ID,ID", help="only these vehicles have CAN axes (default all)")
    p.add_argument("--can-watchdog", type=float, default=None, metavar="S",
                   help="the emulated axes' watchdog timeout in seconds (default: the commissioned board's 0.25)")
    p.add_argument("--truth-log", default=None, metavar="FILE", help="write every physics step's true poses as JSON lines")
    p.set_defaults(func=run)


def _check(args) -> None:
    if not 1 <= args.base_port <= 65535:
        raise SettingsError("fleetctl sitl", "--base-port", "must be a UDP port 1..65535")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0.0):
        raise SettingsError("fleetctl sitl", "--duration", "must be a positive number of seconds")
    if not (math.isfinite(args.status_period) and 0.1 <= args.status_period <= 3600.0):
        raise SettingsError("fleetctl sitl", "--status-period", "must be 0.1..3600 seconds")
    parse_gcs(args.gcs)
    parse_sysids(args.command_sysids)
    can_port = getattr(args, "can_port", None)
    if can_port is not None and not 1 <= can_port <= 65535 - 32:
        raise SettingsError("fleetctl sitl", "--can-port", "must be a UDP port 1..65503")
    watchdog = getattr(args, "can_watchdog", None)
    if watchdog is not None and not (math.isfinite(watchdog) and 0.0 < watchdog <= 60.0):
        raise SettingsError("fleetctl sitl", "--can-watchdog", "must be 0 < S <= 60 seconds")


def parse_gcs(text: str | None) -> tuple[tuple[str, int], ...]:
    """``udp:HOST:PORT`` (HOST an IPv4 address: no name lookups) -> ((HOST, PORT),); None -> ()."""
    if text is None:
        return ()
    kind, _, rest = text.partition(":")
    host, _, port = rest.rpartition(":")
    try:
        ipaddress.IPv4Address(host)
        ok = kind == "udp" and port.isdigit() and 1 <= int(port) <= 65535
    except ValueError:
        ok = False
    if not ok:
        raise SettingsError("fleetctl sitl", "--gcs", f"{text!r}: expected udp:IPV4:PORT, e.g. udp:127.0.0.1:14550")
    return ((host, int(port)),)


def parse_sysids(text: str) -> tuple[int, ...]:
    parts = [p.strip() for p in str(text).split(",")]
    if not parts or not all(p.isdigit() and 1 <= int(p) <= 255 for p in parts):
        raise SettingsError("fleetctl sitl", "--command-sysids", f"{text!r}: expected system ids 1..255, comma-separated")
    return tuple(int(p) for p in parts)

def parse_vehicles(text: str | None, n: int) -> list[int]:
    """``--can-vehicles``: comma-separated vehicle ids of the scenario; None -> all."""
    if text is None:
        return list(range(n))
    parts = [p.strip() for p in str(text).split(",") if p.strip()]
    if not parts or not all(p.isdigit() and int(p) < n for p in parts):
        raise SettingsError("fleetctl sitl", "--can-vehicles", f"{text!r}: expected vehicle ids 0..{n - 1}, comma-separated")
    return sorted({int(p) for p in parts})


def signing_keys(args, vehicles: int) -> list[bytes | None]:
    """Each vehicle's MAVLink signing key (None: unsigned); file errors name the file."""
    from drivers.mavlink.config import read_signing_key  # the key file format only

    one, folder = args.signing_key, getattr(args, "signing_keys", None)
    if one and folder:
        raise SettingsError("fleetctl sitl", "--signing-keys", "give --signing-key (one for all) or --signing-keys (one each), not both")
    if folder:
        return [read_signing_key(Path(folder) / f"vehicle-{i}.key") for i in range(vehicles)]
    return [read_signing_key(one) if one else None] * vehicles


def build(scenario, args):
    """The runner with one autopilot per vehicle, every vehicle's range sensor,
    CAN axes and scanner streams if asked, and the truth log if asked."""
    from sim_backend.mavlink_autopilot import AutopilotSettings, MavlinkAutopilot
    from sim_backend.range_sensor import RangeSensor
    from sim_backend.realtime import FleetScanner, RealtimeRunner, TruthLog, spec_from_scenario
    from sim_backend.world import World

    spec = spec_from_scenario(scenario)
    top = last_port(args.base_port, spec.vehicle_count)
    if top > 65535:
        raise SettingsError("fleetctl sitl", "--base-port", f"{spec.vehicle_count} vehicles need ports up to {top}")
    can_interface = getattr(args, "can_interface", None)
    can_vehicles = parse_vehicles(getattr(args, "can_vehicles", None), spec.vehicle_count) if can_interface else []
    keys = signing_keys(args, spec.vehicle_count)
    runner = RealtimeRunner(spec)
    truth_log = getattr(args, "truth_log", None)
    if truth_log:
        try:
            runner.attach(0, TruthLog(runner.physics, truth_log))
        except OSError as exc:
            raise SettingsError("fleetctl sitl", "--truth-log", f"cannot write {truth_log}: {exc}") from None
    scanner = None
    if scenario.sensor is not None:  # first: a tick's scans are taken before anything reports them
        scanner = FleetScanner(runner.physics, RangeSensor(scenario.sensor), World(scenario.world),
                               np.random.default_rng([scenario.seed, 3]))
        runner.attach(0, scanner)
    scan_hz = min(scenario.sensor.rate_hz, 100.0) if scenario.sensor is not None else 10.0
    tcp = getattr(args, "tcp", False)
    gcs = parse_gcs(getattr(args, "gcs", None))
    sysids = parse_sysids(getattr(args, "command_sysids", "245,255"))
    try:
        for i in range(spec.vehicle_count):
            port = mavlink_port(args.base_port, i)
            ap = MavlinkAutopilot(
                runner.physics, i, port=port, tcp_port=port if tcp else None, fixed_peers=gcs,
                settings=AutopilotSettings(flavour=args.flavour, system_id=min(i + 1, 255), command_system_ids=sysids,
                                           obstacle_distance_hz=scan_hz, distance_sensor_hz=scan_hz),
                scan_provider=scanner.provider(i) if scanner is not None else None, signing_key=keys[i],
            )
            runner.attach(i, ap)
    except OSError:
        runner.close()  # the sockets already open
        raise
    if can_interface:  # after the autopilots: with CAN, the wheels move the vehicle
        _attach_can(runner, args, can_vehicles, scanner, scan_hz)
    return runner


def _attach_can(runner, args, vehicles: list[int], scanner, scan_hz: float) -> None:
    from sim_backend.mavlink_sensors import ScanStreamer
    from sim_backend.odrive_axis import AxisConfig
    from sim_backend.odrive_emulator import attach_can_vehicles

    can_port = getattr(args, "can_port", None)
    per_vehicle = (lambda i: {"port": can_port + i}) if can_port is not None and args.can_interface == "udp_multicast" else None
    try:
        # no slip: the encoders agree with the ground; the vehicle's speed lag becomes the axes' velocity loop
        watchdog = getattr(args, "can_watchdog", None)
        axes = AxisConfig(tau_s=min(runner.spec.actuator.tau_s, 5.0),
                          **({"watchdog_timeout_s": watchdog} if watchdog is not None else {}))
        attach_can_vehicles(runner, args.can_interface, args.can_channel, vehicles=vehicles, bus_kwargs_of=per_vehicle,
                            axis_config=axes, no_slip=True)
    except Exception as exc:  # python-can raises OSError or CanError subclasses
        runner.close()
        raise SettingsError("fleetctl sitl", "--can-interface",
                            f"cannot open {args.can_interface} channel {args.can_channel!r}: {exc}") from None
    if scanner is not None:  # a CAN vehicle has no autopilot link: its scanner reports on its own port
        for i in vehicles:
            runner.attach(i, ScanStreamer(scanner.provider(i), scan_port(args.base_port, i), scan_hz, system_id=min(i + 1, 255)))


def run(args) -> int:
    from fleetctl.scenario import load_scenario

    from fleetctl.inputs import check_run

    _check(args)
    scenario = load_scenario(args.scenario)
    check_run(scenario, args.signing_key)  # before any port is opened
    try:
        runner = build(scenario, args)
    except OSError as exc:  # port in use
        print(f"fleetctl sitl: cannot open ports from {args.base_port}: {exc}", file=sys.stderr)
        return 2
    can_vehicles = set(parse_vehicles(args.can_vehicles, runner.spec.vehicle_count)) if args.can_interface else set()
    for i in range(runner.spec.vehicle_count):
        port = mavlink_port(args.base_port, i)
        line = {
            "vehicle": i,
            "role": "leader" if i == 0 else "follower",
            "system_id": min(i + 1, 255),
            "flavour": args.flavour,
            "mavlink_listen": f"udp:127.0.0.1:{port}",
            "connect": f"udpout:127.0.0.1:{port}",
            "signed": bool(args.signing_key or args.signing_keys),
        }
        if args.tcp:
            line["tcp"] = f"tcp:127.0.0.1:{port}"
        if args.gcs:
            line["gcs"] = args.gcs
        if i in can_vehicles:
            line["can"] = {"interface": args.can_interface, "channel": args.can_channel,
                           **({"port": args.can_port + i} if args.can_port is not None else {})}
            if scenario.sensor is not None:
                line["scan_stream"] = f"udp:127.0.0.1:{scan_port(args.base_port, i)}"
        print(json.dumps(line), flush=True)
    from sim_backend.mavlink_autopilot import MavlinkAutopilot

    autopilots = [hw for hws in runner.hardware for hw in hws if isinstance(hw, MavlinkAutopilot)]
    thread, stop = runner.start_thread(args.duration)
    previous = {}
    if threading.current_thread() is threading.main_thread():  # only there can Python take signals
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    start = time.monotonic()
    try:
        next_status = start + args.status_period
        while thread.is_alive():
            thread.join(max(next_status - time.monotonic(), 0.0))
            if time.monotonic() >= next_status:
                _print_status(autopilots, time.monotonic() - start)
                next_status += args.status_period
    finally:
        stop.set()
        thread.join()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        _print_status(autopilots, time.monotonic() - start)
        runner.close()
    print(f"fleetctl sitl: stopped after {runner.ticks} physics steps", file=sys.stderr)
    return 0


def _print_status(autopilots, t: float) -> None:
    for ap in autopilots:
        print(json.dumps({"t": round(t, 2), **ap.status()}), flush=True)
