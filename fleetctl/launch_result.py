"""A real-time run judged like a lockstep one: the truth log and the
vehicles' run logs of a launch (:mod:`fleetctl.runlog`) turned into a
:class:`fleetctl.runner.SimResult` for :func:`fleetctl.metrics.compute_metrics`,
and watched by the scenario's mission monitor while the run goes.

The run's ticks are the control grid ``t = k * control_period_s`` of route
time (t = 0 when the first decision-maker started its route).  At each tick:
the true poses are the physics step nearest to that instant (``fleetctl
sitl`` logs every step), and what the fleet was told is the newest plan made
by then in the highest leader epoch so far, by the vehicle that opened that
epoch: after a failover the successor's plans count, and a deposed
decision-maker that wakes up and decides on until it hears the new epoch is
ignored, as the fleet ignores it.  All vehicles of a launch share one clock (``time.monotonic``), so the
logs merge on their ``now``.  Formation changes are taken from every obeyed
plan, not only the sampled ones.  Contacts are checked on every physics step
of the route, as the lockstep harness does.  A tick is judged once the truth
log has passed it and the merged plans have passed it by ``MERGE_LAG_S``
(the logs are read one after the other, so a line of another log made before
the tick may not have been read yet); plan lines that still arrive behind
that are counted in ``late_lines`` and not used.  The vehicles' events
(watchdog stops and resumes, leader loss and election) and the launcher's
fault events join the result's events on the route clock.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from fleetctl.core.fleet import FormationChange
from fleetctl.missions import mission_monitor
from fleetctl.runlog import JsonLinesTail
from fleetctl.runner import SimResult, _relative_to_leaders
from fleetctl.scenario import Scenario
from sim_backend.contacts import ContactMonitor
from sim_backend.world import World


@dataclass
class _Tick:
    t: float
    truth: int  # index of the physics step
    plan: dict


@dataclass
class _Truth:
    t: list[float] = field(default_factory=list)
    pose: list[np.ndarray] = field(default_factory=list)
    v: list[np.ndarray] = field(default_factory=list)
    w: list[np.ndarray] = field(default_factory=list)


MERGE_LAG_S = 0.5


class RunJudge:
    def __init__(self, scenario: Scenario, truth_path, run_log_paths):
        self.scenario = scenario
        self.n = scenario.vehicle_count
        self.tc = scenario.sim.control_period_s
        self._truth_log = JsonLinesTail(truth_path)
        self._run_logs = [JsonLinesTail(p) for p in run_log_paths]
        self._last_now = [-math.inf] * len(self._run_logs)  # per log: its lines come in time order
        self.monitor = mission_monitor(scenario)
        self.truth = _Truth()
        self.plans: list[dict] = []  # route plans (t known) of every log, in order of their ``now``
        self._plan_now: list[float] = []
        self._scanned = 0  # plans[:_scanned] have been weighed against the epochs before them
        self._epoch = -1  # the highest epoch among them
        self._epoch_owner: dict[int, int] = {}  # epoch -> the vehicle whose plan first carried it
        self.route_start_now: float | None = None  # the decision-makers' clock (time.monotonic) at t = 0
        self.ticks: list[_Tick] = []
        self.completed = False
        self.rejected_lines = 0  # parsed, but not a valid log line
        self.late_lines = 0  # valid plan lines read after the ticks they belong to were judged
        self.vehicle_events: list[dict] = []  # {"now", "kind", "vehicle", "detail"}
        self._lost_from: dict[int, int] = {}  # vehicle -> first tick index it is lost at (:meth:`mark_lost`)

    @property
    def bad_lines(self) -> int:
        return self._truth_log.bad_lines + sum(log.bad_lines for log in self._run_logs) + self.rejected_lines

    @property
    def decision_maker(self) -> int | None:
        """The vehicle whose plan the fleet follows now: the one that opened the highest epoch logged."""
        if not self.plans:
            return None
        top = max(p["epoch"] for p in self.plans)
        return next(p["vehicle"] for p in self.plans if p["epoch"] == top)  # plans are in time order

    def route_time(self, now: float) -> float | None:
        return None if self.route_start_now is None else now - self.route_start_now

    def mark_lost(self, vehicle: int, route_t: float) -> None:
        """``vehicle``'s program was killed at ``route_t``: from then on it follows nothing."""
        self._lost_from.setdefault(vehicle, max(0, math.ceil(route_t / self.tc - 1e-9)))

    @property
    def route_t(self) -> float | None:
        return self.ticks[-1].t if self.ticks else None

    def update(self) -> bool:
        """Read what the logs have gained, judge every tick both have passed;
        True once the mission is complete (no tick is added after that)."""
        for line in self._truth_log.read():
            self._add_truth(line)
        for which, log in enumerate(self._run_logs):
            for line in log.read():
                if "event" in line:
                    self._add_event(line)
                else:
                    self._add_plan(line, which)
        if self.route_start_now is None or not self.truth.t:
            return self.completed
        while not self.completed:
            k = len(self.ticks)
            at = self.route_start_now + k * self.tc
            if self.truth.t[-1] < at or self._plan_now[-1] < at + MERGE_LAG_S:
                break  # not both past it yet
            j = self._obeyed_at(at)
            i = self._nearest_truth(at)
            tick = _Tick(k * self.tc, i, self.plans[j])
            self.ticks.append(tick)
            p = tick.plan
            lost = self._lost_at(k)
            if self.monitor.observe(tick.t, self.truth.pose[i], np.asarray(p["leader_of"]), np.asarray(p["target_slots"]), p["in_transition"], lost):
                self.completed = True
        return self.completed

    def _obeyed_at(self, at: float) -> int:
        """Index of the plan the fleet followed at ``at``: the newest made by then in the highest epoch so far."""
        j = max(bisect.bisect_right(self._plan_now, at) - 1, 0)  # none yet at t = 0: the first
        while self._scanned <= j:  # weigh each plan once, in time order, against the epochs before it
            p = self.plans[self._scanned]
            self._epoch = max(self._epoch, p["epoch"])
            owner = self._epoch_owner.setdefault(p["epoch"], p["vehicle"])
            p["obeyed"] = p["epoch"] >= self._epoch and p["vehicle"] == owner  # one decision-maker per epoch
            self._scanned += 1
        while j > 0 and not self.plans[j]["obeyed"]:
            j -= 1
        return max(j, 0)

    def _lost_at(self, k: int) -> np.ndarray:
        return np.array([self._lost_from.get(v, k + 1) <= k for v in range(self.n)])

    def _add_truth(self, line: dict) -> None:
        try:
            t = float(line["t"])
            pose = np.asarray(line["pose"], dtype=float).reshape(self.n, 3)
            v = np.asarray(line["v"], dtype=float).reshape(self.n)
            w = np.asarray(line["w"], dtype=float).reshape(self.n)
        except (KeyError, TypeError, ValueError):
            self.rejected_lines += 1
            return
        if not (math.isfinite(t) and np.isfinite(pose).all()) or (self.truth.t and t <= self.truth.t[-1]):
            self.rejected_lines += 1
            return
        tr = self.truth
        tr.t.append(t), tr.pose.append(pose), tr.v.append(v), tr.w.append(w)

    def _add_event(self, line: dict) -> None:
        try:
            event, now = line["event"], float(line["now"])
            kind, vehicle, detail = str(event["kind"]), int(event["vehicle"]), str(event["detail"])
        except (KeyError, TypeError, ValueError):
            self.rejected_lines += 1
            return
        if not (math.isfinite(now) and 0 <= vehicle < self.n):
            self.rejected_lines += 1
            return
        self.vehicle_events.append({"now": now, "kind": kind, "vehicle": vehicle, "detail": detail})

    def _add_plan(self, line: dict, which: int) -> None:
        try:
            if line["t"] is None:
                return  # before the route started
            now, t = float(line["now"]), float(line["t"])
            vehicle, epoch = int(line["vehicle"]), int(line["epoch"])
            leader_of = np.asarray(line["leader_of"], dtype=int).reshape(self.n)
            for key in ("slots", "target_slots"):
                np.asarray(line[key], dtype=float).reshape(self.n, 2)
            changes = [FormationChange(float(c["t"]), str(c["kind"]), str(c["formation"]), str(c["reason"]), dict(c["factors"]))
                       for c in line["changes"]]
            ok = isinstance(line["in_transition"], bool) and isinstance(line["telemetry"], dict) and isinstance(line["formation"], str)
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok or not (math.isfinite(now) and math.isfinite(t)) or now <= self._last_now[which] or not 0 <= vehicle < self.n or epoch < 0:
            self.rejected_lines += 1
            return
        self._last_now[which] = now
        if self.route_start_now is None:
            self.route_start_now = now - t
        at = bisect.bisect_right(self._plan_now, now)
        if at < self._scanned:  # behind what was judged already: too late to count
            self.late_lines += 1
            return
        self.plans.insert(at, {**line, "vehicle": vehicle, "epoch": epoch, "leader_of": leader_of, "changes": changes})
        self._plan_now.insert(at, now)

    def _nearest_truth(self, at: float) -> int:
        t = self.truth.t
        i = bisect.bisect_left(t, at)
        if i == len(t):
            return i - 1
        return i if i == 0 or t[i] - at < at - t[i - 1] else i - 1

    def result(self, *, stale_commands: int = 0, extra_events=()) -> SimResult:
        """The run so far as a SimResult (needs at least one judged tick);
        ``extra_events`` (the launcher's fault events, on the route clock) join the vehicles'."""
        if not self.ticks:
            raise ValueError("no tick of the route was recorded")
        sc, ticks, tr = self.scenario, self.ticks, self.truth
        idx = [tk.truth for tk in ticks]
        pose = np.stack([tr.pose[i] for i in idx])
        leader_of = np.stack([tk.plan["leader_of"] for tk in ticks])
        telemetry_keys = sorted({key for tk in ticks for key in tk.plan["telemetry"]})
        telemetry = {key: np.array([_num(tk.plan["telemetry"].get(key)) for tk in ticks]) for key in telemetry_keys}
        changes = [ch for p in self.plans[:self._scanned] if p["obeyed"] for ch in p["changes"]]
        lx, ly, eth = _relative_to_leaders(pose, leader_of, sc.vehicle.guide_offset_m)
        contacts = self._contacts(idx[0], idx[-1])
        end = ticks[-1].t
        events = [{"t": round(e["now"] - self.route_start_now, 3), "kind": e["kind"], "vehicle": e["vehicle"], "detail": e["detail"]}
                  for e in self.vehicle_events]
        events = [e for e in events + list(extra_events) if e["t"] <= end + 1e-9]
        return SimResult(
            scenario=sc, seed=sc.seed, t=np.array([tk.t for tk in ticks]), pose=pose,
            v=np.stack([tr.v[i] for i in idx]), w=np.stack([tr.w[i] for i in idx]), leader_of=leader_of,
            slots=np.stack([np.asarray(tk.plan["slots"], dtype=float) for tk in ticks]),
            target_slots=np.stack([np.asarray(tk.plan["target_slots"], dtype=float) for tk in ticks]),
            lx=lx, ly=ly, e_theta=eth, in_transition=np.array([tk.plan["in_transition"] for tk in ticks]),
            telemetry=telemetry, contacts=contacts, changes=changes,
            events=sorted(contacts.events + events, key=lambda e: e["t"]), wall_time_s=ticks[-1].t,
            stale_commands=stale_commands, formation=[tk.plan["formation"] for tk in ticks],
            lost=np.stack([self._lost_at(k) for k in range(len(ticks))]),
        )

    def _contacts(self, first: int, last: int) -> ContactMonitor:
        veh = self.scenario.vehicle
        contacts = ContactMonitor(self.n, veh.width_m, veh.length_m, World(self.scenario.world))
        for i in range(first, last + 1):  # every physics step of the route
            contacts.check(self.truth.t[i] - self.route_start_now, self.truth.pose[i])
        return contacts


def _num(x) -> float:
    return math.nan if x is None else float(x)
