"""``fleetctl replay LOG.mcap --out DIR``: metrics.json, the trajectory CSV and
the plots of a recorded ``fleetctl sim`` run, rebuilt from the recording alone
(docs/recording.md).  Exit 0 if the recorded run passed, 1 if not, 2 on a bad file."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("replay", help="rebuild metrics.json and the plots of a recorded sim run")
    p.add_argument("log", type=Path, help="run.mcap written by fleetctl sim")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.set_defaults(func=run)


def run(args) -> int:
    from fleetctl.metrics import compute_metrics
    from fleetctl.outputs import write_json, write_trajectory
    from fleetctl.recording.replay import load_sim_result  # mcap loads only for this command

    result = load_sim_result(args.log)
    metrics = compute_metrics(result)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "metrics.json", metrics)
    write_trajectory(out / "trajectory.csv", result)
    if not args.no_plots:
        from fleetctl.plots import write_plots

        write_plots(out, result)
    print(f"{result.scenario.name} seed {result.seed}: {'PASSED' if metrics['passed'] else 'FAILED'} (replayed, {len(result.t)} ticks) -> {out}/")
    return 0 if metrics["passed"] else 1
