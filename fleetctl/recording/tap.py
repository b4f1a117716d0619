"""A tap on the bus: every payload of one fleet, raw and decoded, into a recording.

Subscribes to ``fleet/<fleet>/**``.  A transport hands a callback the payload
only, so the key is rebuilt from the decoded message (its type and vehicle:
docs/protocol.md's key space); a payload that does not decode is recorded
raw with the decoder's error on ``fleet/<fleet>/undecodable``.  Vehicle
states also become Foxglove transforms and poses, scans Foxglove laser
scans, and a change of a vehicle's driver health an event.
"""

from __future__ import annotations

import base64
import time
from typing import Callable

from fleetctl.core.messages import HEALTH_CODES, FormationCommand, PilotOrder, PilotReport, ScanMessage, VehicleState, decode
from fleetctl.recording import scene
from fleetctl.recording.channels import EVENTS, TF, pose_topic, scan_topic
from fleetctl.recording.recorder import Recorder
from fleetctl.transport.base import Bus
from fleetctl.transport.keys import FleetKeys


def message_key(keys: FleetKeys, msg) -> tuple[str, str]:
    """(bus key, kind) a decoded message travels on."""
    if isinstance(msg, VehicleState):
        return keys.state(msg.sender), "state"
    if isinstance(msg, FormationCommand):
        return keys.formation(msg.vehicle), "formation"
    if isinstance(msg, ScanMessage):
        return keys.scan(msg.sender), "scan"
    if isinstance(msg, PilotOrder):
        return keys.order(msg.vehicle), "order"
    if isinstance(msg, PilotReport):
        return keys.report(msg.sender), "report"
    return f"{keys.prefix}/unknown", type(msg).__name__


def record_scan(recorder: Recorder, vehicle: int, scan, now: float) -> None:
    """A scan (a :class:`ScanMessage` or a driver's RangeScan) as a Foxglove LaserScan."""
    recorder.foxglove(scan_topic(vehicle), scene.laser_scan(vehicle, scan.stamp_s, scan.first_bearing_rad, scan.increment_rad, scan.ranges_m),
                      now, scan.stamp_s)


class OwnScans:
    """Scans as LaserScans, each once: a vehicle's own scanner's (a follower's never go
    on the bus) and the ones leaders publish, which a tap hears too."""

    def __init__(self, recorder: Recorder):
        self.recorder = recorder
        self._last: dict[int, float] = {}

    def record(self, vehicle: int, source, now: float) -> None:
        scan = source.scan() if source is not None else None
        if scan is not None:
            self.offer(vehicle, scan, now)

    def offer(self, vehicle: int, scan, now: float) -> None:
        if scan.stamp_s > self._last.get(vehicle, -1.0):
            self._last[vehicle] = scan.stamp_s
            record_scan(self.recorder, vehicle, scan, now)


class BusTap:
    def __init__(self, recorder: Recorder, bus: Bus, keys: FleetKeys, clock: Callable[[], float], scans: OwnScans | None = None):
        self.recorder, self.keys, self.clock = recorder, keys, clock
        self.scans = scans or OwnScans(recorder)
        self.health: dict[int, int] = {}  # vehicle -> last health code seen in its state
        self.busy_s = 0.0  # wall time spent in on_payload (a lockstep run reports its wall time without it)
        self._sub = bus.subscribe(keys.all, self.on_payload)

    def close(self) -> None:
        self._sub.close()

    def on_payload(self, payload: bytes) -> None:
        t0 = time.perf_counter()
        try:
            self._record(payload)
        finally:
            self.busy_s += time.perf_counter() - t0

    def _record(self, payload: bytes) -> None:
        now = self.clock()
        raw = base64.b64encode(payload).decode()
        try:
            msg = decode(payload)
        except Exception as exc:  # MessageError or anything: record it, never raise into the transport
            self.recorder.json(f"{self.keys.prefix}/undecodable", "fleetctl.BusMessage",
                               {"key": f"{self.keys.prefix}/undecodable", "kind": "undecodable", "raw": raw, "message": None, "error": str(exc)}, now)
            return
        key, kind = message_key(self.keys, msg)
        self.recorder.json(key, "fleetctl.BusMessage", {"key": key, "kind": kind, "raw": raw, "message": msg._asdict(), "error": None},
                           now, msg.stamp_s)
        if kind == "state":
            self._state(msg, now)
        elif kind == "scan":
            self.scans.offer(msg.sender, msg, now)

    def _state(self, msg: VehicleState, now: float) -> None:
        rec, i = self.recorder, msg.sender
        rec.foxglove(TF, scene.frame_transform(i, msg.stamp_s, msg.x, msg.y, msg.theta), now, msg.stamp_s)
        rec.foxglove(pose_topic(i), scene.pose_in_frame(msg.stamp_s, msg.x, msg.y, msg.theta), now, msg.stamp_s)
        before = self.health.get(i)
        if before != msg.health:
            self.health[i] = msg.health
            name = HEALTH_CODES[msg.health] if msg.health < len(HEALTH_CODES) else f"code {msg.health}"
            was = "none" if before is None else HEALTH_CODES[before] if before < len(HEALTH_CODES) else f"code {before}"
            kind = "fault" if name in ("fault", "stopped") else "health"
            rec.json(EVENTS, "fleetctl.Event", {"t": msg.stamp_s, "kind": kind, "vehicle": i, "detail": f"driver health {was} -> {name}"}, now)
