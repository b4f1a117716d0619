"""``fleetctl launch SCENARIO --out DIR``: the scenario as separate processes
(router, ``fleetctl sitl``, one ``fleetctl vehicle`` per vehicle) on this
machine, judged on the simulator's ground truth (see :mod:`fleetctl.launch`).

Writes DIR/launch.json at start, one VEHICLE.toml per vehicle, the logs of
every process (DIR/logs/), the truth log and every vehicle's run log, and at the end
metrics.json (and the end of the run in launch.json).  Exit 0 if the run passed, 1 if it failed
or a process died, 2 for bad input, 130 after SIGINT/SIGTERM (everything
stopped, metrics of the part that ran written).
"""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path

from fleetctl.commands import recording_options
from fleetctl.settings import SettingsError

CAN_PORT = 43200


def register(sub) -> None:
    p = sub.add_parser("launch", help="run a scenario as separate processes (router, sitl, one vehicle program each)")
    p.add_argument("scenario", help="built-in name or path to a scenario TOML")
    p.add_argument("--out", type=Path, default=None, help="output directory (default out/launch-SCENARIO)")
    p.add_argument("--driver", choices=("mavlink", "odrive-can", "mixed"), default="mavlink",
                   help="the vehicles' motor driver (mixed: odd vehicles on CAN)")
    p.add_argument("--base-port", type=int, default=None, help="sitl base port (default: a free range)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault by route time, several allowed: kill-leader@T, kill:V@T (SIGKILL), "
                        "freeze:V@T+D (SIGSTOP for D s), drop-link:V@T+D (the vehicle's Zenoh link cut for D s)")
    recording_options.add_live_arguments(p, paced=False)
    p.set_defaults(func=run)


def run(args) -> int:
    from fleetctl import launch as L
    from fleetctl.faults import check_vehicles, parse_fault
    from fleetctl.inputs import check_run
    from fleetctl.outputs import write_json
    from fleetctl.scenario import builtin_names, load_scenario

    scenario = load_scenario(args.scenario)
    check_run(scenario)
    faults = tuple(parse_fault(f) for f in args.fault)
    check_vehicles(faults, scenario.vehicle_count)
    if args.driver != "mavlink" and scenario.vehicle_count > 32:
        raise SettingsError("fleetctl launch", "--driver", "one CAN channel carries at most 32 vehicles")
    if args.base_port is not None and not 1024 <= args.base_port <= 65535 - L.last_port(0, scenario.vehicle_count):
        raise SettingsError("fleetctl launch", "--base-port", f"must leave room for {scenario.vehicle_count} vehicles below 65536")
    is_builtin = args.scenario in builtin_names() and not Path(args.scenario).exists()
    ref = args.scenario if is_builtin else str(Path(args.scenario).resolve())
    out = (args.out or Path("out") / f"launch-{scenario.name}").resolve()
    namespace = args.driver != "mavlink"
    try:
        if namespace:
            L.enter_network_namespace()  # before any process or thread: all of them live in it
        out.mkdir(parents=True, exist_ok=True)
        for stale in ("truth.jsonl", "metrics.json", *(p.name for p in out.glob("run-*.jsonl"))):
            (out / stale).unlink(missing_ok=True)
        plan = L.LaunchPlan(scenario=ref, driver=args.driver, out=out, router_port=L.free_tcp_port(),
                            base_port=args.base_port or L.free_base_port(scenario.vehicle_count), can_port=CAN_PORT,
                            vehicles=scenario.vehicle_count, namespace=namespace, faults=faults)
    except L.LaunchError as exc:
        print(f"fleetctl launch: {exc}", file=sys.stderr)
        return 2
    live = recording_options.live_server(args, "fleetctl launch")
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        metrics, end = L.supervise(plan, scenario, stop.is_set, live)
    except L.LaunchError as exc:
        print(f"fleetctl launch: {exc}", file=sys.stderr)
        return 1
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if live is not None:
            live.close()
    if metrics is None:
        print(f"fleetctl launch: {scenario.name}: stopped before the route started -> {out}/", file=sys.stderr)
        return 130 if stop.is_set() else 1
    write_json(out / "metrics.json", metrics)
    verdict = "PASSED" if metrics["passed"] else "FAILED"
    print(f"{scenario.name} ({args.driver}): {verdict}  end={end['reason']}  completed={metrics['mission_completed']} "
          f"t={metrics['sim_time_s']:.1f} s  collisions={metrics['collisions']}  "
          f"min_clearance={_fmt(metrics['min_clearance_m'])} m  rms={_fmt(metrics['formation_rms_error_m'])} m  "
          f"changes={[c['kind'] + ':' + c['formation'] for c in metrics['formation_changes']]}  -> {out}/")
    if stop.is_set():
        return 130
    return 0 if metrics["passed"] else 1


def _fmt(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"
