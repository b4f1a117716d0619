"""``fleetctl vehicle --config VEHICLE.toml``: the vehicle program on a vehicle computer.

Reads and validates the config (exit 2 naming the file and the key), opens
the Zenoh session and the driver it names (through the driver registry),
and ticks the :class:`~fleetctl.node.vehicle.VehicleNode` at ``rate_hz``
until SIGINT/SIGTERM or ``--duration``; then stops the vehicle, closes the
driver and the session and prints one JSON line of counters.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from fleetctl import registry
from fleetctl.brains import build_brain, build_pilot_factory, build_takeover_factory, wreck_guard
from fleetctl.clock_offset import ClockWatch
from fleetctl.commands import recording_options
from fleetctl.commands.options import run_until_signalled, zenoh_bus
from fleetctl.core.follower import FollowerController
from fleetctl.node.loop import RateLoop
from fleetctl.node.vehicle import NodeTimings, VehicleNode
from fleetctl.runlog import RunLog
from fleetctl.scenario import load_scenario
from fleetctl.sdnotify import SdNotifier
from fleetctl.settings import SettingsError
from fleetctl.transport.keys import FleetKeys
from fleetctl.vehicle_config import VehicleConfig, load_vehicle_config

CLOCKS = {"monotonic": time.monotonic, "wall": time.time}


def register(sub) -> None:
    p = sub.add_parser("vehicle", help="run this vehicle's program (leader or follower) over Zenoh")
    p.add_argument("--config", required=True, help="VEHICLE.toml (see deploy/vehicles/)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    recording_options.add_record_arguments(p, "recordings/vehicle-ID-UTC.mcap")  # recording hook
    p.add_argument("--run-log", default=None, metavar="FILE",
                   help="write this vehicle's events and, while it decides, the fleet plan of every tick as JSON lines "
                        "(fleetctl launch judges the run on them)")
    p.set_defaults(func=run)


def _mission(cfg: VehicleConfig, source: str):
    name = cfg.mission
    path = cfg.path(name)
    scenario = load_scenario(str(path) if ("/" in name or name.endswith(".toml")) else name)
    n = scenario.vehicle_count
    for key, vid in (("vehicle_id", cfg.vehicle_id), ("decision_maker", cfg.decision_maker)):
        if vid >= n:
            raise SettingsError(source, key, f"{vid} is not a vehicle of mission {scenario.name!r} (0..{n - 1})")
    return scenario


def _driver(cfg: VehicleConfig, source: str, clock):
    try:
        return registry.build(cfg.driver_type, cfg.driver_table, source=f"{source} [driver]", clock=clock)
    except SettingsError:
        raise
    except (OSError, ValueError) as exc:  # a port in use, a CAN interface that is not there, a key file
        raise SettingsError(source, "driver", f"cannot open {cfg.driver_type}: {exc}") from None


def build_node(cfg: VehicleConfig, scenario, bus, driver, clock) -> VehicleNode:
    t = cfg.timings
    limits = scenario.vehicle.limits
    controller = FollowerController(scenario.controller, limits, compensate_latency=scenario.sim.latency_compensation,
                                    leader_timeout_s=t.leader_state_s, command_period_s=1.0 / cfg.rate_hz)
    timings = NodeTimings(own_pose_timeout_s=t.own_pose_s, order_timeout_s=t.order_s,
                          fleet_state_timeout_s=t.fleet_state_s, formation_period_s=t.formation_period_s,
                          leader_lease_s=t.leader_lease_s, max_clock_skew_s=t.max_clock_skew_s)
    leads = cfg.role == "leader"
    return VehicleNode(
        cfg.vehicle_id, scenario.vehicle_count, driver, driver, bus, FleetKeys(cfg.fleet), controller, limits,
        brain=build_brain(scenario) if leads else None, ranges=driver if hasattr(driver, "scan") else None,
        decision_maker=cfg.decision_maker, pilot_factory=build_pilot_factory(scenario),
        brain_factory=build_takeover_factory(scenario), clock=clock, timings=timings, wreck_guard=wreck_guard(scenario),
    )


# --- systemd supervision and clock check (deploy/systemd, docs/deploy.md) ---------------------------
def _clock_watch(cfg: VehicleConfig, bus, clock, notifier: SdNotifier) -> ClockWatch:
    """Followers check their clock against the decision-maker's states, the decision-maker against everyone's."""
    keys = FleetKeys(cfg.fleet)
    key = keys.states if cfg.role == "leader" else keys.state(cfg.decision_maker)
    return ClockWatch(bus, key, cfg.vehicle_id, clock, report=notifier.status)


def _supervised_tick(node_tick, watch: ClockWatch, notifier: SdNotifier):
    def tick() -> None:
        node_tick()  # raises: no ping this tick, and a loop that only raises is restarted by systemd
        watch.poll()
        notifier.watchdog()
    return tick
# --- end of systemd supervision and clock check --------------------------------------------------------


def _recorder(args, cfg: VehicleConfig, scenario, node, driver, bus, clock):
    """The vehicle's recorder (fleetctl/recording), None with --no-record."""
    path = recording_options.record_path(args, Path("recordings") / f"vehicle-{cfg.vehicle_id}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}.mcap")
    if path is None:
        return None
    from fleetctl.recording.vehicle_recorder import VehicleRecorder  # mcap and foxglove-sdk load only when recording

    try:
        return VehicleRecorder.open(path, node, driver, bus, scenario.world, clock)
    except OSError as exc:
        raise SettingsError("fleetctl vehicle", "--record", f"cannot write {path}: {exc}") from None


