"""Perception against the world's truth, in whole lockstep runs of the built-in worlds.

What the decision-maker's perception reported, tick by tick, compared with the
geometry of the scenario's world:

* ``narrowing``: no obstacle may ever be confirmed (the world has none), and
  the free lane while the look-ahead lies wholly inside the 12 m section
  (leader at x in [138, 165]: window [-8, +45] m along the road) is within
  0.5 m of 12 m;
* ``obstruction``: the channels W_1 (left) and W_2 (right) the split was
  decided on, against the free widths beside the obstacle (18 m and 15 m).

The suite runs a few seeds (tests/test_perception_truth.py); the 100-seed
check is this script, run by hand:

    .venv/bin/python tests/perception_truth.py --seeds 100

Measured on 2026-12-15 (branch ``faithful``): narrowing, 100 seeds: no
obstacle confirmed in any run, lane in the 12 m section 11.62..11.74 m, 100/100
completed; obstruction, 20 seeds: W_1 - truth -1.40..-0.11 m, W_2 - truth
-1.22..+1.93 m (the split is decided ~44 m out, where half a sector is 1.9 m),
20/20 completed.  The script exits 1 while the channels miss 0.5 m.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from fleetctl.brains import build_brain
from fleetctl.metrics import compute_metrics
from fleetctl.missions import mission_monitor
from fleetctl.runner import simulate
from fleetctl.scenario import load_scenario

NARROW_SECTION_X = (138.0, 165.0)  # leader positions whose whole look-ahead window is in the 12 m section
NARROW_WIDTH_M = 12.0


@dataclass
class NarrowingTruth:
    seed: int
    obstacle_ticks: int  # ticks with an obstacle confirmed (the world has none)
    lane_min_m: float  # the perceived lane while the look-ahead is in the 12 m section
    lane_max_m: float
    completed: bool


@dataclass
class ChannelTruth:
    seed: int
    W_1: float  # what the split was decided on
    W_2: float
    true_W_1: float
    true_W_2: float
    completed: bool


def _run(name: str, seed: int, per_tick):
    sc = load_scenario(name)
    brain = build_brain(sc)
    done = mission_monitor(sc)

    def until(t, poses, plan, lost):
        per_tick(brain, poses)
        return done(t, poses, plan, lost)

    return sc, simulate(sc, seed, brain=brain, until=until)


def narrowing_truth(seed: int) -> NarrowingTruth:
    obstacle, lanes = [0], []

    def per_tick(brain, poses):
        p = next(g for g in brain.groups if g.leader == 0).perception
        obstacle[0] += bool(p.road is not None and p.road.obstacle_valid)
        if NARROW_SECTION_X[0] <= poses[0, 0] <= NARROW_SECTION_X[1] and p.lane is not None:
            lanes.append(p.lane.width)

    _, res = _run("narrowing", seed, per_tick)
    lanes_a = np.asarray(lanes) if lanes else np.array([math.nan])
    return NarrowingTruth(seed, obstacle[0], float(lanes_a.min()), float(lanes_a.max()), bool(compute_metrics(res)["mission_completed"]))


def true_channels(scenario) -> tuple[float, float]:
    """(left, right) free widths beside the world's obstacle, from its polygon and the road edges there."""
    obstacle = np.asarray(scenario.world.obstacles[0].points, dtype=float)
    x0, x1 = obstacle[:, 0].min(), obstacle[:, 0].max()
    xs = np.linspace(x0, x1, 41)
    edges = [np.interp(xs, *np.asarray(b.points, dtype=float).T) for b in scenario.world.boundaries]
    left = min(e.min() for e in edges if e.mean() > obstacle[:, 1].max())
    right = max(e.max() for e in edges if e.mean() < obstacle[:, 1].min())
    return float(left - obstacle[:, 1].max()), float(obstacle[:, 1].min() - right)


def obstruction_truth(seed: int) -> ChannelTruth:
    sc, res = _run("obstruction", seed, lambda brain, poses: None)
    split = next((c for c in res.changes if c.kind == "split"), None)
    w1, w2 = (split.factors["W_1"], split.factors["W_2"]) if split is not None else (math.nan, math.nan)
    t1, t2 = true_channels(sc)
    return ChannelTruth(seed, float(w1), float(w2), t1, t2, bool(compute_metrics(res)["mission_completed"]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--skip-obstruction", action="store_true")
    ap.add_argument("--skip-narrowing", action="store_true")
    args = ap.parse_args(argv)
    seeds = range(args.first, args.first + args.seeds)
    t0 = time.perf_counter()
    ok = True
    if not args.skip_narrowing:
        rows = [narrowing_truth(s) for s in seeds]
        confirmed = [r.seed for r in rows if r.obstacle_ticks]
        lo = min(r.lane_min_m for r in rows)
        hi = max(r.lane_max_m for r in rows)
        worst = max(abs(lo - NARROW_WIDTH_M), abs(hi - NARROW_WIDTH_M))
        print(f"narrowing, {len(rows)} seeds: obstacle confirmed in {len(confirmed)} runs {confirmed[:10]}; "
              f"lane in the 12 m section {lo:.2f}..{hi:.2f} m (worst error {worst:.2f} m); "
              f"completed {sum(r.completed for r in rows)}/{len(rows)} ({time.perf_counter() - t0:.0f} s)")
        ok = not confirmed and worst <= 0.5
    if not args.skip_obstruction:
        t0 = time.perf_counter()
        ch = [obstruction_truth(s) for s in seeds]
        e1 = np.array([r.W_1 - r.true_W_1 for r in ch])
        e2 = np.array([r.W_2 - r.true_W_2 for r in ch])
        print(f"obstruction, {len(ch)} seeds: W_1 - truth {e1.min():+.2f}..{e1.max():+.2f} m, W_2 - truth {e2.min():+.2f}..{e2.max():+.2f} m "
              f"(truth {ch[0].true_W_1:.1f} / {ch[0].true_W_2:.1f}); completed {sum(r.completed for r in ch)}/{len(ch)} ({time.perf_counter() - t0:.0f} s)")
        ok = ok and bool(np.all(np.abs(e1) <= 0.5) and np.all(np.abs(e2) <= 0.5))
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
