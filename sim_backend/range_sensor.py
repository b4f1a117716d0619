"""Simulated planar range scanner, sector by sector like MAVLink OBSTACLE_DISTANCE.

One scan is ``sectors`` distances over a field of view, each the *nearest*
return inside its sector (a real sector sensor reports the closest thing it
sees in the sector, not the range at the sector centre), so every sector is
ray-cast with ``rays_per_sector`` rays spread evenly across it and the minimum
is kept.  Then, per sector and in this order (so a scan is a deterministic
function of the pose, the world, and the state of the rng):

1. Gaussian range noise of ``noise_sigma_m``;
2. dropout: with probability ``dropout_rate`` the sector returns nothing (NaN);
3. spurious return: with probability ``spurious_rate`` the sector reports a
   uniform random distance in [min_range, max_range] (dust, a bird, multipath);
4. anything outside [min_range, max_range] becomes NaN ("no return"), as the
   interface :class:`~fleetctl.core.interfaces.RangeScan` requires.

Sector layout: with a full circle (``fov_deg == 360``) sector 0 is centred
straight behind (-180 deg) so that one sector is centred exactly forward and
the sectors at +/-theta exist for theta a multiple of the increment; with a
narrower field of view the sectors are symmetric about forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleetctl.core.interfaces import RangeScan
from fleetctl.settings import field
from sim_backend.world import World


@dataclass(frozen=True)
class RangeSensorSpec:
    sectors: int = field(72, ge=1, le=2048, doc="number of sectors (MAVLink OBSTACLE_DISTANCE has 72)")
    fov_deg: float = field(360.0, gt=0.0, le=360.0, doc="field of view, degrees, centred on forward")
    rays_per_sector: int = field(3, ge=1, le=64, doc="rays cast per sector; the sector reports the nearest")
    max_range_m: float = field(60.0, gt=0.0, doc="farthest distance reported")
    min_range_m: float = field(0.2, ge=0.0, doc="nearest distance reported")
    noise_sigma_m: float = field(0.05, ge=0.0, doc="standard deviation of range noise")
    dropout_rate: float = field(0.0, ge=0.0, le=1.0, doc="probability a sector returns nothing")
    spurious_rate: float = field(0.0, ge=0.0, le=1.0, doc="probability a sector returns a random distance")
    rate_hz: float = field(10.0, gt=0.0, doc="scans per second")

    def __post_init__(self):
        if self.min_range_m >= self.max_range_m:
            raise ValueError(f"min_range_m ({self.min_range_m}) must be < max_range_m ({self.max_range_m})")

    @property
    def increment_rad(self) -> float:
        return math.radians(self.fov_deg) / self.sectors

    @property
    def first_bearing_rad(self) -> float:
        if self.fov_deg >= 360.0:
            return -math.pi
        return -math.radians(self.fov_deg) / 2.0 + self.increment_rad / 2.0

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


class RangeSensor:
    def __init__(self, spec: RangeSensorSpec):
        self.spec = spec
        inc = spec.increment_rad
        centres = spec.first_bearing_rad + inc * np.arange(spec.sectors)
        m = spec.rays_per_sector
        offsets = inc * ((np.arange(m) + 0.5) / m - 0.5)
        # body-frame bearing of every ray, [sectors, rays]
        self._ray_bearings = centres[:, None] + offsets[None, :]

    def scan(self, pose: np.ndarray, world: World, t: float, rng: np.random.Generator) -> RangeScan:
        """One scan from a vehicle at ``pose`` (x, y, theta); same rng use as ``scan_many`` of one pose."""
        return self.scan_many(np.asarray(pose, dtype=float).reshape(1, 3), world, t, rng)[0]

    def scan_many(self, poses: np.ndarray, world: World, t: float, rng: np.random.Generator) -> list[RangeScan]:
        """Scans of ``poses[n, 3]`` at once (one vectorised ray cast over all vehicles)."""
        scans = self.take(poses, world, t, rng)
        return scans.cast(range(scans.n))

    def take(self, poses: np.ndarray, world: World, t: float, rng: np.random.Generator) -> "ScanRound":
        """The scans of ``poses[n, 3]`` at ``t``, cast when they are read
        (:meth:`ScanRound.cast`): the rng is used now, for every scanner, as
        :meth:`scan_many` uses it, so a scan is the same whoever reads which."""
        spec = self.spec
        p = np.array(poses, dtype=float).reshape(-1, 3)  # a copy: the poses at t, whenever the rays are cast
        n, k = len(p), spec.sectors
        noise = spec.noise_sigma_m * rng.standard_normal((n, k))
        dropped = rng.random((n, k)) < spec.dropout_rate
        spurious = rng.random((n, k)) < spec.spurious_rate
        junk = rng.uniform(spec.min_range_m, spec.max_range_m, (n, k))
        return ScanRound(self, p, world, float(t), noise, dropped, spurious, junk)

    def _ranges(self, poses: np.ndarray, world: World, noise: np.ndarray, dropped: np.ndarray, spurious: np.ndarray,
                junk: np.ndarray) -> np.ndarray:
        """Sector ranges ``[n, sectors]`` seen from ``poses[n, 3]`` with these draws (row by row the same
        numbers whatever rows are cast together: every step is elementwise, or a minimum over one row's rays)."""
        spec = self.spec
        n, k = len(poses), spec.sectors
        angles = poses[:, 2, None, None] + self._ray_bearings[None]  # n k m
        hits = world.raycast(poses[:, :2], angles.reshape(n, -1), spec.max_range_m + 4.0 * spec.noise_sigma_m)
        hits = hits.reshape(n, k, spec.rays_per_sector)
        # nearest return per sector; all-NaN sectors stay NaN without a warning
        true = np.where(np.isnan(hits), np.inf, hits).min(axis=-1)
        true[np.isinf(true)] = np.nan
        out = np.where(dropped, np.nan, true + noise)
        out = np.where(spurious, junk, out)
        with np.errstate(invalid="ignore"):
            out[(out < spec.min_range_m) | (out > spec.max_range_m)] = np.nan
        return out


class ScanRound:
    """One scan per vehicle, all taken at one instant (:meth:`RangeSensor.take`), each
    ray-cast only when read: in a fleet most vehicles' scans are never read (a
    follower steers by its leader), and casting them was most of the scanner's cost."""

    def __init__(self, sensor: RangeSensor, poses: np.ndarray, world: World, t: float, noise: np.ndarray, dropped: np.ndarray,
                 spurious: np.ndarray, junk: np.ndarray):
        self.sensor, self.poses, self.world, self.t = sensor, poses, world, t
        self._draws = (noise, dropped, spurious, junk)
        self._cast: dict[int, RangeScan] = {}

    @property
    def n(self) -> int:
        return len(self.poses)

    def scan(self, i: int) -> RangeScan:
        """Vehicle ``i``'s scan (cast on the first read)."""
        scan = self._cast.get(i)
        return scan if scan is not None else self.cast([i])[0]

    def cast(self, vehicles) -> list[RangeScan]:
        """The scans of ``vehicles``, those not yet cast in one vectorised ray cast."""
        vehicles = list(vehicles)
        todo = [i for i in vehicles if i not in self._cast]
        if todo:
            rows = np.array(todo)
            ranges = self.sensor._ranges(self.poses[rows], self.world, *(d[rows] for d in self._draws))
            spec = self.sensor.spec
            for i, r in zip(todo, ranges):
                self._cast[i] = RangeScan(stamp_s=self.t, first_bearing_rad=spec.first_bearing_rad, increment_rad=spec.increment_rad,
                                          ranges_m=r.copy(), min_range_m=spec.min_range_m, max_range_m=spec.max_range_m)
        return [self._cast[i] for i in vehicles]
