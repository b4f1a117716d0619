"""What ``fleetctl status`` shows: the fleet as its bus tells it.

Fed every payload of ``fleet/<fleet>/**``; keeps each vehicle's newest
state and formation command and when they arrived (on this machine's
monotonic clock, so a link age needs no synchronised clocks).  Roles: the
sender of formation commands is the decision-maker; a vehicle whose state
names itself as its leader leads a sub-fleet; the others follow.  A slot
error is the distance of a follower's guide point, in its leader's frame,
from the slot it was commanded (needs the guide offset ``d`` of the mission's
vehicles).  Payloads that do not decode are counted, never raised.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from typing import Callable

from fleetctl.core.geometry import relative_state
from fleetctl.core.messages import HEALTH_CODES, FormationCommand, MessageError, VehicleState, decode

FAULTY = ("fault", "stopped")


class FleetView:
    def __init__(self, fleet: str, guide_offset_m: float | None = None, clock: Callable[[], float] = time.monotonic):
        self.fleet, self.guide_offset_m, self.clock = fleet, guide_offset_m, clock
        self.counters: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._states: dict[int, tuple[VehicleState, float]] = {}
        self._formations: dict[int, tuple[FormationCommand, float]] = {}
        self._decision_maker: int | None = None
        self._epoch = 0

    def on_payload(self, payload: bytes) -> None:
        now = self.clock()
        try:
            msg = decode(payload)
        except MessageError as exc:
            self._count(f"rejected_{exc.message_type}")
            return
        except Exception:
            self._count("rejected_undecodable")
            return
        with self._lock:
            self.counters[type(msg).__name__] += 1
            self._epoch = max(self._epoch, msg.epoch)
            if isinstance(msg, VehicleState):
                old = self._states.get(msg.sender)
                if old is None or msg.stamp_s >= old[0].stamp_s:
                    self._states[msg.sender] = (msg, now)
            elif isinstance(msg, FormationCommand):
                old = self._formations.get(msg.vehicle)
                if old is None or msg.stamp_s >= old[0].stamp_s:
                    self._formations[msg.vehicle] = (msg, now)
                    self._decision_maker = msg.sender

    def _count(self, name: str) -> None:
        with self._lock:
            self.counters[name] += 1

    def snapshot(self) -> dict:
        """The fleet now, as JSON-ready values (None where unknown)."""
        now = self.clock()
        with self._lock:
            states, formations, dm = dict(self._states), dict(self._formations), self._decision_maker
            counters, epoch = dict(self.counters), self._epoch
        ids = sorted(set(states) | set(formations))
        vehicles = [self._vehicle(i, states, formations, dm, now) for i in ids]
        newest = max(formations.values(), key=lambda f: f[0].stamp_s, default=None)
        return {
            "fleet": self.fleet, "epoch": epoch, "decision_maker": dm,
            "formation": newest[0].formation if newest else None, "in_transition": newest[0].in_transition if newest else None,
            "vehicles": vehicles,
            "faults": [{"vehicle": v["id"], "health": v["health"]} for v in vehicles if v["health"] in FAULTY],
            "counters": counters,
        }

    def _vehicle(self, i: int, states: dict, formations: dict, dm: int | None, now: float) -> dict:
        st = states.get(i)
        fc = formations.get(i)
        leader = st[0].leader if st else (fc[0].leader if fc else None)
        if i == dm:
            role = "decision-maker"
        elif leader == i:
            role = "sub-fleet leader"
        elif leader is not None:
            role = "follower"
        else:
            role = "unknown"
        out = {
            "id": i, "role": role, "leader": leader,
            "health": (HEALTH_CODES[st[0].health] if st[0].health < len(HEALTH_CODES) else f"code {st[0].health}") if st else None,
            "pose": [st[0].x, st[0].y, st[0].theta] if st else None, "v": st[0].v if st else None,
            "state_age_s": round(now - st[1], 3) if st else None, "formation_age_s": round(now - fc[1], 3) if fc else None,
            "slot": [fc[0].lx, fc[0].ly] if fc else None, "slot_error_m": None, "epoch": st[0].epoch if st else None,
        }
        lead = states.get(leader) if leader is not None and leader != i else None
        if st and fc and lead and self.guide_offset_m is not None:
            lx, ly, _ = relative_state((st[0].x, st[0].y, st[0].theta), (lead[0].x, lead[0].y, lead[0].theta), self.guide_offset_m)
            err = math.hypot(float(lx) - fc[0].lx, float(ly) - fc[0].ly)
            out["slot_error_m"] = round(err, 4) if math.isfinite(err) else None
        return out
