"""The `sim` driver: a simulated vehicle behind the same interfaces as the
MAVLink and CAN drivers, for runs that need no wire protocol (in-process SITL,
node tests, `fleetctl launch` later).

It behaves like hardware where that matters to a node:

* it says CONNECTING until it has been ticked once, never OK by default;
* a command watchdog: when commands stop for ``command_timeout_s`` it stops the
  vehicle and reports FAULT until commands resume (the autopilot's guided
  timeout, the ODrive's axis watchdog);
* its pose is stamped and noisy like a localisation source's;
* faults can be injected: drop commands, freeze the pose, raise an error.

It drives one vehicle of a :class:`~sim_backend.vehicle.FleetPhysics`; the
owner of the physics steps it (lockstep or real time) and calls :meth:`tick`
with the current time, so the driver has no clock of its own.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from types import MappingProxyType
from typing import Callable

import numpy as np

from fleetctl.core.interfaces import Health, HealthState, PoseEstimate, RangeScan
from fleetctl.settings import field, from_table
from sim_backend.vehicle import ActuatorModel, FleetPhysics


@dataclass(frozen=True)
class SimDriverConfig:
    command_timeout_s: float = field(0.3, gt=0.0, le=10.0, doc="no command for this long: stop and report FAULT")
    pose_noise_m: float = field(0.0, ge=0.0, le=5.0, doc="std dev of the reported position")
    heading_noise_rad: float = field(0.0, ge=0.0, le=1.0, doc="std dev of the reported heading")
    max_speed_mps: float = field(5.0, gt=0.0, le=50.0, doc="commands beyond this are clipped and counted")
    max_yaw_rate_radps: float = field(2.0, gt=0.0, le=20.0, doc="yaw-rate commands beyond this are clipped and counted")
    start_pose: tuple[float, float, float] = field((0.0, 0.0, 0.0), doc="standalone (from_table): the vehicle's world pose at start")
    physics_dt_s: float = field(0.01, gt=0.0, le=0.1, doc="standalone (from_table): physics step of the vehicle's own simulation")


@dataclass
class SimFaults:
    """Switches a test flips to make the vehicle misbehave."""

    drop_commands: bool = False  # commands are lost on the way (the watchdog will bite)
    freeze_pose: bool = False  # the localisation source stops updating
    hardware_error: str = ""  # non-empty: the vehicle reports this error and will not move


_POSE_NOISE_BLOCK = 64  # ticks of pose noise per rng call


class SimDriver:
    name = "sim"

    def __init__(self, physics: FleetPhysics, index: int, config: SimDriverConfig | None = None, seed: int | list[int] = 0):
        if not 0 <= index < physics.n:
            raise ValueError(f"vehicle index {index} outside the fleet of {physics.n}")
        self.physics = physics
        self.index = index
        self.cfg = config or SimDriverConfig()
        self.faults = SimFaults()
        self.rng = np.random.default_rng(seed)
        self.now: float | None = None
        self.last_command_s: float | None = None
        self.closed = False
        self._pose: PoseEstimate | None = None
        self._scan: RangeScan | Callable[[], RangeScan] | None = None
        self._noise_rows: list[list[float]] = []  # pose noise drawn ahead, next row last
        self._own_clock: Callable[[], float] | None = None  # set by from_table: the driver steps its own physics
        self._sim_t = 0.0
        self.counters = {"commands": 0, "rejected_nonfinite": 0, "clipped": 0, "watchdog_stops": 0, "dropped": 0}

    @classmethod
    def from_table(cls, table: dict, *, source: str = "", clock: Callable[[], float] = time.monotonic) -> "SimDriver":
        """A standalone simulated vehicle (the registry's constructor shape): its own
        one-vehicle physics, stepped to ``clock`` whenever the driver is used, so a
        vehicle program can run on it with no simulator process at all."""
        cfg = from_table(SimDriverConfig, table, source=source)
        driver = cls(FleetPhysics(np.array([cfg.start_pose]), ActuatorModel()), 0, cfg)
        driver._own_clock = clock
        driver._sim_t = clock()
        driver.tick(driver._sim_t)
        return driver

    def _self_step(self) -> None:
        """Standalone only: advance the own physics to the clock (at most a second of
        catch-up), the last step a partial one: the pose stamped ``now`` is the pose at now."""
        if self._own_clock is None:
            return
        now = self._own_clock()
        dt = self.cfg.physics_dt_s
        self._sim_t = max(self._sim_t, now - 1.0)
        while self._sim_t + dt <= now:
            self.physics.step(dt)
            self._sim_t += dt
        if now > self._sim_t:
            self.physics.step(now - self._sim_t)
            self._sim_t = now
        self.tick(now)

    # --------------------------------------------------------------- driver
    def command(self, v: float, w: float, stamp_s: float) -> None:
        if self.closed:
            return
        if self._own_clock is not None:  # standalone: catch the own physics up first
            self._self_step()
        if not (math.isfinite(v) and math.isfinite(w) and math.isfinite(stamp_s)):
            self.counters["rejected_nonfinite"] += 1
            return
        if self.faults.drop_commands:
            self.counters["dropped"] += 1
            return
        self.counters["commands"] += 1
        # clipped with comparisons, not min(max()): every vehicle commands every tick (v and w are finite here)
        v_max, w_max = self.cfg.max_speed_mps, self.cfg.max_yaw_rate_radps
        vc = -v_max if v < -v_max else v_max if v > v_max else v
        wc = -w_max if w < -w_max else w_max if w > w_max else w
        if vc != v or wc != w:
            self.counters["clipped"] += 1
        self.last_command_s = self.now if self.now is not None else stamp_s
        if not self.faults.hardware_error:
            self.physics.command(self.index, vc, wc)

    def stop(self) -> None:
        self.physics.command(self.index, 0.0, 0.0)

    def health(self) -> Health:
        counters = MappingProxyType(self.counters)  # read-only view: health is polled every tick
        if self.closed:
            return Health(HealthState.STOPPED, "closed", counters)
        if self.now is None:
            return Health(HealthState.CONNECTING, "not ticked yet", counters)
        if self.faults.hardware_error:
            return Health(HealthState.FAULT, self.faults.hardware_error, counters)
        if self._watchdog_expired():
            return Health(HealthState.FAULT, f"no command for {self.cfg.command_timeout_s} s: stopped", counters)
        if counters["rejected_nonfinite"] or counters["dropped"]:
            return Health(HealthState.DEGRADED, "rejected or lost commands", counters)
        return Health(HealthState.OK, "", counters)

    def close(self) -> None:
        self.stop()
        self.closed = True

    # --------------------------------------------------------------- sources
    def pose(self) -> PoseEstimate | None:
        if self._own_clock is not None:  # standalone: catch the own physics up first
            self._self_step()
        return self._pose

    def scan(self) -> RangeScan | None:
        if callable(self._scan):  # taken, not cast yet: cast now, once
            self._scan = self._scan()
        return self._scan

    def set_scan(self, scan: RangeScan | Callable[[], RangeScan]) -> None:
        """The simulator hands the vehicle's newest scan over (its range sensor),
        or the means to cast it when the vehicle first reads it."""
        self._scan = scan

    # --------------------------------------------------------------- the owner's side
    def tick(self, now_s: float, truth: tuple[float, float, float, float, float] | None = None) -> None:
        """Called by whoever steps the physics, after each step.  ``truth`` is
        this vehicle's (x, y, theta, v, w) as the physics has them now, for an
        owner that reads a whole fleet's at once (one conversion, not one per vehicle)."""
        self.now = now_s
        if self.last_command_s is None:
            self.last_command_s = now_s  # the watchdog starts with the first tick
        expired = now_s - self.last_command_s > self.cfg.command_timeout_s  # _watchdog_expired(), both stamps known here
        faults = self.faults
        if expired or faults.hardware_error:
            if expired and (self.physics.v_cmd[self.index] != 0.0 or self.physics.w_cmd[self.index] != 0.0):
                self.counters["watchdog_stops"] += 1
            self.stop()
        if not faults.freeze_pose:
            i, cfg, ph = self.index, self.cfg, self.physics
            x, y, th, v, w = truth if truth is not None else (*ph.pose[i].tolist(), float(ph.v[i]), float(ph.w[i]))
            if cfg.pose_noise_m > 0.0 or cfg.heading_noise_rad > 0.0:
                nx, ny, nth = self._pose_noise()
                x, y = x + nx * cfg.pose_noise_m, y + ny * cfg.pose_noise_m
                th = (th + nth * cfg.heading_noise_rad + math.pi) % math.tau - math.pi
            # what PoseEstimate(...) does (a named tuple's __new__ is tuple.__new__), without its Python frame: every vehicle, every tick
            self._pose = tuple.__new__(PoseEstimate, (now_s, x, y, th, v, w))

    def _pose_noise(self) -> list[float]:
        """The next three standard normal draws of the pose noise.  Drawn a block
        of ticks at a time (one rng call per vehicle per tick was most of a
        100-vehicle fleet's sensing): the generator's draws are sequential, so row
        k of a block is exactly the k-th three-draw call it replaces."""
        if not self._noise_rows:
            self._noise_rows = self.rng.normal(0.0, 1.0, (_POSE_NOISE_BLOCK, 3)).tolist()[::-1]  # pop() takes the first row
        return self._noise_rows.pop()

    def _watchdog_expired(self) -> bool:
        return self.now is not None and self.last_command_s is not None and self.now - self.last_command_s > self.cfg.command_timeout_s
