import dataclasses
import math

import numpy as np
import pytest
from scipy import stats

from fleetctl.core.decision_settings import PAPER_GEOMETRY, DecisionSettings, resolve_lengths
from fleetctl.core.estimation import EstimatorSettings, RoadEstimator
from fleetctl.core.interfaces import RangeScan
from sim_backend.range_sensor import RangeSensor, RangeSensorSpec
from sim_backend.world import Polyline, World, WorldSpec

ROAD = World(WorldSpec(boundaries=(Polyline(((-200, 12), (400, 12))), Polyline(((-200, -8), (400, -8))))))
OBSTACLE = World(
    WorldSpec(
        boundaries=(Polyline(((-200, 20), (400, 20))), Polyline(((-200, -20), (400, -20)))),
        obstacles=(Polyline(((30, -4), (35, -4), (35, 4), (30, 4))),),
    )
)


def paper_settings(**kw) -> EstimatorSettings:
    """The estimator's settings with its lengths derived for the paper's fleet, ``kw`` replaced."""
    return dataclasses.replace(resolve_lengths(DecisionSettings(), PAPER_GEOMETRY).estimator, **kw)


def sector_truth(world, pose, bearing_deg):
    """Noise-free reading of the sector nearest ``bearing_deg`` (the sector's nearest ray)."""
    s = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0)).scan(pose, world, 0, np.random.default_rng(0))
    return float(s.ranges_m[int(np.argmin(np.abs(s.bearings_rad - math.radians(bearing_deg))))])


def run(world, sensor_spec, poses, est=None, dt=0.1, seed=0, **kw):
    est = est or RoadEstimator(paper_settings(range_sigma_m=max(sensor_spec.noise_sigma_m, 1e-3), **kw))
    sens = RangeSensor(sensor_spec)
    rng = np.random.default_rng(seed)
    out = []
    for i, p in enumerate(poses):
        out.append(est.update(sens.scan(p, world, i * dt, rng)))
    return est, out


def test_boundary_distances_and_projections():
    est, out = run(ROAD, RangeSensorSpec(noise_sigma_m=0.02), [np.zeros(3)] * 20)
    e = out[-1]
    assert e.left_valid and e.right_valid and not e.left_open
    S_l, S_r = sector_truth(ROAD, np.zeros(3), 30), sector_truth(ROAD, np.zeros(3), -30)
    assert e.S_l == pytest.approx(S_l, abs=0.05) and e.S_r == pytest.approx(S_r, abs=0.05)
    # the sector reports its nearest ray, so l = S sin(theta) errs on the safe side by < 6 %
    assert 0.94 * 12.0 <= e.l_l <= 12.0 and 0.94 * 8.0 <= e.l_r <= 8.0
    assert e.k_l == pytest.approx(e.S_l * math.cos(math.radians(30)))
    assert not e.obstacle_valid


def test_nis_consistent_with_known_noise():
    # static vehicle, noise only: the average NIS must lie in the chi-square band of its dimension
    sigma = 0.1
    # the filter's process model matches the truth (nothing moves): q tiny
    est, out = run(ROAD, RangeSensorSpec(noise_sigma_m=sigma), [np.zeros(3)] * 400, seed=3, q_range_acc=1e-8)
    used = [e for e in out[5:] if e.nis_dim > 0]
    total = sum(e.nis for e in used)
    dof = sum(e.nis_dim for e in used)
    lo, hi = stats.chi2.ppf([0.005, 0.995], dof)
    assert lo <= total <= hi, (total / dof)


def test_moving_vehicle_tracks_range_rate():
    # along a narrowing wall the range shrinks steadily: the constant-rate model follows it
    world = World(WorldSpec(boundaries=(Polyline(((0, 20), (200, 5))),)))
    poses = [np.array([x, 0.0, 0.0]) for x in np.arange(0.0, 40.0, 0.2)]
    est, out = run(world, RangeSensorSpec(noise_sigma_m=0.05), poses)
    truth = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0)).scan(poses[-1], world, 0, np.random.default_rng(0))
    i = int(np.argmin(np.abs(truth.bearings_rad - math.radians(30))))
    assert out[-1].S_l == pytest.approx(truth.ranges_m[i], abs=0.3)


def test_obstacle_ends():
    poses = [np.array([x, 0.0, 0.0]) for x in np.arange(0.0, 10.0, 0.5)]
    est, out = run(OBSTACLE, RangeSensorSpec(noise_sigma_m=0.02), poses)
    e = out[-1]
    assert e.obstacle_valid
    assert e.theta_1 > 0 > e.theta_2
    assert e.l_1 == pytest.approx(4.0, abs=1.5) and e.l_2 == pytest.approx(-4.0, abs=1.5)
    assert e.S_1 * math.cos(e.theta_1) == pytest.approx(30.0 - 9.5, abs=1.0)


