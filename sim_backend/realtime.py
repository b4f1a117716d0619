"""Run the fleet physics in real time with emulated hardware attached.

The runner knows nothing of MAVLink or CAN: each vehicle has a list of
"hardware" objects (an emulated autopilot, and later an ODrive CAN emulator)
with ``step(now)`` and ``close()``.  Every physics tick the runner calls every
hardware object's ``step`` (they read their wire and write commanded speeds
into the physics, and publish telemetry), then advances the physics by ``dt``.

It depends only on :class:`RealtimeSpec` (vehicle count, initial poses,
actuator model, physics step), so building one from a scenario is a few lines
(:func:`spec_from_scenario`).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from sim_backend.vehicle import ActuatorModel, FleetPhysics

MAX_CATCH_UP_STEPS = 10  # after a stall, skip ahead instead of racing to catch up


class Hardware(Protocol):
    def step(self, now: float) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class RealtimeSpec:
    vehicle_count: int
    initial_poses: np.ndarray  # (n, 3) x, y, theta; vehicle 0 is the leader
    actuator: ActuatorModel
    physics_dt_s: float

    def __post_init__(self):
        poses = np.asarray(self.initial_poses, dtype=float)
        if poses.shape != (self.vehicle_count, 3):
            raise ValueError(f"initial_poses has shape {poses.shape}, expected ({self.vehicle_count}, 3)")
        if not 0.0 < self.physics_dt_s <= 0.1:
            raise ValueError("physics_dt_s must be in (0, 0.1]")


def spec_from_scenario(scenario) -> RealtimeSpec:
    """The runner's view of a :class:`fleetctl.scenario.Scenario`."""
    return RealtimeSpec(
        vehicle_count=scenario.vehicle_count,
        initial_poses=scenario.initial_poses(),
        actuator=scenario.vehicle.actuator,
        physics_dt_s=scenario.sim.physics_dt_s,
    )


class RealtimeRunner:
    def __init__(self, spec: RealtimeSpec, *, clock: Callable[[], float] = time.monotonic):
        self.spec = spec
        self.physics = FleetPhysics(spec.initial_poses, spec.actuator)
        self.hardware: list[list[Hardware]] = [[] for _ in range(spec.vehicle_count)]
        self._clock = clock
        self.ticks = 0
        self.skipped_steps = 0
        self.hardware_errors = 0

    def attach(self, index: int, hw: Hardware) -> None:
        """Attach an emulator to vehicle ``index`` (CAN emulators plug in here too)."""
        self.hardware[index].append(hw)

    def tick(self, now: float) -> None:
        for hws in self.hardware:
            for hw in hws:
                try:
                    hw.step(now)
                except Exception:  # one broken emulator must not stop the other vehicles
                    self.hardware_errors += 1
        self.physics.step(self.spec.physics_dt_s)
        self.ticks += 1

    def run(self, stop: threading.Event, duration_s: float | None = None) -> None:
        """Tick at ``physics_dt_s`` of wall time until ``stop`` is set or ``duration_s`` passes."""
        dt = self.spec.physics_dt_s
        start = self._clock()
        next_t = start
        while not stop.is_set():
            now = self._clock()
            if duration_s is not None and now - start >= duration_s:
                break
            if now < next_t:
                stop.wait(next_t - now)
                continue
            behind = int((now - next_t) / dt)
            if behind > MAX_CATCH_UP_STEPS:
                self.skipped_steps += behind
                next_t += behind * dt
            self.tick(now)
            next_t += dt

    def start_thread(self, duration_s: float | None = None) -> tuple[threading.Thread, threading.Event]:
        stop = threading.Event()
        t = threading.Thread(target=self.run, args=(stop, duration_s), name="realtime-runner", daemon=True)
        t.start()
        return t, stop

    def close(self) -> None:
        for hws in self.hardware:
            for hw in hws:
                try:
                    hw.close()
                except Exception:
                    self.hardware_errors += 1


class FleetScanner:
    """Every vehicle's range scanner, for the emulated hardware that reports it.

    Attached to the runner like hardware (before the autopilots, so a tick's
    scans are fresh when they report): every ``spec.period_s`` it scans all
    vehicles at once from the true poses; :meth:`scan_of` hands out the
    newest scan of one vehicle, so an autopilot serving both OBSTACLE_DISTANCE
    and DISTANCE_SENSOR reports one scan, and a promoted sub-fleet leader
    (any vehicle) has its own.
    """

    def __init__(self, physics: FleetPhysics, sensor, world, rng: np.random.Generator):
        self.physics, self.sensor, self.world, self.rng = physics, sensor, world, rng
        self.scans: list = [None] * physics.n
        self._next_s = -np.inf

    def step(self, now: float) -> None:
        if now < self._next_s:
            return
        self._next_s = now + self.sensor.spec.period_s
        self.scans = self.sensor.scan_many(self.physics.pose, self.world, now, self.rng)

    def scan_of(self, index: int):
        return self.scans[index]

    def provider(self, index: int) -> Callable[[], object]:
        return lambda: self.scans[index]

    def close(self) -> None:
        pass


class TruthLog:
    """Ground truth for whoever judges the run: one JSON line per physics tick,
    ``{"t": now, "pose": [[x, y, theta], ...], "v": [...], "w": [...]}`` with
    ``now`` on the runner's clock (``time.monotonic``: the clock every process
    on this machine shares).  Attached like hardware, it reads the physics
    before the tick advances it, so a line is the state at ``t``.  Flushed
    every ``flush_period_s`` so a reader can follow the run while it goes."""

    def __init__(self, physics: FleetPhysics, path, flush_period_s: float = 0.2):
        self.physics = physics
        self.file = open(path, "w", encoding="utf-8")
        self.flush_period_s = flush_period_s
        self._next_flush = -np.inf
        self.lines = 0

    def step(self, now: float) -> None:
        ph = self.physics
        pose = np.round(ph.pose, 5).tolist()
        line = {"t": round(now, 6), "pose": pose, "v": np.round(ph.v, 4).tolist(), "w": np.round(ph.w, 4).tolist()}
        self.file.write(json.dumps(line) + "\n")
        self.lines += 1
        if now >= self._next_flush:
            self.file.flush()
            self._next_flush = now + self.flush_period_s

    def close(self) -> None:
        if not self.file.closed:
            self.file.close()
