"""The simulated fleet under the vehicle programs, on a virtual clock.

:class:`LockstepWorld` owns what is true: the vehicles' physics, the world,
the contacts between them, the range scanners, and one ``sim`` driver per
vehicle (:class:`~sim_backend.sim_driver.SimDriver`, the same driver
interface a vehicle program gets from MAVLink or CAN).  Whoever runs the
vehicle programs (``fleetctl.runner``) alternates:

1. :meth:`sense` at a control tick: every driver reads its vehicle's pose
   (seeded noise) and, at the scanner's rate, every scanner scans (its rays
   are cast when its vehicle reads the scan: a follower's never are);
2. the vehicle programs read their drivers, talk, and command them;
3. :meth:`advance` runs the physics over one control period with those
   commands held, checking contacts at every physics step.

One clock and per-purpose seeded generators: the same seed gives the same
run to the last bit.  Nothing here reads a scenario file: the caller passes
the poses, models and specs.
"""

from __future__ import annotations

import functools

import numpy as np

from sim_backend.contacts import ContactMonitor
from sim_backend.range_sensor import RangeSensor
from sim_backend.sim_driver import SimDriver, SimDriverConfig
from sim_backend.vehicle import ActuatorModel, FleetPhysics
from sim_backend.world import World


class LockstepWorld:
    def __init__(
        self,
        initial_poses: np.ndarray,
        actuator: ActuatorModel,
        world: World,
        *,
        width_m: float,
        length_m: float | None,
        physics_dt_s: float,
        driver_config: SimDriverConfig,
        seed: int,
        sensor: RangeSensor | None = None,
        initial_speeds: np.ndarray | None = None,
    ):
        self.physics = FleetPhysics(initial_poses, actuator, v0=initial_speeds)
        n = self.physics.n
        self.world = world
        self.physics_dt_s = physics_dt_s
        self.contacts = ContactMonitor(n, width_m, length_m, world)
        self.drivers = [SimDriver(self.physics, i, driver_config, seed=[seed, 2, i]) for i in range(n)]
        self.sensor = sensor
        self._sensor_rng = np.random.default_rng([seed, 3])
        self._next_scan_s = 0.0

    @property
    def n(self) -> int:
        return self.physics.n

    def sense(self, t: float) -> None:
        """Drivers read their poses at ``t``; scanners scan when their period is up."""
        ph = self.physics
        for d, (x, y, th), v, w in zip(self.drivers, ph.pose.tolist(), ph.v.tolist(), ph.w.tolist()):
            d.tick(t, (x, y, th, v, w))
        if self.sensor is not None and t + 1e-9 >= self._next_scan_s:
            self._next_scan_s = t + self.sensor.spec.period_s
            scans = self.sensor.take(self.physics.pose, self.world, t, self._sensor_rng)
            for i, d in enumerate(self.drivers):
                d.set_scan(functools.partial(scans.scan, i))  # cast if its vehicle reads it

    def advance(self, t: float, duration_s: float) -> None:
        """Physics from ``t`` over ``duration_s`` (whole physics steps), contacts at each step."""
        steps = max(1, int(round(duration_s / self.physics_dt_s)))
        dt = duration_s / steps
        for j in range(steps):
            self.contacts.check(t + j * dt, self.physics.pose)
            self.physics.step(dt)

    def finish(self, t: float) -> None:
        """The contacts of the final pose (the last tick is not followed by physics)."""
        self.contacts.check(t, self.physics.pose)
