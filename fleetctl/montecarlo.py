"""Monte Carlo: the same scenario over N seeds (sensor noise, pose noise, start
jitter all follow the seed), in parallel worker processes, summarised."""

from __future__ import annotations

import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from fleetctl.outputs import write_json
from fleetctl.progress import Progress
from fleetctl.runner import run_once


def _one(job) -> dict:
    scenario, seed, baseline = job
    metrics = run_once(scenario, seed, None, plots=False, baseline=baseline)
    metrics.pop("events", None)  # per-run events stay out of the summary; rerun a seed to see them
    return metrics


def summarise(runs: list[dict]) -> dict:
    def worst(key):
        vals = [r[key] for r in runs if r[key] is not None]
        return min(vals) if vals else None

    return {
        "runs": len(runs),
        "pass_rate": sum(1 for r in runs if r["passed"]) / len(runs),
        "collisions_total": sum(r["collisions"] for r in runs),
        "worst_min_clearance_m": worst("min_clearance_m"),
        "worst_min_vehicle_distance_m": worst("min_vehicle_distance_m"),
        "failed_seeds": [r["seed"] for r in runs if not r["passed"]],
        "per_run": runs,
    }


def run_many(scenario, seed: int, n: int, out: Path, baseline: str | None = None, jobs: int | None = None) -> dict:
    jobs = jobs or len(os.sched_getaffinity(0))
    work = [(scenario, seed + i, baseline) for i in range(n)]
    progress = Progress(f"{scenario.name} x{n}", delay_s=0.0)
    results: list[dict] = []
    if jobs <= 1:
        for k, job in enumerate(work):
            results.append(_one(job))
            progress((k + 1) / n)
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for k, res in enumerate(pool.map(_one, work)):
                results.append(res)
                progress((k + 1) / n)
    summary = {"scenario": scenario.name, "seed": seed, "baseline": baseline, **summarise(results)}
    write_json(out / "summary.json", summary)
    print(f"wrote {out / 'summary.json'}", file=sys.stderr)
    return summary
