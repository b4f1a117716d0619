"""The two logs a real-time run is judged on, and their readers.

* the *run log* of each vehicle (``fleetctl vehicle --run-log``): while the
  vehicle is the fleet's decision-maker, one JSON line per control tick with
  what the fleet was told, the :class:`~fleetctl.core.fleet.FleetPlan`
  (roles, slots, target slots, transition flag, formation, changes,
  telemetry) and the deciding vehicle and its leader epoch, stamped ``now``
  on the node's clock and ``t`` on the route's clock (None before the route
  starts); and whatever its role, one line per event of the vehicle program
  (``{"now", "event": {kind, vehicle, detail}}``: watchdog stops and resumes,
  leader loss, election, stepping down).  A fleet that changes its
  decision-maker leaves its plan in several logs; :class:`fleetctl.launch_result.RunJudge`
  merges them by epoch;
* the *truth log* (``fleetctl sitl --truth-log``): the true poses of every
  physics step (:class:`sim_backend.realtime.TruthLog`).

Both are written line by line while the run goes; :class:`JsonLinesTail`
reads what is complete so far (a half-written last line waits for the next
read), so the launcher can watch the mission as it happens.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from fleetctl.core.fleet import FleetPlan


def plan_line(now: float, t: float | None, plan: FleetPlan, vehicle: int, epoch: int) -> dict:
    return {
        "now": round(now, 6),
        "t": None if t is None else round(t, 6),
        "vehicle": int(vehicle),
        "epoch": int(epoch),
        "leader_of": [int(x) for x in plan.leader_of],
        "slots": [[round(float(a), 5), round(float(b), 5)] for a, b in plan.slots],
        "target_slots": [[round(float(a), 5), round(float(b), 5)] for a, b in plan.target_slots],
        "in_transition": bool(plan.in_transition),
        "formation": plan.formation,
        "leader_cmd": {str(i): [round(float(v), 4), round(float(w), 4)] for i, (v, w) in plan.leader_cmd.items()},
        "changes": [ch.as_dict() for ch in plan.changes],
        "telemetry": {k: (float(v) if math.isfinite(float(v)) else None) for k, v in plan.telemetry.items()},
    }


class RunLog:
    """Writes a vehicle's plans (while it decides) and its events, each line
    flushed as written: a process killed mid-run loses none of them."""

    def __init__(self, path: str | Path, vehicle: int):
        self.file = open(path, "w", encoding="utf-8")
        self.vehicle = vehicle
        self._last: FleetPlan | None = None
        self._events_written = 0
        self.lines = 0

    def record(self, now: float, node) -> None:
        """After a tick of ``node`` (a :class:`~fleetctl.node.vehicle.VehicleNode`):
        its new plan if it decided, and its events since the last call."""
        plan = node.last_plan
        if plan is not None and plan is not self._last and node.brain is not None:
            self._last = plan
            t = None if node.route_start_s is None else now - node.route_start_s
            self._write(plan_line(now, t, plan, self.vehicle, node.last_plan_epoch))
        for event in node.events[self._events_written:]:
            self._write({"now": event["t"], "event": {k: event[k] for k in ("kind", "vehicle", "detail")}})
        self._events_written = len(node.events)

    def _write(self, line: dict) -> None:
        self.file.write(json.dumps(line) + "\n")
        self.file.flush()
        self.lines += 1

    def close(self) -> None:
        if not self.file.closed:
            self.file.close()


class JsonLinesTail:
    """Complete JSON lines appended to a file since the last :meth:`read`;
    a line that does not parse is counted in ``bad_lines`` and skipped."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._offset = 0
        self._partial = b""
        self.bad_lines = 0

    def read(self) -> list[dict]:
        try:
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                chunk = f.read()
        except FileNotFoundError:
            return []
        self._offset += len(chunk)
        data = self._partial + chunk
        *lines, self._partial = data.split(b"\n")
        out = []
        for line in lines:
            try:
                obj = json.loads(line)
            except ValueError:
                self.bad_lines += 1
                continue
            if isinstance(obj, dict):
                out.append(obj)
            else:
                self.bad_lines += 1
        return out
