"""The two logs a real-time run is judged on, and their readers.

* the *plan log* (``fleetctl vehicle --plan-log``, on the decision-maker):
  one JSON line per control tick with what the fleet was told, the
  :class:`~fleetctl.core.fleet.FleetPlan` (roles, slots, target slots,
  transition flag, formation, changes, telemetry), stamped ``now`` on the
  node's clock and ``t`` on the route's clock (None before the route starts);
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


def plan_line(now: float, t: float | None, plan: FleetPlan) -> dict:
    return {
        "now": round(now, 6),
        "t": None if t is None else round(t, 6),
        "leader_of": [int(x) for x in plan.leader_of],
        "slots": [[round(float(a), 5), round(float(b), 5)] for a, b in plan.slots],
        "target_slots": [[round(float(a), 5), round(float(b), 5)] for a, b in plan.target_slots],
        "in_transition": bool(plan.in_transition),
        "formation": plan.formation,
        "leader_cmd": {str(i): [round(float(v), 4), round(float(w), 4)] for i, (v, w) in plan.leader_cmd.items()},
        "changes": [ch.as_dict() for ch in plan.changes],
        "telemetry": {k: (float(v) if math.isfinite(float(v)) else None) for k, v in plan.telemetry.items()},
    }


class PlanLog:
    """Writes the decision-maker's plan of every tick (flushed every ``flush_every`` lines)."""

    def __init__(self, path: str | Path, flush_every: int = 4):
        self.file = open(path, "w", encoding="utf-8")
        self.flush_every = flush_every
        self._last: FleetPlan | None = None
        self.lines = 0

    def record(self, now: float, route_start_s: float | None, plan: FleetPlan | None) -> None:
        if plan is None or plan is self._last:
            return
        self._last = plan
        t = None if route_start_s is None else now - route_start_s
        self.file.write(json.dumps(plan_line(now, t, plan)) + "\n")
        self.lines += 1
        if self.lines % self.flush_every == 0:
            self.file.flush()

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
