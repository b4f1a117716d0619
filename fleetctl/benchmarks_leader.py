"""Leader-cycle benchmark: estimation over one 72-sector scan + influence factors.

``bench_leader_cycle(args, decide=None)`` times, per cycle, the road estimator
update on a fresh noisy scan of the paper's obstruction geometry and the
factors of eqs. 25-30 and 37-40.  The decision layer plugs in as ``decide``
(called with the estimate and the factors); until it exists only the
estimation figure is reported.  Scans are generated before timing starts, so
the figure is the leader's work only, not the simulator's.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from fleetctl.core import influence as inf
from fleetctl.core.estimation import RoadEstimate, RoadEstimator
from sim_backend.range_sensor import RangeSensor, RangeSensorSpec
from sim_backend.world import Polyline, World, WorldSpec


def _factors(e: RoadEstimate, s: inf.InfluenceSettings, l0: float) -> dict[str, float]:
    a_l = inf.lateral_factor(e.l_l, l0, s.K1)
    a_r = inf.lateral_factor(e.l_r, l0, s.K1)
    b_l = inf.forward_factor(e.k_l, e.l_l, l0, s.K2)
    b_r = inf.forward_factor(e.k_r, e.l_r, l0, s.K2)
    l1 = e.l_1 if e.obstacle_valid else math.nan
    return {
        "w": inf.fleet_yaw_rate(0.0, a_l, a_r, s),
        "v": inf.fleet_speed(2.0, b_l, b_r, s),
        "d": inf.dynamic_spacing(5.0, a_l, a_r, 7.0, s.d_m, s.spacing_rule),
        "alpha_1": inf.obstacle_lateral_factor(l1, 1, s.K3),
        "beta_1": inf.obstacle_forward_factor(e.S_1, e.theta_1, s.K2) if e.obstacle_valid else 0.0,
    }


def bench_leader_cycle(args, decide: Callable[[RoadEstimate, dict], object] | None = None) -> dict:
    quick = bool(getattr(args, "quick", False))
    n = 300 if quick else 3000
    world = World(
        WorldSpec(
            boundaries=(Polyline(((0, 60), (400, 60))), Polyline(((0, 20), (400, 20)))),
            obstacles=(Polyline(((80, 36), (90, 36), (90, 44), (80, 44))),),
        )
    )
    sensor = RangeSensor(RangeSensorSpec(noise_sigma_m=0.05, dropout_rate=0.02, spurious_rate=0.01))
    rng = np.random.default_rng(0)
    xs = np.linspace(30.0, 75.0, n)
    scans = [sensor.scan(np.array([x, 40.0, 0.0]), world, 0.1 * i, rng) for i, x in enumerate(xs)]
    est = RoadEstimator()
    s = inf.InfluenceSettings()
    l0 = inf.influence_distance(inf.abreast_half_width(2, 5.0, 2.0), 5.0)
    t_est, t_cycle = [], []
    for scan in scans:
        t0 = time.perf_counter()
        e = est.update(scan)
        t1 = time.perf_counter()
        f = _factors(e, s, l0)
        if decide is not None:
            decide(e, f)
        t2 = time.perf_counter()
        t_est.append(t1 - t0)
        t_cycle.append(t2 - t0)
    out = {
        "leader_estimation_us_median": float(np.median(t_est) * 1e6),
        "leader_estimation_us_p99": float(np.percentile(t_est, 99) * 1e6),
        "leader_estimation_factors_us_median": float(np.median(t_cycle) * 1e6),
    }
    if decide is not None:
        out["leader_cycle_us_median"] = out.pop("leader_estimation_factors_us_median")
    return out
