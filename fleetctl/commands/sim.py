"""``fleetctl sim SCENARIO``: run a scenario in lockstep SITL, write metrics,
the trajectory CSV and plots.  Exit 0 if the run passed, 1 if not, 2 on bad input."""

from __future__ import annotations

import math
from pathlib import Path

from fleetctl.inputs import check_run
from fleetctl.montecarlo import run_many
from fleetctl.runner import run_once
from fleetctl.scenario import builtin_names, load_scenario, with_vehicles
from fleetctl.settings import SettingsError


def register(sub) -> None:
    p = sub.add_parser("sim", help="run a scenario in lockstep SITL")
    p.add_argument("scenario", nargs="?", help="built-in name or path to a scenario TOML")
    p.add_argument("--list", action="store_true", help="list the built-in scenarios and exit")
    p.add_argument("--out", type=Path, default=None, help="output directory (default: out/SCENARIO)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument("--vehicles", type=int, default=None, help="replace the fleet by a generated line abreast of N vehicles")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--runs", type=int, default=None, help="Monte Carlo: N seeded runs (seeds S, S+1, ...); writes DIR/summary.json")
    p.add_argument("--jobs", type=int, default=None, help="worker processes for --runs (default: all cores)")
    p.add_argument("--baseline", choices=("traditional",), default=None, help="run the paper's comparison fleet: no influence factor, no formation change")
    # recording and live view (fleetctl/recording, docs/recording.md)
    p.add_argument("--record", type=Path, default=None, help="MCAP recording of the run (default: DIR/run.mcap; not with --runs)")
    p.add_argument("--no-record", action="store_true", help="write no recording")
    p.add_argument("--live", action="store_true", help="serve the run over the Foxglove WebSocket protocol, paced to real time")
    p.add_argument("--live-port", type=int, default=8765, help="port of the Foxglove WebSocket server on 127.0.0.1 (0: any free one)")
    p.add_argument("--speed", type=float, default=1.0, help="with --live: simulated seconds per wall-clock second")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.list:
        for name in builtin_names():
            print(f"{name:32s} {load_scenario(name).description}")
        return 0
    if not args.scenario:
        raise SettingsError("fleetctl sim", "SCENARIO", "a scenario name or path is required (see --list)")
    scenario = load_scenario(args.scenario)
    if args.vehicles is not None:
        scenario = with_vehicles(scenario, args.vehicles)  # checks the range and the run's size again
    if args.seed is not None and args.seed < 0:
        raise SettingsError("fleetctl sim", "--seed", "must be >= 0")
    if args.runs is not None and not 1 <= args.runs <= 100000:
        raise SettingsError("fleetctl sim", "--runs", "must be between 1 and 100000")
    check_run(scenario)  # library and route too: nothing is written to --out before every input is good
    seed = scenario.seed if args.seed is None else args.seed
    out = args.out or Path("out") / scenario.name
    out.mkdir(parents=True, exist_ok=True)
    if args.runs is not None:
        summary = run_many(scenario, seed, args.runs, out, baseline=args.baseline, jobs=args.jobs)
        print(
            f"{scenario.name}: {summary['runs']} runs, pass_rate={summary['pass_rate']:.3f}, collisions_total={summary['collisions_total']}, "
            f"worst_min_clearance={_fmt(summary['worst_min_clearance_m'])} m, worst_min_vehicle_distance={_fmt(summary['worst_min_vehicle_distance_m'])} m -> {out}/summary.json"
        )
        return 0 if summary["pass_rate"] == 1.0 else 1
    metrics = run_once(scenario, seed, out, plots=not args.no_plots, baseline=args.baseline, recorder=_recorder(args, out))
    verdict = "PASSED" if metrics["passed"] else "FAILED"
    print(
        f"{scenario.name} seed {seed}: {verdict}  collisions={metrics['collisions']}  "
        f"rms={_fmt(metrics['formation_rms_error_m'])} m  settling={_fmt(metrics['settling_time_s'])} s  "
        f"rtf={metrics['sim_time_s'] / max(metrics['wall_time_s'], 1e-9):.0f}x  -> {out}/"
    )
    return 0 if metrics["passed"] else 1


def _recorder(args, out: Path):
    """The run's recorder (fleetctl/recording), or None with --no-record and no --live."""
    if not (math.isfinite(args.speed) and args.speed > 0.0):
        raise SettingsError("fleetctl sim", "--speed", "must be a positive number")
    if not 0 <= args.live_port <= 65535:
        raise SettingsError("fleetctl sim", "--live-port", "must be a port number (0-65535)")
    path = None if args.no_record else (args.record or out / "run.mcap")
    if path is None and not args.live:
        return None
    from fleetctl.recording.sim_recorder import SimRecorder  # mcap and foxglove-sdk load only for a recorded run

    live = pacer = None
    if args.live:
        from fleetctl.recording.live import LiveServer, Pacer

        try:
            live = LiveServer(port=args.live_port)
        except Exception as exc:  # the port is taken
            raise SettingsError("fleetctl sim", "--live-port", f"cannot serve on 127.0.0.1:{args.live_port}: {exc}") from None
        pacer = Pacer(args.speed)
        print(f"fleetctl sim: Foxglove WebSocket on ws://127.0.0.1:{live.port}", flush=True)
    return SimRecorder.to_file(path, baseline=args.baseline, live=live, pacer=pacer)


def _fmt(x) -> str:
    return "n/a" if x is None else f"{x:.4f}"


