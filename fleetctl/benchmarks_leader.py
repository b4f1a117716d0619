"""Leader-cycle benchmarks: the decision layer's per-scan work on a 72-sector scan.

``bench_leader_cycle(args)`` reports

* ``leader_cycle_us_median`` / ``_p99``: one full leader cycle, i.e. one call of
  ``DecisionBrain.plan(t, poses, speeds, {0: scan})`` for the built-in
  ``narrowing`` scenario's brain (built as ``fleetctl sim`` builds it): the
  leader's perception (road estimator, free corridor, lane filter), the
  formation decision and the steering of that tick.  The scans are the
  scenario's own sensor on the scenario's world, along the leader's path
  (y = 40 from x = 20 to x = 150 at the cruise speed and the sensor's rate:
  the wide road, the taper and the narrow part), with the followers on their
  current slots;
* ``leader_estimation_us_median`` / ``_p99``: the road estimator update alone
  on a noisy scan of the paper's obstruction geometry.

Scans are generated before timing starts, so the figures are the leader's
work only, not the simulator's.  Medians are taken after a warm-up.
"""

from __future__ import annotations

import time

import numpy as np

from fleetctl.core.decision_settings import PAPER_GEOMETRY, DecisionSettings, resolve_lengths
from fleetctl.core.estimation import RoadEstimator
from fleetctl.core.geometry import slot_pose_world
from sim_backend.range_sensor import RangeSensor, RangeSensorSpec
from sim_backend.world import Polyline, World, WorldSpec

CYCLE_SCENARIO = "narrowing"
CYCLE_X = (20.0, 150.0)  # leader's path along y = 40 in that scenario's world
CYCLE_WARMUP = 50


def bench_leader_cycle(args) -> dict:
    quick = bool(getattr(args, "quick", False))
    out = _bench_estimation(300 if quick else 3000)
    out.update(_bench_cycle(1 if quick else 3))
    return out


def _bench_cycle(passes: int) -> dict:
    from fleetctl.brains import build_brain
    from fleetctl.scenario import load_scenario

    sc = load_scenario(CYCLE_SCENARIO)
    sensor = RangeSensor(sc.sensor)
    world = World(sc.world)
    period = sc.sensor.period_s
    v = sc.decision.cruise_speed_mps
    ticks = int(round((CYCLE_X[1] - CYCLE_X[0]) / (v * period))) + 1
    xs = np.linspace(CYCLE_X[0], CYCLE_X[1], ticks)
    y0 = sc.fleet.leader_start[1]
    times = []
    for k in range(passes):
        rng = np.random.default_rng(sc.seed + k)
        leaders = np.column_stack([xs, np.full(ticks, y0), np.zeros(ticks)])
        leaders[:, :2] += sc.sim.pose_noise_m * rng.standard_normal((ticks, 2))
        leaders[:, 2] += sc.sim.heading_noise_rad * rng.standard_normal(ticks)
        scans = [sensor.scan(p, world, i * period, rng) for i, p in enumerate(leaders)]
        brain = build_brain(sc)
        n = sc.vehicle_count
        slots = np.vstack([np.zeros((1, 2)), sc.fleet.slots()])
        speeds = np.tile([v, 0.0], (n, 1))
        d = sc.vehicle.guide_offset_m
        for i, (lead, scan) in enumerate(zip(leaders, scans)):
            poses = np.vstack([lead[None], slot_pose_world(slots[1:], lead, d).reshape(-1, 3)])
            t0 = time.perf_counter()
            plan = brain.plan(i * period, poses, speeds, {0: scan})
            t1 = time.perf_counter()
            slots = plan.slots  # followers keep their (moving) slots exactly
            if i >= CYCLE_WARMUP:
                times.append(t1 - t0)
    return {
        "leader_cycle_us_median": float(np.median(times) * 1e6),
        "leader_cycle_us_p99": float(np.percentile(times, 99) * 1e6),
    }


def _bench_estimation(n: int) -> dict:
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
    est = RoadEstimator(resolve_lengths(DecisionSettings(), PAPER_GEOMETRY).estimator)
    times = []
    for scan in scans:
        t0 = time.perf_counter()
        est.update(scan)
        times.append(time.perf_counter() - t0)
    return {
        "leader_estimation_us_median": float(np.median(times) * 1e6),
        "leader_estimation_us_p99": float(np.percentile(times, 99) * 1e6),
    }
