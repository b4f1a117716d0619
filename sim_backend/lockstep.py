"""Deterministic lockstep simulation of a whole fleet.

One loop, one clock, one seeded RNG: the same scenario and seed give the same
trajectory to the last bit.  Each control tick:

1. every vehicle estimates its own pose (truth + seeded noise);
2. the brain (scripted route or decision layer) plans from those estimates
   and the scans: who leads whom, slots, (v, w) of every (sub-)leader;
3. every (sub-)leader broadcasts its state stamped with the current time;
4. every follower acts on the newest leader state that has *arrived*, i.e.
   is at least ``command_latency_s`` old, predicting it forward if latency
   compensation is on, and applies the control law (vectorised over
   followers, each against its own leader);
5. physics advances ``control_period / physics_dt`` steps with the commands
   held, checking contacts every physics step.

Ground truth (true poses, true slot errors) is recorded at every control tick.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from fleetctl.core.control import follower_law
from fleetctl.core.fleet import FleetBrain, FleetPlan, FormationChange
from fleetctl.core.geometry import relative_state, wrap_angle
from fleetctl.core.interfaces import RangeScan
from fleetctl.core.prediction import predict_leader
from fleetctl.scenario import Scenario
from sim_backend.contacts import ContactMonitor
from sim_backend.vehicle import FleetPhysics
from sim_backend.world import World

ScanFn = Callable[[float, np.ndarray, np.random.Generator], Mapping[int, RangeScan]]
UntilFn = Callable[[float, np.ndarray, FleetPlan], bool]  # (t, true poses, plan) -> stop now (e.g. a MissionMonitor)


@dataclass
class SimResult:
    scenario: Scenario
    seed: int
    t: np.ndarray  # (K,)
    pose: np.ndarray  # (K, n, 3) true axle poses
    v: np.ndarray  # (K, n) actual speeds
    w: np.ndarray
    leader_of: np.ndarray  # (K, n)
    slots: np.ndarray  # (K, n, 2) slot targets
    target_slots: np.ndarray  # (K, n, 2) slots of the formation the fleet is changing to
    lx: np.ndarray  # (K, n) true relative state to own leader (NaN for leaders)
    ly: np.ndarray
    e_theta: np.ndarray
    in_transition: np.ndarray  # (K,) bool
    telemetry: dict[str, np.ndarray]
    contacts: ContactMonitor
    changes: list[FormationChange]
    events: list[dict]
    wall_time_s: float
    stale_commands: int = 0
    formation: list[str] = field(default_factory=list)

    @property
    def slot_error(self) -> np.ndarray:
        """(K, n) true slot error of followers, NaN for leaders."""
        return np.hypot(self.slots[..., 0] - self.lx, self.slots[..., 1] - self.ly)


class LockstepSim:
    def __init__(self, scenario: Scenario, brain: FleetBrain, seed: int, scan_fn: ScanFn | None = None):
        self.sc = scenario
        self.brain = brain
        self.seed = seed
        self.scan_fn = scan_fn
        self.rng = np.random.default_rng(seed)
        poses = scenario.initial_poses(np.random.default_rng([seed, 1]))
        n = len(poses)
        v0 = np.zeros(n)
        v0[0] = scenario.fleet.leader_speed_mps
        self.physics = FleetPhysics(poses, scenario.vehicle.actuator, v0=v0)
        self.world = World(scenario.world)
        veh = scenario.vehicle
        self.contacts = ContactMonitor(n, veh.width_m, veh.length_m, self.world)

    def run(self, progress: Callable[[float], None] | None = None, until: UntilFn | None = None) -> SimResult:
        """Run to ``sim.duration_s``, or until ``until(t, true poses, plan)``
        returns True after a control tick is recorded (mission complete)."""
        sc, ph = self.sc, self.physics
        sim = sc.sim
        n = ph.n
        tc = sim.control_period_s
        substeps = int(round(tc / sim.physics_dt_s))
        dt = tc / substeps
        ticks = int(math.floor(sim.duration_s / tc + 1e-9)) + 1
        delay_ticks = int(math.ceil(sim.command_latency_s / tc - 1e-9))
        limits = sc.vehicle.limits
        d = limits.guide_offset_m

        rec_pose = np.empty((ticks, n, 3))
        rec_v = np.empty((ticks, n))
        rec_w = np.empty((ticks, n))
        rec_leader = np.empty((ticks, n), dtype=int)
        rec_slots = np.empty((ticks, n, 2))
        rec_target = np.empty((ticks, n, 2))
        rec_trans = np.zeros(ticks, dtype=bool)
        telemetry: dict[str, list[float]] = {}
        changes: list[FormationChange] = []
        formations: list[str] = []
        events: list[dict] = []
        # broadcast history: the state every vehicle sent at each tick (stamp = tick time)
        sent = np.full((ticks, n, 5), np.nan)
        stale = 0
        noisy = sim.pose_noise_m > 0.0 or sim.heading_noise_rad > 0.0
        speeds = np.empty((n, 2))
        last_leader_of = None
        wall0 = time.perf_counter()
        last_progress = -1.0

        for k in range(ticks):
            t = k * tc
            truth = ph.pose  # physics replaces, never mutates, its pose array
            est = truth.copy() if noisy else truth
            if sim.pose_noise_m > 0.0:
                est[:, :2] += self.rng.normal(0.0, sim.pose_noise_m, (n, 2))
            if sim.heading_noise_rad > 0.0:
                est[:, 2] = wrap_angle(est[:, 2] + self.rng.normal(0.0, sim.heading_noise_rad, n))
            speeds[:, 0] = ph.v
            speeds[:, 1] = ph.w
            scans = self.scan_fn(t, truth, self.rng) if self.scan_fn is not None else {}
            plan = self.brain.plan(t, est, speeds, scans)
            changes.extend(plan.changes)
            formations.append(plan.formation)
            for key, val in plan.telemetry.items():
                telemetry.setdefault(key, [math.nan] * k).append(float(val))
            for key in telemetry:
                if len(telemetry[key]) <= k:
                    telemetry[key].append(math.nan)

            if plan.leader_of is not last_leader_of:  # brains hand out a new array when roles change
                last_leader_of = plan.leader_of
                leader_of = np.asarray(plan.leader_of)
                followers = np.flatnonzero(leader_of >= 0)
            for i, (v_cmd, w_cmd) in plan.leader_cmd.items():
                v_cmd = min(max(v_cmd, limits.v_min_mps), limits.v_max_mps)
                w_cmd = min(max(w_cmd, -limits.w_max_radps), limits.w_max_radps)
                ph.command(i, v_cmd, w_cmd)
            sent[k, :, 0:3] = est
            sent[k, :, 3] = ph.v
            sent[k, :, 4] = ph.w

            if len(followers):
                src = k - delay_ticks
                if src < 0:
                    ph.command(followers, 0.0, 0.0)  # nothing has arrived yet
                    stale += len(followers)
                else:
                    msg = sent[src, leader_of[followers]]  # (nf, 5)
                    lpose, lv, lw = msg[:, 0:3], msg[:, 3], msg[:, 4]
                    if sim.latency_compensation and delay_ticks > 0:
                        lpose = predict_leader(lpose, lv, lw, src * tc, t, max_age_s=1.0)
                    rate = plan.slot_rate[followers] if plan.in_transition else None  # zero outside changes
                    out = follower_law(est[followers], lpose, lv, lw, plan.slots[followers], sc.controller, limits, rate)
                    ph.command(followers, out.v, out.w)

            rec_pose[k] = truth
            rec_v[k] = ph.v
            rec_w[k] = ph.w
            rec_leader[k] = leader_of
            rec_slots[k] = plan.slots
            rec_target[k] = plan.target_slots
            rec_trans[k] = plan.in_transition

            if until is not None and until(t, truth, plan):  # early stop: tick k is the last
                ticks = k + 1
            if k == ticks - 1:
                self.contacts.check(t, ph.pose)
                break
            for j in range(substeps):
                self.contacts.check(t + j * dt, ph.pose)
                ph.step(dt)
            if progress is not None and (k / ticks - last_progress) >= 0.01:
                last_progress = k / ticks
                progress(last_progress)

        wall = time.perf_counter() - wall0
        if progress is not None:
            progress(1.0)
        if ticks < len(rec_pose):  # stopped early: keep the recorded ticks only
            rec_pose, rec_v, rec_w, rec_leader = rec_pose[:ticks], rec_v[:ticks], rec_w[:ticks], rec_leader[:ticks]
            rec_slots, rec_target, rec_trans = rec_slots[:ticks], rec_target[:ticks], rec_trans[:ticks]
        lx, ly, eth = _relative_to_leaders(rec_pose, rec_leader, d)
        events.extend(self.contacts.events)
        events.sort(key=lambda e: e["t"])
        return SimResult(
            scenario=sc,
            seed=self.seed,
            t=np.arange(ticks) * tc,
            pose=rec_pose,
            v=rec_v,
            w=rec_w,
            leader_of=rec_leader,
            slots=rec_slots,
            target_slots=rec_target,
            lx=lx,
            ly=ly,
            e_theta=eth,
            in_transition=rec_trans,
            telemetry={k: np.asarray(v) for k, v in telemetry.items()},
            contacts=self.contacts,
            changes=changes,
            events=events,
            wall_time_s=wall,
            stale_commands=stale,
            formation=formations,
        )


def _relative_to_leaders(pose: np.ndarray, leader_of: np.ndarray, d: float):
    K, n, _ = pose.shape
    idx = np.where(leader_of < 0, np.arange(n)[None, :], leader_of)
    lead_pose = np.take_along_axis(pose, idx[..., None].repeat(3, axis=-1), axis=1)
    lx, ly, eth = relative_state(pose, lead_pose, d)
    mask = leader_of < 0
    for arr in (lx, ly, eth):
        arr[mask] = np.nan
    return lx, ly, eth
