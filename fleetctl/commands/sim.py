"""``fleetctl sim SCENARIO``: run a scenario in lockstep SITL, write metrics,
the trajectory CSV and plots.  Exit 0 if the run passed, 1 if not, 2 on bad input."""

from __future__ import annotations

import sys
from pathlib import Path

from fleetctl.faults import parse_fault
from fleetctl.commands import recording_options
from fleetctl.inputs import check_run
from fleetctl.montecarlo import run_many
from fleetctl.missions import mission_monitor
from fleetctl.runner import run_once, simulate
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
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run --runs on this dask.distributed scheduler (tcp://HOST:PORT) instead of local processes")
    p.add_argument("--baseline", choices=("traditional",), default=None, help="run the paper's comparison fleet: no influence factor, no formation change")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault (repeatable): kill-leader@T, kill:V@T, freeze:V@T+D, drop-link:V@T+D")
    recording_options.add_record_arguments(p, "DIR/run.mcap; runs of --runs are not recorded")  # recording hook
    recording_options.add_live_arguments(p, paced=True)
    p.add_argument("--compare", action="store_true", help="also run the traditional fleet on the same world and seed and write DIR/comparison.png (a second run)")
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
    faults = tuple(parse_fault(spec) for spec in args.fault)
    for f in faults:
        if f.vehicle is not None and f.vehicle >= scenario.vehicle_count:
            raise SettingsError("--fault", "", f"{f.label}: vehicle {f.vehicle} is not in the fleet (0..{scenario.vehicle_count - 1})")
    if faults and args.runs is not None:
        raise SettingsError("fleetctl sim", "--fault", "faults apply to single runs, not to --runs")
    if args.scheduler is not None and args.runs is None:
        raise SettingsError("fleetctl sim", "--scheduler", "only with --runs (one run runs here)")
    recording_options.check(args, "fleetctl sim")  # recording hook
    if args.runs is not None and (args.live or args.record is not None):
        raise SettingsError("fleetctl sim", "--runs", "Monte Carlo runs are not recorded; drop --record/--live")
    if args.compare and (scenario.decision is None or args.baseline or args.runs is not None):
        raise SettingsError("fleetctl sim", "--compare", "compares a decision-layer scenario's run with the traditional fleet: needs a [decision] table, not --baseline or --runs")
    check_run(scenario)  # library and route too: nothing is written to --out before every input is good
    seed = scenario.seed if args.seed is None else args.seed
    out = args.out or Path("out") / scenario.name
    out.mkdir(parents=True, exist_ok=True)
    if args.runs is not None:
        summary = run_many(scenario, seed, args.runs, out, baseline=args.baseline, jobs=args.jobs, scheduler=args.scheduler)
        print(
            f"{scenario.name}: {summary['runs']} runs, pass_rate={summary['pass_rate']:.3f}, collisions_total={summary['collisions_total']}, "
            f"worst_min_clearance={_fmt(summary['worst_min_clearance_m'])} m, worst_min_vehicle_distance={_fmt(summary['worst_min_vehicle_distance_m'])} m -> {out}/summary.json"
        )
        return 0 if summary["pass_rate"] == 1.0 else 1
    metrics = run_once(scenario, seed, out, plots=not args.no_plots, baseline=args.baseline, faults=faults,
                       recorder=recording_options.sim_recorder(args, out))
    if args.compare:  # the traditional fleet on the same world and seed, drawn beside this run
        from fleetctl.plots import write_comparison  # matplotlib only when asked

        baseline = simulate(scenario, seed, "traditional", until=mission_monitor(scenario))
        print(f"wrote {write_comparison(out, baseline)}", file=sys.stderr)
    verdict = "PASSED" if metrics["passed"] else "FAILED"
    print(
        f"{scenario.name} seed {seed}: {verdict}  collisions={metrics['collisions']}  "
        f"rms={_fmt(metrics['formation_rms_error_m'])} m  settling={_fmt(metrics['settling_time_s'])} s  "
        f"rtf={metrics['sim_time_s'] / max(metrics['wall_time_s'], 1e-9):.0f}x  -> {out}/"
    )
    return 0 if metrics["passed"] else 1


def _fmt(x) -> str:
    return "n/a" if x is None else f"{x:.4f}"


