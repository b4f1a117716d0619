"""Monte Carlo: the same scenario over N seeds (sensor noise, pose noise, start
jitter all follow the seed), in parallel, summarised.

:func:`map_runs` is the one executor every batch of runs goes through
(``fleetctl sim --runs``, ``fleetctl sweep``): worker processes on this
machine, or a ``dask.distributed`` cluster when a scheduler address is given.
A run depends on its job alone (the scenario and the seed), so both give the
same results for the same seeds.
"""

from __future__ import annotations

import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Callable, Sequence

from fleetctl.outputs import write_json
from fleetctl.progress import Progress
from fleetctl.runner import run_once
from fleetctl.settings import SettingsError

SCHEDULER_CONNECT_TIMEOUT_S = 10.0  # a scheduler that does not answer in this long is a wrong address, not a slow one


def map_runs(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[float], None] | None = None,
) -> list[Any]:
    """``[fn(job) for job in jobs]``, in the order of ``jobs``, computed in parallel.

    ``scheduler`` (``tcp://HOST:PORT``): on that dask.distributed cluster;
    ``fn`` and the jobs must pickle (a module-level function does).  Else on
    ``workers`` processes here (default: every core; 1 runs in this process).
    ``progress`` is told the fraction done after every result."""
    jobs = list(jobs)
    tell = progress or (lambda fraction: None)
    if not jobs:
        return []
    if scheduler is not None:
        return _on_dask(fn, jobs, scheduler, tell)
    workers = workers or len(os.sched_getaffinity(0))
    results: list[Any] = []
    if workers <= 1:
        for job in jobs:
            results.append(fn(job))
            tell(len(results) / len(jobs))
        return results
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
        for res in pool.map(fn, jobs):
            results.append(res)
            tell(len(results) / len(jobs))
    return results


def _on_dask(fn, jobs: list, scheduler: str, tell) -> list:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise SettingsError("--scheduler", "", "dask.distributed is not installed (pip install 'dask[distributed]')") from None
    try:
        client = Client(scheduler, timeout=SCHEDULER_CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:  # refused, unreachable, a malformed address
        raise SettingsError("--scheduler", "", f"cannot reach the dask scheduler at {scheduler!r}: {exc}") from None
    try:
        futures = client.map(fn, jobs, pure=False)  # pure=False: never dedupe two equal jobs into one run
        for k, _ in enumerate(as_completed(futures), start=1):
            tell(k / len(jobs))
        return client.gather(futures)  # in job order; a run that raised raises here
    finally:
        client.close()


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


def run_many(
    scenario, seed: int, n: int, out: Path, baseline: str | None = None, jobs: int | None = None, scheduler: str | None = None,
) -> dict:
    work = [(scenario, seed + i, baseline) for i in range(n)]
    progress = Progress(f"{scenario.name} x{n}", delay_s=0.0)
    results = map_runs(_one, work, workers=jobs, scheduler=scheduler, progress=progress)
    summary = {"scenario": scenario.name, "seed": seed, "baseline": baseline, **summarise(results)}
    write_json(out / "summary.json", summary)
    print(f"wrote {out / 'summary.json'}", file=sys.stderr)
    return summary
