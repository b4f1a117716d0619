"""Benchmarks of the formation core and the lockstep simulator (``fleetctl bench``)."""

from __future__ import annotations

import statistics
import time

import numpy as np

from fleetctl.core.control import ControllerGains, VehicleLimits, follower_law
from fleetctl.runner import simulate
from fleetctl.scenario import load_scenario

RTF_SCENARIOS = ("formation-keeping", "formation-keeping-realistic", "fleet-100", "narrowing", "obstruction")


def _median_us(fn, iterations: int) -> float:
    samples = []
    for _ in range(iterations):
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    return statistics.median(samples) / 1000.0


def bench_follower_law(args) -> dict:
    """Median time of one control-law evaluation: one follower, and a 99-follower batch."""
    rng = np.random.default_rng(0)
    gains, limits = ControllerGains(), VehicleLimits()
    out = {}
    for label, n in (("", 1), ("_batch99", 99)):
        poses = rng.normal(0.0, 5.0, (n, 3))
        slots = rng.normal(0.0, 5.0, (n, 2))
        leader = np.array([1.0, 2.0, 0.3])
        iters = 500 if args.quick else 5000
        out[f"follower_law_us_median{label}"] = round(
            _median_us(lambda: follower_law(poses, leader, 1.0, 0.05, slots, gains, limits), iters), 2
        )
    return out


def bench_sim_rtf(args) -> dict:
    """Simulated seconds per wall second of the lockstep simulator, per scenario
    (median of 3 runs; 1 with --quick). Brain, physics, contacts and recording
    included; file output and plots excluded."""
    rtf = {}
    for name in RTF_SCENARIOS:
        sc = load_scenario(name)
        runs = []
        for _ in range(1 if args.quick else 3):
            res = simulate(sc, sc.seed)
            runs.append(res.t[-1] / res.wall_time_s)
        rtf[name] = round(statistics.median(runs), 1)
    return {"sim_rtf": rtf}
