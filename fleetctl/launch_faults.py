"""Faults of :mod:`fleetctl.faults` applied to the processes of a launch, by route time.

* ``kill``: SIGKILL to the vehicle program's process group (its vehicle
  stops on the autopilot's guided timeout or the ODrive watchdog, set by its
  driver); from then on the judge counts the vehicle as lost;
* ``freeze``: SIGSTOP for D seconds, then SIGCONT;
* ``drop-link``: the vehicle's :class:`~fleetctl.link_relay.LinkRelay` to
  the router cut for D seconds, the process running on.

``-leader`` faults hit whoever decides for the fleet at T, as the run logs
say (:attr:`fleetctl.launch_result.RunJudge.decision_maker`).  Every fault
and its end is an event on the route clock, as in the lockstep harness.
"""

from __future__ import annotations

import signal

from fleetctl.faults import Fault


def relayed_vehicles(faults: tuple[Fault, ...], vehicles: int) -> list[int]:
    """The vehicles whose link a drop-link fault may cut (all of them for ``drop-link-leader``)."""
    cut = [f for f in faults if f.kind == "drop-link"]
    if any(f.vehicle is None for f in cut):
        return list(range(vehicles))
    return sorted({f.vehicle for f in cut})


class ProcessFaults:
    def __init__(self, faults: tuple[Fault, ...], children: dict, relays: dict, judge):
        self.pending = sorted(faults, key=lambda f: f.t_s)
        self.children = children  # vehicle id -> its launch Child
        self.relays = relays  # vehicle id -> its LinkRelay
        self.judge = judge
        self.events: list[dict] = []
        self._ends: list[tuple[float, str, int]] = []  # (route t, what to undo, vehicle)
        self.killed: set[int] = set()

    def next_due_s(self) -> float | None:
        """Route time of the next fault or fault end, None when nothing is left."""
        times = [f.t_s for f in self.pending[:1]] + [t for t, _, _ in self._ends]
        return min(times) if times else None

    def apply(self, t: float) -> None:
        while self.pending and self.pending[0].t_s <= t + 1e-9:
            self._start(self.pending.pop(0), t)
        for end in sorted(e for e in self._ends if e[0] <= t + 1e-9):
            self._ends.remove(end)
            self._undo(end[1], end[2], t)

    def release(self) -> None:
        """Before teardown: thaw what is frozen, so SIGTERM reaches it."""
        for _, what, i in self._ends:
            if what == "freeze":
                self.children[i].signal(signal.SIGCONT)
        self._ends = []

    def _event(self, t: float, kind: str, vehicle: int, detail: str) -> None:
        self.events.append({"t": round(t, 3), "kind": kind, "vehicle": vehicle, "detail": detail})

    def _start(self, f: Fault, t: float) -> None:
        i = f.vehicle
        if i is None:
            dm = self.judge.decision_maker
            i = 0 if dm is None else dm
        if i in self.killed:
            self._event(t, "fault", i, f"{f.label}: vehicle {i} is already dead, nothing to do")
            return
        self._event(t, "fault", i, f.label)
        child = self.children[i]
        if f.kind == "kill":
            child.stopping = True  # its death is the fault, not a crash of the launch
            child.signal(signal.SIGKILL)
            self.killed.add(i)
            self.judge.mark_lost(i, t)
        elif f.kind == "freeze":
            child.signal(signal.SIGSTOP)
            self._ends.append((t + f.duration_s, "freeze", i))
        else:
            self.relays[i].cut()
            self._ends.append((t + f.duration_s, "drop-link", i))

    def _undo(self, what: str, i: int, t: float) -> None:
        if i in self.killed:
            return
        if what == "freeze":
            self.children[i].signal(signal.SIGCONT)
            self._event(t, "fault-end", i, "thawed")
        else:
            self.relays[i].restore()
            self._event(t, "fault-end", i, "link restored")
