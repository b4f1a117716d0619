"""A lockstep run into a recording: what ``fleetctl sim`` writes to DIR/run.mcap.

:func:`fleetctl.runner.simulate` calls :meth:`SimRecorder.start` once the
fleet is built, :meth:`SimRecorder.tick` after each recorded tick and
:meth:`SimRecorder.finish` with the result.  Besides what the bus tap sees
and the Foxglove scene (the world, the true footprints), it writes what
``fleetctl replay`` needs to rebuild the run's
:class:`~fleetctl.runner.SimResult` exactly: the scenario file's text and the
seed (/sim/start), the true poses and speeds per tick (/sim/truth), the plan
per tick (/decision) and the contacts and events (/sim/end).
"""

from __future__ import annotations

import time
from importlib import resources
from pathlib import Path

import numpy as np

from fleetctl.recording import scene
from fleetctl.recording.channels import EVENTS, FOOTPRINTS, SIM_END, SIM_START, SIM_TRUTH, WORLD
from fleetctl.recording.decision import write_decision
from fleetctl.recording.mcap_file import McapFile
from fleetctl.recording.recorder import Recorder
from fleetctl.recording.tap import BusTap, OwnScans
from fleetctl.transport.keys import FleetKeys

WORLD_REPEAT_S = 2.0  # the world again every so often, for a Foxglove client that joins late
CONTACT_FIELDS = ("collisions", "vehicle_events", "world_events", "min_vehicle_distance", "min_clearance")


def scenario_text(scenario) -> str:
    """The TOML the scenario was parsed from (a built-in's resource or the file); "" for one
    built in code (such a recording replays no metrics: replay says so)."""
    source = scenario.source
    if source.startswith("built-in:"):
        from fleetctl.scenario import BUILTIN_PACKAGE

        return (resources.files(BUILTIN_PACKAGE) / f"{source.removeprefix('built-in:')}.toml").read_text()
    return Path(source).read_text() if source and Path(source).is_file() else ""


class SimRecorder:
    def __init__(self, recorder: Recorder, *, baseline: str | None = None, pacer=None, fleet: str = "sim"):
        self.recorder, self.baseline, self.pacer, self.keys = recorder, baseline, pacer, FleetKeys(fleet)
        self._tap: BusTap | None = None
        self._clock = None
        self._next_world_s = 0.0
        self._scenario = None
        self._scans = OwnScans(recorder)
        self._tick_s = 0.0

    @classmethod
    def to_file(cls, path: Path, *, baseline: str | None = None, live=None, pacer=None) -> "SimRecorder":
        sinks = ([McapFile(path)] if path is not None else []) + ([live] if live is not None else [])
        return cls(Recorder(sinks), baseline=baseline, pacer=pacer)

    def start(self, scenario, seed: int, world, bus, clock) -> None:
        sc = self._scenario = scenario
        self._clock = clock
        self.recorder.json(SIM_START, "fleetctl.SimStart", {
            "scenario": sc.name, "source": sc.source, "source_dir": sc.source_dir, "scenario_toml": scenario_text(sc),
            "vehicles": sc.vehicle_count if "@" in sc.name else None, "seed": seed, "baseline": self.baseline,
            "control_period_s": sc.sim.control_period_s, "fleet_size": world.n,
        }, 0.0)
        self._tap = BusTap(self.recorder, bus, self.keys, clock, self._scans)

    @property
    def busy_s(self) -> float:
        """Wall time spent recording and pacing so far."""
        return self._tick_s + (self._tap.busy_s if self._tap is not None else 0.0)

    def tick(self, k: int, t: float, world, plan, lost) -> None:
        t0 = time.perf_counter()
        try:
            self._tick(k, t, world, plan, lost)
        finally:
            self._tick_s += time.perf_counter() - t0

    def _tick(self, k: int, t: float, world, plan, lost) -> None:
        rec, sc = self.recorder, self._scenario
        ph = world.physics
        rec.json(SIM_TRUTH, "fleetctl.SimTruth", {"tick": k, "t": t, "pose": ph.pose, "v": ph.v, "w": ph.w,
                                                   "lost": [int(i) for i in np.flatnonzero(lost)]}, t)
        write_decision(rec, plan, t, 0, tick=k)
        for ch in plan.changes:
            rec.json(EVENTS, "fleetctl.Event", {"t": ch.t, "kind": f"formation_{ch.kind}", "vehicle": None,
                                                 "detail": f"{ch.formation}: {ch.reason}"}, t)
        if t >= self._next_world_s:
            rec.foxglove(WORLD, scene.world_scene(sc.world, t), t)
            self._next_world_s = t + WORLD_REPEAT_S
        veh = sc.vehicle
        length = veh.length_m if veh.length_m is not None else veh.width_m
        rec.foxglove(FOOTPRINTS, scene.footprints(ph.pose, plan.leader_of < 0, length, veh.width_m, t), t)
        if sc.sensor is not None:
            for i in np.flatnonzero(plan.leader_of < 0):  # the scans the brain steers by: the (sub-)leaders'
                self._scans.record(int(i), world.drivers[i], t)
        if self.pacer is not None:
            rec.flush()
            self.pacer.wait_for(t)

    def finish(self, result) -> None:
        if self._tap is not None:
            self._tap.close()
        c = result.contacts
        t_end = float(result.t[-1]) if len(result.t) else 0.0
        for ev in c.events:
            self.recorder.json(EVENTS, "fleetctl.Event", {"t": ev.get("t", t_end), "kind": f"contact_{ev.get('kind', '')}",
                                                          "vehicle": None, "detail": str(ev.get("detail", ""))}, t_end)
        for ev in result.events:
            if ev not in c.events:  # watchdog, leader loss and fault events of the vehicle programs
                self.recorder.json(EVENTS, "fleetctl.Event", {"t": ev["t"], "kind": ev["kind"], "vehicle": ev.get("vehicle"),
                                                              "detail": str(ev.get("detail", ""))}, t_end)
        self.recorder.json(SIM_END, "fleetctl.SimEnd", {
            "ticks": len(result.t), "wall_time_s": result.wall_time_s, "stale_commands": result.stale_commands,
            "contacts": {name: getattr(c, name) for name in CONTACT_FIELDS}, "contact_events": c.events,
            "events": [ev for ev in result.events if ev not in c.events],
        }, t_end)
        self.recorder.close()
