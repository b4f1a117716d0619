"""A vehicle process's recording: its bus, its plan, its driver's health.

``fleetctl vehicle`` opens one with :meth:`VehicleRecorder.open` once the
node is started and ticks it after every control tick (:meth:`wrap`).  The
bus tap records every payload of the fleet this vehicle's session sees; on
top of it, each tick that produced a new plan (the decision-maker) writes
it with its factor values, and every ``STATUS_PERIOD_S`` the driver's health
and the node's counters are written and the file is flushed, so a SIGKILL
costs at most that period.  A fault (the driver's health turning to fault)
is an event at once.  The world of the vehicle's mission is the scene.
Anything the recorder hits is counted, never raised into the control loop.
"""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path
from typing import Callable

from fleetctl.recording import scene
from fleetctl.recording.channels import EVENTS, WORLD, counters_topic, health_topic
from fleetctl.recording.decision import write_decision
from fleetctl.recording.mcap_file import McapFile
from fleetctl.recording.recorder import Recorder
from fleetctl.recording.tap import BusTap, OwnScans

log = logging.getLogger(__name__)

STATUS_PERIOD_S = 1.0
WORLD_REPEAT_S = 5.0


class VehicleRecorder:
    def __init__(self, recorder: Recorder, node, driver, bus, world, clock: Callable[[], float], *, tap: bool = True):
        """``tap=False``: several nodes of one process (``launch``) share one recorder, and one of them taps the bus."""
        self.recorder, self.node, self.driver, self.bus, self.world, self.clock = recorder, node, driver, bus, world, clock
        self.counters: Counter[str] = Counter()
        self.path: Path | None = None
        self._last_plan = None
        self._scans = OwnScans(recorder)
        self._tap = BusTap(recorder, bus, node.keys, clock, self._scans) if tap else None
        self._health_state = None
        self._next_status_s = -1.0
        self._next_world_s = -1.0

    @classmethod
    def open(cls, path: Path, node, driver, bus, world, clock, live=None) -> "VehicleRecorder":
        sinks = [McapFile(path)] + ([live] if live is not None else [])
        out = cls(Recorder(sinks), node, driver, bus, world, clock)
        out.path = path
        return out

    def wrap(self, tick: Callable[[], object]) -> Callable[[], object]:
        """``tick`` followed by :meth:`after_tick` (the RateLoop's tick)."""

        def tick_and_record():
            out = tick()
            self.after_tick()
            return out

        return tick_and_record

    def after_tick(self) -> None:
        try:
            self._record(self.clock())
        except Exception:  # the recording is not worth a stopped vehicle
            self.counters["errors"] += 1
            if self.counters["errors"] == 1:
                log.exception("recording: vehicle %d", self.node.vehicle_id)

    def _record(self, now: float) -> None:
        node, rec = self.node, self.recorder
        plan = node.last_plan
        if plan is not None and plan is not self._last_plan:
            self._last_plan = plan
            write_decision(rec, plan, now, node.vehicle_id)
        self._scans.record(node.vehicle_id, node.ranges, now)
        if now >= self._next_world_s:
            rec.foxglove(WORLD, scene.world_scene(self.world, now), now)
            self._next_world_s = now + WORLD_REPEAT_S
        if now >= self._next_status_s:
            self._next_status_s = now + STATUS_PERIOD_S
            self._status(now)
            rec.flush()

    def _status(self, now: float) -> None:
        rec, i = self.recorder, self.node.vehicle_id
        health = self.driver.health()
        state = health.state.value
        rec.json(health_topic(i), "fleetctl.Health", {"vehicle": i, "state": state, "detail": health.detail, "counters": dict(health.counters)}, now)
        if state != self._health_state:
            kind = "fault" if state == "fault" else "health"
            rec.json(EVENTS, "fleetctl.Event", {"t": now, "kind": kind, "vehicle": i, "detail": f"driver {self._health_state or 'none'} -> {state}: {health.detail}"}, now)
            self._health_state = state
        rec.json(counters_topic(i), "fleetctl.Counters", {"vehicle": i, "node": dict(self.node.counters), "bus": dict(getattr(self.bus, "counters", {})),
                                                          "recorder": dict(rec.counters) | dict(self.counters)}, now)

    def close(self, close_recorder: bool = True) -> None:
        """Stop tapping, write the last status and (unless it is shared) close the recorder."""
        if self._tap is not None:
            self._tap.close()
        try:
            self._status(self.clock())
        except Exception:
            self.counters["errors"] += 1
        if close_recorder:
            self.recorder.close()