def run(args) -> int:
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0.0):
        raise SettingsError("fleetctl vehicle", "--duration", "must be a positive number of seconds")
    recording_options.check(args, "fleetctl vehicle")
    source = args.config
    cfg = load_vehicle_config(source)
    scenario = _mission(cfg, source)
    clock = CLOCKS[cfg.clock]
    z = cfg.zenoh
    bus = driver = node = loop = watch = recorder = run_log = None
    notifier = SdNotifier()
    report: dict = {"vehicle": cfg.vehicle_id, "role": cfg.role}
    try:
        driver = _driver(cfg, source, clock)  # first: it validates the [driver] table
        bus = zenoh_bus(cfg.path(z.config_file) if z.config_file else None, z.mode, z.connect, z.listen, where=source)
        node = build_node(cfg, scenario, bus, driver, clock).start()
        watch = _clock_watch(cfg, bus, clock, notifier)
        tick = node.tick
        if args.run_log:
            try:
                run_log = RunLog(args.run_log, cfg.vehicle_id)
            except OSError as exc:
                raise SettingsError("fleetctl vehicle", "--run-log", f"cannot write {args.run_log}: {exc}") from None

            def tick():  # node.tick, then the plan it made and its events (same now, on the loop's thread)
                now = clock()
                node.publish_state(now)
                node.act(now)
                run_log.record(now, node)
        recorder = _recorder(args, cfg, scenario, node, driver, bus, clock)  # recording hook
        if recorder is not None:
            tick = recorder.wrap(tick)
        notifier.ready(f"vehicle {cfg.vehicle_id} ({cfg.role}) of fleet {cfg.fleet} running at {cfg.rate_hz:g} Hz")  # before the first ping
        loop = RateLoop(_supervised_tick(tick, watch, notifier), cfg.rate_hz, on_error=node.stop_motion, on_exit=node.stop_motion,
                        name=f"vehicle-{cfg.vehicle_id}")
        node.on_new_leader_state = loop.wake  # a follower acts on its leader's state as it arrives
        loop.start()
        run_until_signalled(args.duration)
    finally:
        notifier.stopping()
        if watch is not None:
            watch.close()
            report["clock"] = dict(watch.counters) | {"beyond_tolerance": watch.monitor.beyond}
        if loop is not None:
            loop.stop()
            report |= {"node": dict(node.counters), "loop": dict(loop.counters), "driver": driver.health().state.value}
        if recorder is not None:  # recording hook: last health and counters, then the file's summary
            recorder.close()
            report["recording"] = str(recorder.path)
        if node is not None:
            node.close()
        if driver is not None:
            driver.stop()
            driver.close()
        if bus is not None:
            bus.close()
        if run_log is not None:
            run_log.close()
    report["bus"] = dict(bus.counters)
    if notifier.enabled:
        report["notify"] = dict(notifier.counters)
    notifier.close()
    print(json.dumps(report), flush=True)
    return 0
