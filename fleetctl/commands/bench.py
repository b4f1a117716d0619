"""``fleetctl bench``: measured figures as one JSON object on stdout.

Each entry of ``BENCHMARKS`` is "module:function"; the function takes the
parsed arguments and returns a dict of figures that is merged into the output.
Timings are medians over repeated runs, measured here and now: nothing is
hard-coded, and no test asserts on them.
"""

from __future__ import annotations

import importlib
import json
import platform
import sys
import time

BENCHMARKS = (
    "fleetctl.benchmarks:bench_follower_law",
    "fleetctl.benchmarks:bench_sim_rtf",
    "fleetctl.benchmarks_leader:bench_leader_cycle",
    "drivers.mavlink.bench:bench_mavlink_follower_cycle",
    "drivers.odrive_can.bench:bench_can_follower_cycle",
    "fleetctl.benchmarks_zenoh:bench_zenoh_latency",
    "fleetctl.benchmarks_scale:bench_scale",  # only with --scale: 51 processes, about a minute
)


def register(sub) -> None:
    p = sub.add_parser("bench", help="measure speed figures; prints one JSON object")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (for smoke tests)")
    p.add_argument("--only", action="append", default=[], help="run only benchmarks whose name contains this")
    p.add_argument("--scale", action="store_true", help="also run scale_50: 1 leader + 49 follower processes through one router")
    p.set_defaults(func=run)


def run(args) -> int:
    out: dict = {"machine": {"python": platform.python_version(), "processor": platform.machine(), "cpus": _cpus()}}
    for spec in BENCHMARKS:
        if args.only and not any(s in spec for s in args.only):
            continue
        mod, fn = spec.split(":")
        t0 = time.perf_counter()
        out.update(getattr(importlib.import_module(mod), fn)(args))
        print(f"bench: {fn} took {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    out["peak_rss_mib"] = round(_peak_rss_mib(), 1)
    print(json.dumps(out, indent=2, sort_keys=True))
    return 0


def _peak_rss_mib() -> float:
    """Peak resident memory of this process (all benchmarks so far)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