def test_no_obstacle_on_a_plain_narrowing():
    world = World(WorldSpec(boundaries=(Polyline(((0, 40), (50, 40), (80, 6), (300, 6))), Polyline(((0, -40), (50, -40), (80, -6), (300, -6))))))
    poses = [np.array([x, 0.0, 0.0]) for x in np.arange(0.0, 90.0, 1.0)]
    est, out = run(world, RangeSensorSpec(noise_sigma_m=0.05, dropout_rate=0.02, spurious_rate=0.01), poses)
    assert sum(e.obstacle_valid for e in out) <= 2
    assert 0.94 * 6.0 <= out[-1].l_l <= 6.05


def scan(ranges, t, max_range=60.0):
    r = np.asarray(ranges, dtype=float)
    return RangeScan(t, -math.pi, 2 * math.pi / len(r), r, 0.2, max_range)


def test_rejects_nan_inf_and_out_of_range_with_counters():
    clean = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0)).scan(np.zeros(3), ROAD, 0, np.random.default_rng(0))
    est = RoadEstimator(paper_settings())
    est.update(scan(clean.ranges_m, 0.0))
    bad = clean.ranges_m.copy()
    il = int(np.argmin(np.abs(clean.bearings_rad - math.radians(30))))
    bad[il] = np.inf
    bad[il + 1] = -3.0
    bad[il + 2] = 1e6
    e = est.update(scan(bad, 0.1))
    c = e.counters
    assert c["rejected_nonfinite"] == 1 and c["rejected_out_of_range"] == 2
    assert c["no_return"] > 0
    assert math.isfinite(e.S_l) and e.S_l == pytest.approx(sector_truth(ROAD, np.zeros(3), 30), abs=0.1)  # coasted, not corrupted
    e = est.update(RangeScan(math.nan, -math.pi, 0.1, clean.ranges_m, 0.2, 60.0))
    assert e.counters["rejected_scans"] == 1
    e = est.update(scan(clean.ranges_m, 0.05))  # stamp going backwards
    assert e.counters["rejected_scans"] == 2


def test_spurious_reading_gated_out():
    clean = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0)).scan(np.zeros(3), ROAD, 0, np.random.default_rng(0))
    est = RoadEstimator(paper_settings())
    for k in range(10):
        est.update(scan(clean.ranges_m, 0.1 * k))
    spur = clean.ranges_m.copy()
    spur[int(np.argmin(np.abs(clean.bearings_rad - math.radians(30))))] = 3.0
    e = est.update(scan(spur, 1.0))
    assert e.counters["gated_out"] >= 1
    assert e.S_l == pytest.approx(sector_truth(ROAD, np.zeros(3), 30), abs=0.1)


def test_long_dropout_keeps_covariance_spd_and_invalidates():
    clean = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0)).scan(np.zeros(3), ROAD, 0, np.random.default_rng(0))
    est = RoadEstimator(paper_settings(max_coast_s=1.0))
    for k in range(5):
        est.update(scan(clean.ranges_m, 0.1 * k))
    blind = np.full(72, np.nan)
    for k in range(5, 3000):
        e = est.update(scan(blind, 0.1 * k))
    P = est.kf.P
    assert np.all(np.isfinite(P)) and np.allclose(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0.0
    assert P.diagonal().max() <= est.s.var_cap * (1 + 1e-9)
    assert not e.left_valid and not e.right_valid and not e.left_open  # blind is not open
    assert e.counters["blind_scans"] > 0
    e = est.update(scan(clean.ranges_m, 400.0))  # comes back: re-seeded from the reading
    assert e.left_valid and e.S_l == pytest.approx(sector_truth(ROAD, np.zeros(3), 30), abs=0.1)


def test_open_side_reported_as_infinite():
    world = World(WorldSpec(boundaries=(Polyline(((-200, -8), (400, -8))),)))
    est, out = run(world, RangeSensorSpec(noise_sigma_m=0.02), [np.zeros(3)] * 5)
    e = out[-1]
    assert e.left_open and e.left_valid and math.isinf(e.l_l)
    assert not e.right_open and 0.94 * 8.0 <= e.l_r <= 8.05


def test_estimates_are_what_their_dataclass_init_makes():
    """The estimator builds its RoadEstimate without the per-field __init__: the
    result is the same object field for field, and replace() still works."""
    import dataclasses

    from fleetctl.core.estimation import RoadEstimate, _new_estimate

    _, out = run(OBSTACLE, RangeSensorSpec(noise_sigma_m=0.05), [np.array([10.0 + 0.5 * i, 0.0, 0.0]) for i in range(30)])
    for est in out:
        fields = {f.name: getattr(est, f.name) for f in dataclasses.fields(RoadEstimate)}
        assert repr(est) == repr(RoadEstimate(**fields)) and type(est) is RoadEstimate
        assert dataclasses.replace(est, nis=1.5).nis == 1.5
    assert any(e.obstacle_valid for e in out)
    with pytest.raises(TypeError):
        _new_estimate({"stamp_s": 0.0})
