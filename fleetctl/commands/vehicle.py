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

from fleetctl import registry
from fleetctl.brains import build_brain
from fleetctl.commands.options import run_until_signalled, zenoh_bus
from fleetctl.core.follower import FollowerController
from fleetctl.node.loop import RateLoop
from fleetctl.node.vehicle import NodeTimings, VehicleNode
from fleetctl.runlog import PlanLog
from fleetctl.scenario import load_scenario
from fleetctl.settings import SettingsError
from fleetctl.transport.keys import FleetKeys
from fleetctl.vehicle_config import VehicleConfig, load_vehicle_config

CLOCKS = {"monotonic": time.monotonic, "wall": time.time}


def register(sub) -> None:
    p = sub.add_parser("vehicle", help="run this vehicle's program (leader or follower) over Zenoh")
    p.add_argument("--config", required=True, help="VEHICLE.toml (see deploy/vehicles/)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--plan-log", default=None, metavar="FILE",
                   help="decision-maker only: write the fleet plan of every tick as JSON lines (fleetctl launch judges the run on it)")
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
                                    leader_timeout_s=t.leader_state_s)
    timings = NodeTimings(own_pose_timeout_s=t.own_pose_s, setpoint_timeout_s=t.setpoint_s,
                          fleet_state_timeout_s=t.fleet_state_s, formation_period_s=t.formation_period_s)
    leads = cfg.role == "leader"
    return VehicleNode(
        cfg.vehicle_id, scenario.vehicle_count, driver, driver, bus, FleetKeys(cfg.fleet), controller, limits,
        brain=build_brain(scenario) if leads else None, ranges=driver if hasattr(driver, "scan") else None,
        decision_maker=cfg.decision_maker, clock=clock, timings=timings,
    )


def run(args) -> int:
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0.0):
        raise SettingsError("fleetctl vehicle", "--duration", "must be a positive number of seconds")
    source = args.config
    cfg = load_vehicle_config(source)
    scenario = _mission(cfg, source)
    clock = CLOCKS[cfg.clock]
    z = cfg.zenoh
    if args.plan_log and cfg.role != "leader":
        raise SettingsError("fleetctl vehicle", "--plan-log", "only the decision-maker (role = \"leader\") has a plan")
    bus = driver = node = loop = plan_log = None
    report: dict = {"vehicle": cfg.vehicle_id, "role": cfg.role}
    try:
        driver = _driver(cfg, source, clock)  # first: it validates the [driver] table
        bus = zenoh_bus(cfg.path(z.config_file) if z.config_file else None, z.mode, z.connect, z.listen, where=source)
        node = build_node(cfg, scenario, bus, driver, clock).start()
        tick = node.tick
        if args.plan_log:
            try:
                plan_log = PlanLog(args.plan_log)
            except OSError as exc:
                raise SettingsError("fleetctl vehicle", "--plan-log", f"cannot write {args.plan_log}: {exc}") from None

            def tick():  # node.tick, then the plan it made (same now, on the loop's thread)
                now = clock()
                node.publish_state(now)
                node.act(now)
                plan_log.record(now, node.route_start_s, node.last_plan)
        loop = RateLoop(tick, cfg.rate_hz, on_error=node.stop_motion, on_exit=node.stop_motion,
                        name=f"vehicle-{cfg.vehicle_id}").start()
        run_until_signalled(args.duration)
    finally:
        if loop is not None:
            loop.stop()
            report |= {"node": dict(node.counters), "loop": dict(loop.counters), "driver": driver.health().state.value}
        if node is not None:
            node.close()
        if driver is not None:
            driver.stop()
            driver.close()
        if bus is not None:
            bus.close()
        if plan_log is not None:
            plan_log.close()
    report["bus"] = dict(bus.counters)
    print(json.dumps(report), flush=True)
    return 0
