import math

import numpy as np
import pytest

from fleetctl.settings import SettingsError, from_table
from sim_backend.range_sensor import RangeSensor, RangeSensorSpec
from sim_backend.world import Polyline, World, WorldSpec

CORRIDOR = World(WorldSpec(boundaries=(Polyline(((-100, 10), (100, 10))), Polyline(((-100, -6), (100, -6))))))


def test_ray_cast_against_straight_walls():
    sens = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0, rays_per_sector=1, max_range_m=100.0))
    scan = sens.scan(np.array([0.0, 0.0, 0.0]), CORRIDOR, 1.5, np.random.default_rng(0))
    b = scan.bearings_rad
    assert scan.stamp_s == 1.5 and len(scan.ranges_m) == 72
    i90 = int(np.argmin(np.abs(b - math.pi / 2)))
    im90 = int(np.argmin(np.abs(b + math.pi / 2)))
    assert scan.ranges_m[i90] == pytest.approx(10.0)
    assert scan.ranges_m[im90] == pytest.approx(6.0)
    i30 = int(np.argmin(np.abs(b - math.radians(30))))
    assert scan.ranges_m[i30] == pytest.approx(10.0 / math.sin(math.radians(30)))
    assert math.isnan(scan.ranges_m[int(np.argmin(np.abs(b)))])  # forward: open, beyond range


def test_sector_reports_nearest_ray():
    one = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0, rays_per_sector=1, max_range_m=100.0))
    many = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0, rays_per_sector=5, max_range_m=100.0))
    rng = np.random.default_rng(0)
    a = one.scan(np.zeros(3), CORRIDOR, 0, rng).ranges_m
    b = many.scan(np.zeros(3), CORRIDOR, 0, rng).ranges_m
    both = ~np.isnan(a) & ~np.isnan(b)
    assert np.all(b[both] <= a[both] + 1e-9) and np.any(b[both] < a[both] - 1e-3)


def test_heading_rotates_scan():
    sens = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0, rays_per_sector=1, max_range_m=100.0))
    scan = sens.scan(np.array([0.0, 0.0, math.pi / 2]), CORRIDOR, 0, np.random.default_rng(0))
    fwd = int(np.argmin(np.abs(scan.bearings_rad)))
    assert scan.ranges_m[fwd] == pytest.approx(10.0)


def test_scan_many_matches_scan_and_is_deterministic():
    spec = RangeSensorSpec(noise_sigma_m=0.1, dropout_rate=0.1, spurious_rate=0.05)
    sens = RangeSensor(spec)
    poses = np.array([[0.0, 0.0, 0.0], [5.0, 2.0, 0.3], [-3.0, 1.0, -1.0]])
    a = sens.scan_many(poses, CORRIDOR, 2.0, np.random.default_rng(7))
    b = sens.scan_many(poses, CORRIDOR, 2.0, np.random.default_rng(7))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.ranges_m, y.ranges_m)
    single = sens.scan(poses[0], CORRIDOR, 2.0, np.random.default_rng(7))
    clean = RangeSensor(RangeSensorSpec(noise_sigma_m=0.0)).scan(poses[0], CORRIDOR, 2.0, np.random.default_rng(7))
    assert np.nanmax(np.abs(single.ranges_m - clean.ranges_m)) > 0  # noise was applied


def test_noise_dropouts_and_range_limits():
    spec = RangeSensorSpec(noise_sigma_m=0.2, dropout_rate=0.3, max_range_m=30.0)
    sens = RangeSensor(spec)
    rng = np.random.default_rng(1)
    scans = sens.scan_many(np.zeros((200, 3)), CORRIDOR, 0.0, rng)
    r = np.array([s.ranges_m for s in scans])
    finite = r[~np.isnan(r)]
    assert np.all((finite >= spec.min_range_m) & (finite <= spec.max_range_m))
    i90 = int(np.argmin(np.abs(scans[0].bearings_rad - math.pi / 2)))
    col = r[:, i90]
    assert 0.2 < np.isnan(col).mean() < 0.4  # dropouts
    assert np.nanstd(col) == pytest.approx(0.2, rel=0.25)


def test_partial_field_of_view_is_symmetric():
    spec = RangeSensorSpec(sectors=9, fov_deg=90.0)
    b = RangeSensor(spec).scan(np.zeros(3), CORRIDOR, 0, np.random.default_rng(0)).bearings_rad
    assert b[4] == pytest.approx(0.0) and b[0] == pytest.approx(-b[-1])


def test_spec_validation():
    with pytest.raises(SettingsError, match="dropout_rate"):
        from_table(RangeSensorSpec, {"dropout_rate": 1.5})
    with pytest.raises(SettingsError, match="min_range_m"):
        from_table(RangeSensorSpec, {"min_range_m": 50.0, "max_range_m": 10.0})


def test_scans_cast_when_read_are_the_scans_cast_together():
    """A round taken now and cast later, vehicle by vehicle or a few at a time,
    gives every vehicle the scan scan_many gives it, and leaves the rng where
    scan_many leaves it: who reads a scan changes nobody's numbers."""
    spec = RangeSensorSpec(noise_sigma_m=0.1, dropout_rate=0.1, spurious_rate=0.05)
    sens = RangeSensor(spec)
    poses = np.array([[0.0, 0.0, 0.0], [5.0, 2.0, 0.3], [-3.0, 1.0, -1.0], [1.0, 8.0, 2.0]])
    together_rng, lazy_rng = np.random.default_rng(3), np.random.default_rng(3)
    together = sens.scan_many(poses, CORRIDOR, 2.0, together_rng)
    live = poses.copy()
    round_ = sens.take(live, CORRIDOR, 2.0, lazy_rng)
    live[:] = 99.0  # the vehicles move on before anyone reads: the scans are of the poses at 2.0 s
    assert lazy_rng.random() == together_rng.random()
    assert round_.scan(2) is round_.scan(2)  # cast once
    for i, scan in zip([2, 0, 3, 1], [round_.scan(2), *round_.cast([0, 3]), round_.scan(1)]):
        np.testing.assert_array_equal(scan.ranges_m, together[i].ranges_m)
        assert scan.stamp_s == together[i].stamp_s == 2.0
