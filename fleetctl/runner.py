"""Running a scenario in lockstep: the vehicle programs on the simulated fleet.

:func:`simulate` builds, from a scenario, the simulated fleet
(:class:`~sim_backend.lockstep.LockstepWorld`: physics, world, scanners, one
``sim`` driver per vehicle), an in-process bus with the scenario's latency,
and one :class:`~fleetctl.node.vehicle.VehicleNode` per vehicle, the same
program ``fleetctl vehicle`` runs on a vehicle.  Then, every control tick on
one virtual clock: the world senses, every node publishes its state, the bus
delivers what is due, every node acts, the physics advances.

Ground truth (true poses, contacts) comes from the world; what the fleet was
told (roles, slots, formation changes, factors) from the decision-maker's
plan.  :func:`run_once` adds metrics.json, the trajectory CSV and the plots.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from fleetctl.brains import build_brain, build_pilot_factory, build_takeover_factory, wreck_guard
from fleetctl.faults import Fault, FaultSchedule
from fleetctl.core.fleet import FleetBrain, FleetPlan, FormationChange
from fleetctl.core.follower import FollowerController
from fleetctl.core.geometry import relative_state
from fleetctl.core.messages import DecodeOnce
from fleetctl.metrics import compute_metrics
from fleetctl.missions import mission_monitor
from fleetctl.node.vehicle import VehicleNode
from fleetctl.outputs import write_json, write_trajectory
from fleetctl.progress import Progress
from fleetctl.scenario import Scenario
from fleetctl.transport.inproc import InProcBus
from fleetctl.transport.keys import FleetKeys
from sim_backend.contacts import ContactMonitor
from sim_backend.lockstep import LockstepWorld
from sim_backend.range_sensor import RangeSensor
from sim_backend.sim_driver import SimDriverConfig
from sim_backend.world import World

LOCKSTEP_FLEET = "sim"
DECISION_MAKER = 0  # vehicle 0 leads the fleet and runs its brain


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
    lost: np.ndarray | None = None  # (K, n) bool: the vehicle's program is dead (killed by a fault)

    def __post_init__(self) -> None:
        if self.lost is None:
            self.lost = np.zeros(self.pose.shape[:2], dtype=bool)

    @property
    def slot_error(self) -> np.ndarray:
        """(K, n) true slot error of followers against their commanded slots, rigid in
        the leader's frame, NaN for leaders.  A follower of ``slot_frame = "trail"``
        reads a slot behind its leader along the leader's path: on a curve this
        counts the bend as error (the metrics read along the path: metrics.target_slot_error)."""
        return np.hypot(self.slots[..., 0] - self.lx, self.slots[..., 1] - self.ly)


class VirtualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        """The virtual time; the nodes get this bound method (calling an instance costs a slot lookup more)."""
        return self.t

    __call__ = now


def build_world(scenario: Scenario, seed: int) -> LockstepWorld:
    """The simulated fleet of ``scenario``: start poses jittered by ``seed``."""
    sc, veh = scenario, scenario.vehicle
    poses = sc.initial_poses(np.random.default_rng([seed, 1]))
    v0 = np.zeros(len(poses))
    v0[DECISION_MAKER] = sc.fleet.leader_speed_mps
    drivers = SimDriverConfig(
        pose_noise_m=sc.sim.pose_noise_m, heading_noise_rad=sc.sim.heading_noise_rad,
        max_speed_mps=max(veh.v_max_mps, -veh.v_min_mps), max_yaw_rate_radps=veh.w_max_radps,
    )
    return LockstepWorld(
        poses, veh.actuator, World(sc.world), width_m=veh.width_m, length_m=veh.length_m,
        physics_dt_s=sc.sim.physics_dt_s, driver_config=drivers, seed=seed,
        sensor=RangeSensor(sc.sensor) if sc.sensor is not None else None, initial_speeds=v0,
    )


def build_nodes(scenario: Scenario, world: LockstepWorld, bus: InProcBus, brain, clock: Callable[[], float]) -> list[VehicleNode]:
    """One vehicle program per simulated vehicle, each on its own ``sim`` driver
    and its own link to the bus."""
    keys = FleetKeys(LOCKSTEP_FLEET)
    limits = scenario.vehicle.limits
    pilots = build_pilot_factory(scenario)
    successors = build_takeover_factory(scenario)
    decoder = DecodeOnce().decode  # the bus hands a leader's state to each of its followers: decoded once, for all
    guard = wreck_guard(scenario)
    nodes = []
    for i, driver in enumerate(world.drivers):
        controller = FollowerController(scenario.controller, limits, compensate_latency=scenario.sim.latency_compensation,
                                        command_period_s=scenario.sim.control_period_s)
        node = VehicleNode(
            i, world.n, driver, driver, bus.link(f"vehicle-{i}"), keys, controller, limits,
            brain=brain if i == DECISION_MAKER else None, ranges=driver if scenario.sensor is not None else None,
            decision_maker=DECISION_MAKER, pilot_factory=pilots, brain_factory=successors, clock=clock, decoder=decoder,
            wreck_guard=guard,
        )
        nodes.append(node.start())
    return nodes


UntilFn = Callable[[float, np.ndarray, FleetPlan, np.ndarray], bool]  # (t, true poses, plan, lost) -> stop now (a MissionMonitor)


class SimRecorderHooks(Protocol):
    """What :func:`simulate` calls on a recorder (fleetctl.recording.sim_recorder.SimRecorder)."""

    busy_s: float  # wall time spent recording (and pacing), taken out of the run's wall_time_s

    def start(self, scenario: Scenario, seed: int, world: LockstepWorld, bus: InProcBus, clock: VirtualClock) -> None: ...
    def tick(self, k: int, t: float, world: LockstepWorld, plan: FleetPlan, lost: np.ndarray) -> None: ...
    def finish(self, result: SimResult) -> None: ...


def simulate(
    scenario: Scenario,
    seed: int,
    baseline: str | None = None,
    progress: Callable[[float], None] | None = None,
    *,
    brain: FleetBrain | None = None,
    until: UntilFn | None = None,
    faults: tuple[Fault, ...] = (),
    recorder: SimRecorderHooks | None = None,
) -> SimResult:
    """One lockstep run of ``scenario`` with ``seed``: to ``sim.duration_s``, or
    until ``until(t, true poses, plan)`` says stop after a recorded tick (the
    mission is complete).  ``brain`` replaces the scenario's (``baseline`` as
    :func:`~fleetctl.brains.build_brain`); ``faults`` kill, freeze or cut off
    vehicle programs at given times (:mod:`fleetctl.faults`).  ``recorder`` (a
    :class:`fleetctl.recording.sim_recorder.SimRecorder`) sees the run as it goes."""
    sc = scenario
    tc = sc.sim.control_period_s
    ticks = int(math.floor(sc.sim.duration_s / tc + 1e-9)) + 1
    world = build_world(sc, seed)
    bus = InProcBus(latency_s=sc.sim.command_latency_s)
    clock = VirtualClock()
    nodes = build_nodes(sc, world, bus, brain if brain is not None else build_brain(sc, baseline), clock.now)
    schedule = FaultSchedule(faults, nodes)
    n = world.n
    rec = _Recorder(ticks, n)
    if recorder is not None:  # recording hook (fleetctl/recording): taps the bus before the first tick
        recorder.start(sc, seed, world, bus, clock)
    wall0 = time.perf_counter()
    last_progress = -1.0
    plan = None
    for k in range(ticks):
        t = clock.t = k * tc
        schedule.apply(t)
        world.sense(t)
        bus.deliver(t)  # what was sent in earlier ticks' act halves
        running = schedule.running()
        for node in running:
            node.publish_state(t)
        bus.deliver(t)
        for node in running:
            node.act(t)
        plan = schedule.decision_maker_plan() or plan  # between a loss and an election: the last word
        rec.record(k, world, plan, schedule.lost if schedule.killed else None)
        if recorder is not None:  # recording hook
            recorder.tick(k, t, world, plan, schedule.lost)
        if until is not None and until(t, world.physics.pose, plan, schedule.lost):
            rec.truncate(k + 1)
            ticks = k + 1
        if k == ticks - 1:
            world.finish(t)
            break
        world.advance(t, tc)
        if progress is not None and (k / ticks - last_progress) >= 0.01:
            last_progress = k / ticks
            progress(last_progress)
    wall = time.perf_counter() - wall0
    if recorder is not None:  # recording hook: writing the recording (and live pacing) is not simulation time
        wall -= recorder.busy_s
    if progress is not None:
        progress(1.0)
    for node in nodes:
        node.close()
    stale = sum(node.counters["stops_stale"] for node in nodes)
    events = schedule.events + [e for node in nodes for e in node.events]
    result = rec.result(sc, seed, tc, world.contacts, wall, stale, events)
    if recorder is not None:  # recording hook: contacts, events; closes the recording
        recorder.finish(result)
    return result


class _Recorder:
    """Per-tick arrays of the run; telemetry keys may appear late (NaN before)."""

    def __init__(self, ticks: int, n: int):
        self.pose = np.empty((ticks, n, 3))
        self.v = np.empty((ticks, n))
        self.w = np.empty((ticks, n))
        self.leader_of = np.empty((ticks, n), dtype=int)
        self.slots = np.empty((ticks, n, 2))
        self.target_slots = np.empty((ticks, n, 2))
        self.in_transition = np.zeros(ticks, dtype=bool)
        self.lost = np.zeros((ticks, n), dtype=bool)
        self.telemetry: dict[str, list[float]] = {}
        self.changes: list[FormationChange] = []
        self.formation: list[str] = []

    def record(self, k: int, world: LockstepWorld, plan: FleetPlan, lost: np.ndarray | None) -> None:
        """Tick ``k``; ``lost`` None while nobody is lost (the row stays False as allocated)."""
        ph = world.physics
        self.pose[k] = ph.pose
        self.v[k] = ph.v
        self.w[k] = ph.w
        self.leader_of[k] = plan.leader_of
        self.slots[k] = plan.slots
        self.target_slots[k] = plan.target_slots
        self.in_transition[k] = plan.in_transition
        if lost is not None:
            self.lost[k] = lost
        self.changes.extend(plan.changes)
        self.formation.append(plan.formation)
        telemetry = self.telemetry
        if not (telemetry or plan.telemetry):
            return  # no series and nothing new (a scripted route's plans)
        for key, val in plan.telemetry.items():
            series = telemetry.get(key)
            if series is None:  # not setdefault: its default (k NaNs) would be built for every key at every tick
                series = telemetry[key] = [math.nan] * k
            series.append(float(val))
        for series in telemetry.values():
            if len(series) <= k:
                series.append(math.nan)

    def truncate(self, ticks: int) -> None:
        """The run stopped early: keep the recorded ticks only."""
        for name in ("pose", "v", "w", "leader_of", "slots", "target_slots", "in_transition", "lost"):
            setattr(self, name, getattr(self, name)[:ticks])

    def result(self, sc: Scenario, seed: int, tc: float, contacts: ContactMonitor, wall: float, stale: int, events: list[dict]) -> SimResult:
        lx, ly, eth = _relative_to_leaders(self.pose, self.leader_of, sc.vehicle.guide_offset_m)
        events = sorted(contacts.events + events, key=lambda e: e["t"])
        return SimResult(
            scenario=sc, seed=seed, t=np.arange(len(self.pose)) * tc, pose=self.pose, v=self.v, w=self.w,
            leader_of=self.leader_of, slots=self.slots, target_slots=self.target_slots, lx=lx, ly=ly, e_theta=eth, in_transition=self.in_transition,
            telemetry={k: np.asarray(v) for k, v in self.telemetry.items()}, contacts=contacts, changes=self.changes,
            events=events, wall_time_s=wall, stale_commands=stale, formation=self.formation, lost=self.lost,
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


def run_once(scenario: Scenario, seed: int, out: Path | None, plots: bool, progress_label: str | None = None, baseline: str | None = None,
             faults: tuple[Fault, ...] = (), recorder: SimRecorderHooks | None = None) -> dict:
    """:func:`simulate` until the mission is complete (or the time limit), its
    metrics, and (with ``out``) metrics.json, trajectory.csv and plots."""
    result = simulate(scenario, seed, baseline, progress=Progress(progress_label or scenario.name), until=mission_monitor(scenario),
                      faults=faults, recorder=recorder)
    metrics = compute_metrics(result)
    if out is not None:
        write_json(out / "metrics.json", metrics)
        write_trajectory(out / "trajectory.csv", result)
        if plots:
            from fleetctl.plots import write_plots  # matplotlib costs a second to import; only for plots

            write_plots(out, result)
    return metrics
