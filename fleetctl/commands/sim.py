"""``fleetctl sim SCENARIO``: run a scenario in lockstep SITL, write metrics,
the trajectory CSV and plots.  Exit 0 if the run passed, 1 if not, 2 on bad input."""

from __future__ import annotations

import sys
from pathlib import Path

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
    from fleetctl.inputs import check_run

    check_run(scenario)  # library and route too: nothing is written to --out before every input is good
    seed = scenario.seed if args.seed is None else args.seed
    out = args.out or Path("out") / scenario.name
    out.mkdir(parents=True, exist_ok=True)
    if args.runs is not None:
        from fleetctl.montecarlo import run_many

        summary = run_many(scenario, seed, args.runs, out, baseline=args.baseline, jobs=args.jobs)
        print(
            f"{scenario.name}: {summary['runs']} runs, pass_rate={summary['pass_rate']:.3f}, collisions_total={summary['collisions_total']}, "
            f"worst_min_clearance={_fmt(summary['worst_min_clearance_m'])} m, worst_min_vehicle_distance={_fmt(summary['worst_min_vehicle_distance_m'])} m -> {out}/summary.json"
        )
        return 0 if summary["pass_rate"] == 1.0 else 1
    metrics = run_once(scenario, seed, out, plots=not args.no_plots, baseline=args.baseline)
    verdict = "PASSED" if metrics["passed"] else "FAILED"
    print(
        f"{scenario.name} seed {seed}: {verdict}  collisions={metrics['collisions']}  "
        f"rms={_fmt(metrics['formation_rms_error_m'])} m  settling={_fmt(metrics['settling_time_s'])} s  "
        f"rtf={metrics['sim_time_s'] / max(metrics['wall_time_s'], 1e-9):.0f}x  -> {out}/"
    )
    return 0 if metrics["passed"] else 1


def simulate(scenario, seed: int, baseline: str | None = None, progress=None):
    """One lockstep run of ``scenario``: its brain, its scanners, the simulator.
    Returns the :class:`~sim_backend.lockstep.SimResult`."""
    # imported here so `fleetctl sim --list` and bad-input errors stay fast
    from fleetctl.brains import build_brain
    from sim_backend.lockstep import LockstepSim

    return LockstepSim(scenario, build_brain(scenario, baseline), seed, scan_fn=scanner_for(scenario)).run(progress=progress)


def run_once(scenario, seed: int, out: Path | None, plots: bool, progress_label: str | None = None, baseline: str | None = None) -> dict:
    from fleetctl.metrics import compute_metrics
    from fleetctl.outputs import write_json, write_trajectory
    from fleetctl.progress import Progress

    result = simulate(scenario, seed, baseline, progress=Progress(progress_label or scenario.name))
    metrics = compute_metrics(result)
    if out is not None:
        write_json(out / "metrics.json", metrics)
        write_trajectory(out / "trajectory.csv", result)
        if plots:
            from fleetctl.plots import write_plots

            write_plots(out, result)
    return metrics


def scanner_for(scenario):
    """The range scanner of every vehicle, at the sensor's rate (None if the scenario has none)."""
    if scenario.sensor is None:
        return None
    from sim_backend.range_sensor import RangeSensor
    from sim_backend.world import World

    sensor, world = RangeSensor(scenario.sensor), World(scenario.world)
    period = scenario.sensor.period_s
    state = {"next": 0.0}

    def scan(t, poses, rng):
        if t + 1e-9 < state["next"]:
            return {}
        state["next"] = t + period
        return dict(enumerate(sensor.scan_many(poses, world, t, rng)))

    return scan


def _fmt(x) -> str:
    return "n/a" if x is None else f"{x:.4f}"


