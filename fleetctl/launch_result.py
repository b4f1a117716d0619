"""A real-time run judged like a lockstep one: the truth and plan logs of a
launch (:mod:`fleetctl.runlog`) turned into a :class:`fleetctl.runner.SimResult`
for :func:`fleetctl.metrics.compute_metrics`, and watched by the scenario's
mission monitor while the run goes.

The run's ticks are the control grid ``t = k * control_period_s`` of route
time (t = 0 when the decision-maker started its route).  At each tick: the
true poses are the physics step nearest to that instant (``fleetctl sitl``
logs every step), and what the fleet was told is the newest plan the
decision-maker had made by then.  Formation changes are taken from every
plan, not only the sampled ones.  Contacts are checked on every physics step
of the route, as the lockstep harness does.  A tick is judged only once both
logs have passed it, so the monitor never sees a plan that a later line
would have replaced.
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


class RunJudge:
    def __init__(self, scenario: Scenario, truth_path, plan_path):
        self.scenario = scenario
        self.n = scenario.vehicle_count
        self.tc = scenario.sim.control_period_s
        self._truth_log = JsonLinesTail(truth_path)
        self._plan_log = JsonLinesTail(plan_path)
        self.monitor = mission_monitor(scenario)
        self.truth = _Truth()
        self.plans: list[dict] = []  # route plans (t known), in order
        self._plan_now: list[float] = []
        self.route_start_now: float | None = None  # the decision-maker's clock (time.monotonic) at t = 0
        self.ticks: list[_Tick] = []
        self.completed = False
        self.rejected_lines = 0  # parsed, but not a valid log line

    @property
    def bad_lines(self) -> int:
        return self._truth_log.bad_lines + self._plan_log.bad_lines + self.rejected_lines

    @property
    def route_t(self) -> float | None:
        return self.ticks[-1].t if self.ticks else None

    def update(self) -> bool:
        """Read what the logs have gained, judge every tick both have passed;
        True once the mission is complete (no tick is added after that)."""
        for line in self._truth_log.read():
            self._add_truth(line)
        for line in self._plan_log.read():
            self._add_plan(line)
        if self.route_start_now is None or not self.truth.t:
            return self.completed
        while not self.completed:
            k = len(self.ticks)
            at = self.route_start_now + k * self.tc
            if self.truth.t[-1] < at or self._plan_now[-1] < at:
                break  # not both past it yet
            j = bisect.bisect_right(self._plan_now, at) - 1
            i = self._nearest_truth(at)
            tick = _Tick(k * self.tc, i, self.plans[j])
            self.ticks.append(tick)
            p = tick.plan
            if self.monitor.observe(tick.t, self.truth.pose[i], np.asarray(p["leader_of"]), np.asarray(p["target_slots"]), p["in_transition"]):
                self.completed = True
        return self.completed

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

    def _add_plan(self, line: dict) -> None:
        try:
            if line["t"] is None:
                return  # before the route started
            now, t = float(line["now"]), float(line["t"])
            leader_of = np.asarray(line["leader_of"], dtype=int).reshape(self.n)
            for key in ("slots", "target_slots"):
                np.asarray(line[key], dtype=float).reshape(self.n, 2)
            changes = [FormationChange(float(c["t"]), str(c["kind"]), str(c["formation"]), str(c["reason"]), dict(c["factors"]))
                       for c in line["changes"]]
            ok = isinstance(line["in_transition"], bool) and isinstance(line["telemetry"], dict) and isinstance(line["formation"], str)
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok or not (math.isfinite(now) and math.isfinite(t)) or (self._plan_now and now <= self._plan_now[-1]):
            self.rejected_lines += 1
            return
        if self.route_start_now is None:
            self.route_start_now = now - t
        self.plans.append({**line, "leader_of": leader_of, "changes": changes})
        self._plan_now.append(now)

    def _nearest_truth(self, at: float) -> int:
        t = self.truth.t
        i = bisect.bisect_left(t, at)
        if i == len(t):
            return i - 1
        return i if i == 0 or t[i] - at < at - t[i - 1] else i - 1

    def result(self, *, stale_commands: int = 0) -> SimResult:
        """The run so far as a SimResult (needs at least one judged tick)."""
        if not self.ticks:
            raise ValueError("no tick of the route was recorded")
        sc, ticks, tr = self.scenario, self.ticks, self.truth
        idx = [tk.truth for tk in ticks]
        pose = np.stack([tr.pose[i] for i in idx])
        leader_of = np.stack([tk.plan["leader_of"] for tk in ticks])
        telemetry_keys = sorted({key for tk in ticks for key in tk.plan["telemetry"]})
        telemetry = {key: np.array([_num(tk.plan["telemetry"].get(key)) for tk in ticks]) for key in telemetry_keys}
        last_now = self.route_start_now + ticks[-1].t
        changes = [ch for p, now in zip(self.plans, self._plan_now) if now <= last_now for ch in p["changes"]]
        lx, ly, eth = _relative_to_leaders(pose, leader_of, sc.vehicle.guide_offset_m)
        contacts = self._contacts(idx[0], idx[-1])
        return SimResult(
            scenario=sc, seed=sc.seed, t=np.array([tk.t for tk in ticks]), pose=pose,
            v=np.stack([tr.v[i] for i in idx]), w=np.stack([tr.w[i] for i in idx]), leader_of=leader_of,
            slots=np.stack([np.asarray(tk.plan["slots"], dtype=float) for tk in ticks]),
            target_slots=np.stack([np.asarray(tk.plan["target_slots"], dtype=float) for tk in ticks]),
            lx=lx, ly=ly, e_theta=eth, in_transition=np.array([tk.plan["in_transition"] for tk in ticks]),
            telemetry=telemetry, contacts=contacts, changes=changes,
            events=sorted(contacts.events, key=lambda e: e["t"]), wall_time_s=ticks[-1].t,
            stale_commands=stale_commands, formation=[tk.plan["formation"] for tk in ticks],
        )

    def _contacts(self, first: int, last: int) -> ContactMonitor:
        veh = self.scenario.vehicle
        contacts = ContactMonitor(self.n, veh.width_m, veh.length_m, World(self.scenario.world))
        for i in range(first, last + 1):  # every physics step of the route
            contacts.check(self.truth.t[i] - self.route_start_now, self.truth.pose[i])
        return contacts


def _num(x) -> float:
    return math.nan if x is None else float(x)
