"""Faults injected into a run: ``kill-leader@T``, ``kill:V@T``, ``freeze:V@T+D``, ``drop-link:V@T+D``.

* kill: the vehicle's program dies at T (its vehicle stops on the driver's own
  command timeout, like an autopilot's guided timeout); ``kill-leader`` kills
  whoever is the decision-maker at T;
* freeze: the program is suspended for D seconds (SIGSTOP: no tick, nothing
  heard; its vehicle stops on the driver's timeout), then goes on;
* drop-link: the program runs but its link to the fleet is cut for D seconds
  (nothing in or out).

:func:`parse_fault` reads the command-line form (errors name the flag);
:class:`FaultSchedule` applies faults to the lockstep harness's vehicle
programs and their :class:`~fleetctl.transport.inproc.Link`,
:class:`fleetctl.launch_faults.ProcessFaults` to the processes of a launch.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from fleetctl.settings import SettingsError

KINDS = ("kill", "freeze", "drop-link")
_SPEC = re.compile(r"(?P<kind>kill|freeze|drop-link)(?:-(?P<leader>leader)|:(?P<vehicle>\d{1,4}))@(?P<t>[0-9.]+)(?:\+(?P<d>[0-9.]+))?")


@dataclass(frozen=True)
class Fault:
    kind: str
    vehicle: int | None  # None: whoever is the decision-maker at t_s
    t_s: float
    duration_s: float | None = None  # freeze / drop-link only

    @property
    def label(self) -> str:
        who = "leader" if self.vehicle is None else str(self.vehicle)
        return f"{self.kind}:{who}@{self.t_s:g}" + (f"+{self.duration_s:g}" if self.duration_s is not None else "")


def parse_fault(text: str, where: str = "--fault") -> Fault:
    m = _SPEC.fullmatch(text.strip())
    if m is None:
        raise SettingsError(where, "", f"{text!r}: expected kill-leader@T, kill:V@T, freeze:V@T+D or drop-link:V@T+D (also freeze-leader@T+D)")
    kind, t = m["kind"], float(m["t"])
    duration = float(m["d"]) if m["d"] is not None else None
    if not math.isfinite(t) or (duration is not None and not (math.isfinite(duration) and duration > 0.0)):
        raise SettingsError(where, "", f"{text!r}: times must be finite, durations positive")
    if (kind == "kill") == (duration is not None):
        raise SettingsError(where, "", f"{text!r}: kill takes no duration; freeze and drop-link need one (@T+D)")
    return Fault(kind, None if m["leader"] else int(m["vehicle"]), t, duration)


def check_vehicles(faults: tuple[Fault, ...], vehicles: int) -> None:
    for f in faults:
        if f.vehicle is not None and not 0 <= f.vehicle < vehicles:
            raise SettingsError("--fault", "", f"{f.label}: vehicle {f.vehicle} is not in the fleet (0..{vehicles - 1})")


class FaultSchedule:
    """Applies faults to vehicle programs (``VehicleNode``s with an InProcBus ``Link``) as time passes."""

    def __init__(self, faults: tuple[Fault, ...], nodes: list):
        check_vehicles(faults, len(nodes))
        self.pending = sorted(faults, key=lambda f: f.t_s)
        self.nodes = nodes
        self.lost = np.zeros(len(nodes), dtype=bool)  # killed: its program is gone
        self.killed = 0  # how many of them (while 0, lost is all False: a recorder need not copy it)
        self.events: list[dict] = []
        self._frozen_until: dict[int, float] = {}
        self._cut_until: dict[int, float] = {}
        self._running: list | None = None  # the programs that tick, rebuilt when a fault starts or ends
        self._steady = not faults  # no fault ever: the decision-maker never changes, found once
        self._steady_dm = None

    def apply(self, t: float) -> None:
        while self.pending and self.pending[0].t_s <= t + 1e-9:
            self._start(self.pending.pop(0), t)
        if not (self._frozen_until or self._cut_until):
            return  # nothing to end (every tick of a run without faults)
        for table, undo in ((self._frozen_until, self._thaw), (self._cut_until, self._reconnect)):
            for i, end in list(table.items()):
                if t + 1e-9 >= end:
                    del table[i]
                    undo(i, t)
                    self._running = None

    def running(self) -> list:
        """The programs that tick now (not killed, not frozen)."""
        if self._running is None:
            self._running = [n for i, n in enumerate(self.nodes) if not self.lost[i] and i not in self._frozen_until]
        return self._running

    def _decision_maker(self):
        """The decision-maker the fleet obeys: the live one of the highest epoch (None between a loss and an election)."""
        if self._steady and self._steady_dm is not None:
            return self._steady_dm
        live = [n for i, n in enumerate(self.nodes) if not self.lost[i] and n.brain is not None]
        node = max(live, key=lambda n: n.authority.epoch) if live else None
        if self._steady:
            self._steady_dm = node
        return node

    def decision_maker_plan(self):
        node = self._decision_maker()
        return node.last_plan if node is not None else None

    def _target(self, f: Fault) -> int:
        if f.vehicle is not None:
            return f.vehicle
        node = self._decision_maker()
        return node.vehicle_id if node is not None else 0

    def _start(self, f: Fault, t: float) -> None:
        i = self._target(f)
        node = self.nodes[i]
        self._running = None
        self.events.append({"t": round(t, 3), "kind": "fault", "vehicle": i, "detail": f.label})
        if f.kind == "kill":
            self.lost[i] = True
            self.killed += 1
            node.bus.up = False
            node.close()
        elif f.kind == "freeze":
            node.bus.receiving = False
            self._frozen_until[i] = t + f.duration_s
        else:
            node.bus.up = False
            self._cut_until[i] = t + f.duration_s

    def _thaw(self, i: int, t: float) -> None:
        if not self.lost[i]:
            self.nodes[i].bus.receiving = True
            self.events.append({"t": round(t, 3), "kind": "fault-end", "vehicle": i, "detail": "thawed"})

    def _reconnect(self, i: int, t: float) -> None:
        if not self.lost[i]:
            self.nodes[i].bus.up = True
            self.events.append({"t": round(t, 3), "kind": "fault-end", "vehicle": i, "detail": "link restored"})
