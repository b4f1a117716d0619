"""The vehicle program: one class that every harness runs.

A :class:`VehicleNode` wires the core (a :class:`FollowerController`, and on
the fleet's decision-maker a :class:`FleetBrain`), a transport (:class:`Bus`)
and a driver (:class:`MotionDriver` + :class:`PoseSource`, and a
:class:`RangeSource` where the vehicle has a scanner).  ``fleetctl sim`` runs
it through the in-process bus and the ``sim`` driver on a virtual clock,
``fleetctl vehicle`` on a vehicle computer over Zenoh with the MAVLink or CAN
driver: what the lockstep Monte Carlo verifies is what drives.

Each control tick has two halves, which the lockstep harness calls in two
passes over the fleet and :meth:`tick` calls back to back:

* :meth:`publish_state`: read the own pose and publish a :class:`VehicleState`
  (stamped with the pose's own stamp, so a follower predicts over exactly
  its age; no fresh pose, no state, and the followers' watchdog stops them);
* :meth:`act`: by role,

  - the *decision-maker* (the fleet leader) builds the fleet's poses from
    the states it received, takes its own scan and the reports of its
    sub-fleet leaders, asks the brain for a plan, commands its own driver and
    publishes to every vehicle its :class:`FormationCommand` (whom to follow,
    where; on change and every ``formation_period_s``, since a late joiner
    must learn its slot) and to each sub-fleet leader a :class:`PilotOrder`
    (formation, spacing, side, footprint, the along-road gap to close);
  - a *sub-fleet leader* (after a split) senses the road with its own
    scanner and steers itself with a :class:`SubFleetPilot` on that order,
    and reports its lane and factors back (:class:`PilotReport`);
  - a *follower* steps its controller against its leader's newest state.

  Anything stale (leader state or order older than 300 ms, own pose older
  than ``own_pose_timeout_s``) means ``driver.stop()``.  Leaders publish their
  scans too, for recorders and status tools.

Payload callbacks run on the transport's threads, the ticks on the control
loop's; one lock guards what both touch, and nothing received can raise into
either: every payload is decoded and checked, every rejection counted.
Subscriptions change (a new leader after a split) on the tick's thread only.

Clocks: ``clock`` must be the clock the pose source stamps with, and the
other vehicles' stamps are compared against it; across vehicles that is a
synchronised clock (chrony/PTP), on one machine ``time.monotonic``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable

import numpy as np

from fleetctl.core.control import VehicleLimits
from fleetctl.core.fleet import VEHICLE_FACTORS, FleetBrain, FleetPlan, FormationChange, Takeover
from fleetctl.core.follower import FollowerCommand, FollowerController
from fleetctl.core.interfaces import HealthState, MotionDriver, PoseEstimate, PoseSource, RangeScan, RangeSource
from fleetctl.core.messages import (
    HEALTH_CODE, STAMP_FIELD, FormationCommand, Message, MessageError, PilotOrder, PilotReport, ScanMessage, VehicleState, decode,
    encode_formation, encode_order, encode_report, encode_scan, encode_state_fields,
)
from fleetctl.core.pilot import SubFleetPilot
from fleetctl.core.prediction import predict_leader_one
from fleetctl.core.wrecks import WreckGuard, WreckHold
from fleetctl.node.authority import Authority
from fleetctl.transport.base import Bus, Subscription
from fleetctl.transport.keys import FleetKeys

log = logging.getLogger(__name__)

_CAN_MOVE = (HealthState.OK, HealthState.DEGRADED)
_NOT_WATCHING = (None, False)  # VehicleNode._watching of a vehicle that watches no decision-maker
STOP = FollowerCommand(0.0, 0.0, stale=True, saturated=False)


@dataclass(frozen=True)
class NodeTimings:
    own_pose_timeout_s: float = 0.5  # an own pose older than this is no pose
    order_timeout_s: float = 0.3  # a sub-fleet leader's watchdog on the decision-maker's orders, as the followers' 300 ms
    fleet_state_timeout_s: float = 0.5  # the decision-maker treats older vehicle states as unknown (NaN)
    formation_period_s: float = 0.5  # FormationCommand repeated this often without a change
    health_period_s: float = 0.2  # the driver's health in the published state is this fresh
    leader_lease_s: float = 0.5  # the decision-maker silent this long: its successor takes over
    max_clock_skew_s: float = 0.25  # a message stamped further ahead of our clock is refused


class VehicleNode:
    def __init__(
        self,
        vehicle_id: int,
        fleet_size: int,
        driver: MotionDriver,
        pose: PoseSource,
        bus: Bus,
        keys: FleetKeys,
        controller: FollowerController,
        limits: VehicleLimits,
        *,
        brain: FleetBrain | None = None,
        ranges: RangeSource | None = None,
        decision_maker: int = 0,
        pilot_factory: Callable[[], SubFleetPilot] | None = None,
        brain_factory: Callable[[Takeover], FleetBrain] | None = None,
        clock: Callable[[], float] = time.monotonic,
        timings: NodeTimings = NodeTimings(),
        predict_own_pose: bool = True,
        decoder: Callable[[bytes], Message] = decode,
        wreck_guard: WreckGuard | None = None,
    ):
        if not 0 <= vehicle_id < fleet_size:
            raise ValueError(f"vehicle id {vehicle_id} outside the fleet of {fleet_size}")
        if (brain is not None) != (vehicle_id == decision_maker):
            raise ValueError("the brain runs on the decision-maker, and only there")
        self.vehicle_id = vehicle_id
        self.fleet_size = fleet_size
        self.driver = driver
        self.pose_source = pose
        self.ranges = ranges
        self.bus = bus
        self.keys = keys
        self.controller = controller
        self.limits = limits
        self.brain = brain
        self.authority = Authority(vehicle_id, decision_maker, timings.leader_lease_s, fleet_size)
        self.pilot_factory = pilot_factory
        self.brain_factory = brain_factory  # what this vehicle decides with if it takes over
        self.events: list[dict] = []  # watchdog stops and resumes, leader loss and election
        # called (on the transport's thread) when a new state of the leader is accepted: a real-time
        # harness wakes its RateLoop with it, so a follower acts on its leader's state as it arrives
        self.on_new_leader_state: Callable[[], None] | None = None
        self.pilot: SubFleetPilot | None = None  # while this vehicle leads a sub-fleet
        self.clock = clock
        self.timings = timings
        self.predict_own_pose = predict_own_pose
        self._decoder = decoder  # messages.decode, or one shared by a fleet on one bus (messages.DecodeOnce)
        self.counters: Counter[str] = Counter()
        self.leader_id = vehicle_id if brain is not None else decision_maker  # whom this vehicle follows (itself: leads)
        self.last_command: tuple[float, float] = (0.0, 0.0)
        self.last_plan: FleetPlan | None = None
        self.last_plan_epoch = 0  # the epoch last_plan was made in
        self.route_start_s: float | None = None
        self._lock = threading.Lock()
        self._raw_pose: PoseEstimate | None = None  # as the pose source stamped it: what goes on the wire
        self._pose: PoseEstimate | None = None  # predicted to "now": what the control law uses
        self._seq: Counter[str] = Counter()
        self._last_state_stamp = -math.inf
        self._last_scan_stamp = -math.inf
        self._last_formation_stamp = -math.inf
        self._states: dict[int, VehicleState] = {}
        self._reports: dict[int, PilotReport] = {}
        self._order: PilotOrder | None = None
        self._last_pilot_s: float | None = None
        self._published: tuple | None = None  # (leader_of, slots, slot_rate, in_transition) of the plan last sent
        self._next_formation_s = -math.inf
        self._wanted_leader = self.leader_id
        self._health_code = HEALTH_CODE["connecting"]
        self._next_health_s = -math.inf
        self._subs: list[Subscription] = []
        self._dm_subs: list[Subscription] = []  # what only the decision-maker listens to
        self._watch_sub: Subscription | None = None  # the successor's ear on the decision-maker
        self._state_key = keys.state(vehicle_id)  # built once: published every tick
        self._formation_keys = [keys.formation(i) for i in range(fleet_size)]
        self._unknown_poses = np.full((fleet_size, 3), np.nan)  # the decision-maker's fleet view before any state
        self._unknown_speeds = np.full((fleet_size, 2), np.nan)
        self._leader_sub: Subscription | None = None
        self._mission_clock: tuple[float, float] | None = None  # (mission t, stamp) of the newest formation
        self._formation_name = ""
        self._stopped_why: str | None = None  # why the watchdog holds this vehicle, None while it drives
        self._commanded = False
        self._watching: tuple[int | None, bool] = (None, False)  # (whose heartbeat the successor watches, whether the whole fleet's)
        self._lost: set[int] = set()  # decision-makers this vehicle replaced
        self._withheld = False  # a takeover is being withheld for want of a quorum
        # on the decision-maker: stop short of a silent vehicle in someone's path
        self._wreck_hold = WreckHold(wreck_guard, limits.guide_offset_m) if wreck_guard is not None else None

    # ------------------------------------------------------------ lifecycle
    def start(self) -> "VehicleNode":
        """Subscribe to what this vehicle's role needs."""
        b, k = self.bus, self.keys
        self._subs += [b.subscribe(k.formation(self.vehicle_id), self.on_formation_payload), b.subscribe(k.order(self.vehicle_id), self.on_order_payload)]
        if self.brain is not None:
            self._listen_as_decision_maker()
            self.leader_id = self._wanted_leader = self.vehicle_id
        else:
            self._follow(self.leader_id)
        return self

    def close(self) -> None:
        for sub in self._subs + self._dm_subs + [s for s in (self._leader_sub, self._watch_sub) if s]:
            sub.close()
        self._subs, self._dm_subs, self._leader_sub, self._watch_sub = [], [], None, None

    @property
    def decision_maker(self) -> int:
        return self.authority.decision_maker

    def _listen_as_decision_maker(self) -> None:
        b, k = self.bus, self.keys
        if getattr(self.brain, "needs_fleet_state", True):  # a scripted route steers by the clock alone
            self._dm_subs.append(b.subscribe(k.states, self.on_state_payload))
        self._dm_subs.append(b.subscribe(k.reports, self.on_report_payload))

    @property
    def leads(self) -> bool:
        return self.leader_id == self.vehicle_id

    # ------------------------------------------------------------ transport side
    def on_state_payload(self, payload: bytes) -> None:
        """Any vehicle's state (the decision-maker's view of the fleet)."""
        self._keep_newest(self._decode(payload, VehicleState, "state"), self._states, "state")

    def on_leader_payload(self, payload: bytes) -> None:
        msg = self._decode(payload, VehicleState, "leader")
        if msg is None:
            return
        with self._lock:
            if msg.sender != self.leader_id:
                self.counters["leader_other_sender"] += 1
                return
            before = self.controller.rejected_out_of_order
            self.controller.on_leader_state(msg)
            late = self.controller.rejected_out_of_order != before
            self.counters["leader_out_of_order" if late else "leader_accepted"] += 1
        if not late and self.on_new_leader_state is not None:
            self.on_new_leader_state()

    def on_formation_payload(self, payload: bytes) -> None:
        msg = self._decode(payload, FormationCommand, "formation")
        if msg is None:
            return
        if msg.vehicle != self.vehicle_id:
            self._count("formation_other_vehicle")
            return
        with self._lock:
            if not self.authority.judge(msg.sender, msg.epoch, self.counters, "formation"):
                return
            if msg.stamp_s <= self._last_formation_stamp:
                self.counters["formation_out_of_order"] += 1
                return
            self._last_formation_stamp = msg.stamp_s
            self._wanted_leader = msg.leader
            self._mission_clock = (msg.mission_t_s, msg.stamp_s)
            self._formation_name = msg.formation
            self.controller.on_slot(msg)
            self.counters["formation_accepted"] += 1
        self.authority.name_successor(msg.successor, msg.stamp_s)

    def on_order_payload(self, payload: bytes) -> None:
        msg = self._decode(payload, PilotOrder, "order")
        if msg is None:
            return
        if msg.vehicle != self.vehicle_id:
            self._count("order_other_vehicle")
            return
        with self._lock:
            if not self.authority.judge(msg.sender, msg.epoch, self.counters, "order"):
                return
            if self._order is not None and msg.stamp_s <= self._order.stamp_s:
                self.counters["order_out_of_order"] += 1
                return
            self._order = msg
            self.counters["order_accepted"] += 1

    def on_report_payload(self, payload: bytes) -> None:
        """A sub-fleet leader's report, for the decision-maker's brain."""
        self._keep_newest(self._decode(payload, PilotReport, "report"), self._reports, "report")

    def _keep_newest(self, msg, store: dict, what: str) -> None:
        """Keep ``msg`` as its sender's newest in ``store`` (not our own, not an unknown vehicle, not older)."""
        if msg is None:
            return
        sender, stamp = msg[0], msg[STAMP_FIELD]  # msg.sender, msg.stamp_s without the class lookups (states: every tick)
        if sender == self.vehicle_id:
            return
        if sender >= self.fleet_size:
            self._count(f"{what}_unknown_vehicle")
            return
        with self._lock:
            old = store.get(sender)
            if old is not None and stamp <= old[STAMP_FIELD]:
                self.counters[f"{what}_out_of_order"] += 1
                return
            store[sender] = msg
            self.counters[f"{what}_accepted"] += 1

    def _decode(self, payload: bytes, kind: type, what: str):
        try:
            msg = self._decoder(payload)
        except MessageError as exc:
            self._reject(f"{what}_bad_{exc.field.split('[')[0].split('.')[0]}", str(exc))
            return None
        except Exception as exc:  # not bytes at all, or a codec bug: still never raise
            self._reject(f"{what}_undecodable", repr(exc))
            return None
        if not isinstance(msg, kind):
            self._reject(f"{what}_wrong_type", type(msg).__name__)
            return None
        if msg[STAMP_FIELD] > self.clock() + self.timings.max_clock_skew_s:  # msg.stamp_s, without the class lookup
            # from the future: a forged or a wrong clock; kept, it would outrank every true message after it
            self._reject(f"{what}_future_stamp", f"{msg.stamp_s - self.clock():.3f} s ahead")
            return None
        return msg

    # ------------------------------------------------------------ control side
    def tick(self) -> tuple[float, float]:
        """One control tick (real time): publish the own state, then act."""
        now = self.clock()
        self.publish_state(now)
        return self.act(now)

    def publish_state(self, now: float | None = None) -> None:
        now = self.clock() if now is None else now
        self.counters["ticks"] += 1
        pose = self._raw_pose = self._read_pose(now)
        if pose is None:
            self._pose = None
            return
        stamp, x, y, theta, v, w = pose  # unpacked: a named tuple's attributes are each a lookup on its class
        # a pose stamped now needs no prediction (the lockstep sim driver's, every tick): _predicted would return it as it is
        self._pose = pose if now <= stamp else self._predicted(pose, now)
        if stamp <= self._last_state_stamp:
            return
        self._last_state_stamp = stamp
        if not math.isfinite(v):
            v = self.last_command[0]
        if not math.isfinite(w):
            w = self.last_command[1]
        if now >= self._next_health_s:  # health is polled at a few Hz: a driver's is not free to build
            self._health_code = HEALTH_CODE[self.driver.health().state.value]
            self._next_health_s = now + self.timings.health_period_s
        # the VehicleState's fields encoded as they are: a message built only to be taken apart costs about as much as the encoding
        payload = encode_state_fields(self.vehicle_id, self._next_seq("state"), stamp, x, y, theta, v, w,
                                      self.leader_id, self._health_code, self.authority.epoch)
        self.bus.publish(self._state_key, payload)

    def act(self, now: float | None = None) -> tuple[float, float]:
        """Decide and command by role, with the pose :meth:`publish_state` read. Returns (v, w)."""
        now = self.clock() if now is None else now
        self._settle_roles(now)
        if self._wanted_leader != self.leader_id:
            self._follow(self._wanted_leader)
        if self.brain is not None:
            v, w = self._decide(now)
        elif self.leader_id == self.vehicle_id:  # self.leads, without the property's call
            v, w = self._pilot(now)
        else:
            v, w = self._follow_leader(now)
        self.last_command = (v, w)
        return v, w

    # -- leader loss: who decides
    def _settle_roles(self, now: float) -> None:
        """Step down for a successor's higher epoch; take over when this is the
        successor and the decision-maker fell silent; keep the successor's ear on it."""
        me, authority = self.vehicle_id, self.authority
        successor = authority.successor == me and self.brain is None  # every tick: the cheap tests first
        if not successor and self._watching == _NOT_WATCHING and (self.brain is None or authority.decision_maker == me):
            self._withheld = False  # what the rest would do for a vehicle with nothing to settle and nobody to watch (most, most ticks)
            return
        if self.brain is not None and authority.decision_maker != me:
            self._step_down(now)
        elif successor and authority.lost(now):
            if authority.has_quorum(now):
                self._take_over(now)
                successor = False
            else:
                self._withhold_takeover(now)
        else:
            self._withheld = False
        watch = authority.decision_maker if successor else None
        # the decision-maker's state is the heartbeat; once it has been quiet for half
        # the lease, every vehicle's (the quorum, and where everyone is at a takeover).
        # Listening to the whole fleet all the time cost the successor a decode of
        # every state of every tick (over a third of formation-keeping's lockstep time)
        wide = watch is not None and authority.silent_for(now) > 0.5 * self.timings.leader_lease_s
        if (watch, wide) != self._watching:
            if self._watch_sub is not None:
                self._watch_sub.close()
            key = None if watch is None else self.keys.states if wide else self.keys.state(watch)
            self._watch_sub = self.bus.subscribe(key, self.on_watched_payload) if key is not None else None
            self._watching = (watch, wide)

    def on_watched_payload(self, payload: bytes) -> None:
        """A vehicle's state, on the decision-maker's successor."""
        msg = self._decode(payload, VehicleState, "watch")
        if msg is not None:
            self.authority.heard(msg.sender, msg.epoch, msg.stamp_s)
            self._keep_newest(msg, self._states, "state")  # a successor knows where everyone is the moment it takes over

    def _withhold_takeover(self, now: float) -> None:
        """The decision-maker is silent, but so is most of the fleet: this vehicle is the one cut off."""
        if not self._withheld:  # one event per silence
            self._withheld = True
            heard = self.authority.heard_count(now)
            self._event(now, "takeover-withheld", f"vehicle {self.decision_maker} silent, but this vehicle hears only {heard} of the "
                        f"other {self.fleet_size - 2} vehicles", vehicle=self.vehicle_id)
        self.counters["takeover_no_quorum"] += 1

    def _take_over(self, now: float) -> None:
        if self.brain_factory is None:
            self.counters["takeover_impossible"] += 1  # named successor, but this program has no brain to decide with
            return
        with self._lock:
            clock, formation = self._mission_clock, self._formation_name
        mission_t = clock[0] + (now - clock[1]) if clock is not None else 0.0
        pilot = self.pilot if self.leads else None  # a sub-fleet leader's own view of its channel goes on
        brain = self.brain_factory(Takeover(self.vehicle_id, self.decision_maker, mission_t, formation, self.authority.leaders(), pilot))
        if brain is None:
            if not self.counters["takeover_impossible"]:
                self._event(now, "leader-lost", f"vehicle {self.decision_maker} silent; no takeover in formation {formation!r}",
                            vehicle=self.decision_maker)
            self.counters["takeover_impossible"] += 1  # the fleet stays stopped on its watchdogs: safe
            return
        silent = self.authority.silent_for(now)
        previous, epoch = self.authority.take_over()
        self._lost.add(previous)
        self._event(now, "leader-lost", f"vehicle {previous} silent for {silent:.2f} s", vehicle=previous)
        self.brain = brain
        self.route_start_s = now - mission_t  # the mission goes on where it was
        self._published, self._next_formation_s = None, -math.inf
        self._listen_as_decision_maker()
        self._wanted_leader = self.vehicle_id
        self._event(now, "leader-elected", f"epoch {epoch}, {mission_t:.2f} s into the mission")

    def _step_down(self, now: float) -> None:
        """A successor leads a higher epoch: this vehicle follows its word from now on."""
        self.brain = None
        for sub in self._dm_subs:
            sub.close()
        self._dm_subs = []
        self.route_start_s = None
        self._event(now, "stepped-down", f"vehicle {self.decision_maker} leads epoch {self.authority.epoch}")

    def _successor(self, now: float) -> int:
        """The lowest-id vehicle heard within the lease, a sub-fleet leader while
        split (it has a sub-fleet to resume the split from; any but the lost
        ones, for a brain that hears none)."""
        me = self.vehicle_id
        if self._dm_subs and getattr(self.brain, "needs_fleet_state", True):
            horizon = now - self.timings.leader_lease_s
            with self._lock:
                heard = sorted(i for i, st in self._states.items() if st.stamp_s >= horizon and i != me)
            plan = self.last_plan
            leading = [i for i in heard if plan is not None and plan.leader_of[i] < 0]
            return (leading or heard or [me])[0]
        return next((i for i in range(self.fleet_size) if i != me and i not in self._lost), me)

    def _event(self, now: float, kind: str, detail: str, vehicle: int | None = None) -> None:
        self.events.append({"t": round(now, 3), "kind": kind, "vehicle": self.vehicle_id if vehicle is None else vehicle, "detail": detail})
        log.info("vehicle %d: %s (%s)", self.vehicle_id, kind, detail)

    def stop_motion(self) -> None:
        """Best-effort zero command (the loop's on_error / on_exit)."""
        self.driver.stop()
        self.last_command = (0.0, 0.0)

    def _command(self, v: float, w: float, now: float) -> tuple[float, float]:
        if self._stopped_why is not None:
            if self._commanded:
                self._event(now, "watchdog-resume", f"after: {self._stopped_why}")
            self._stopped_why = None
        self._commanded = True
        lim = self.limits
        # min(max(v, lo), hi) by comparisons (the same for every v, NaN included): every vehicle commands every tick
        v = lim.v_min_mps if v < lim.v_min_mps else lim.v_max_mps if v > lim.v_max_mps else v
        w = -lim.w_max_radps if w < -lim.w_max_radps else lim.w_max_radps if w > lim.w_max_radps else w
        self.driver.command(v, w, now)
        self.counters["commands"] += 1
        return v, w

    def _stop(self, why: str, now: float | None = None, reason: str = "") -> tuple[float, float]:
        """Command zero; with a ``reason``, a watchdog stop: an event when it interrupts driving."""
        self.counters[f"stops_{why}"] += 1
        self.driver.stop()
        if reason and self._stopped_why is None and self._commanded:
            self._event(self.clock() if now is None else now, "watchdog-stop", reason)
        if reason:
            self._stopped_why = reason
        return 0.0, 0.0

    # -- the decision-maker
    def _decide(self, now: float) -> tuple[float, float]:
        if self.route_start_s is None and self.driver.health().state in _CAN_MOVE:
            self.route_start_s = now  # a route run on while the autopilot armed would start mid-route
        t = 0.0 if self.route_start_s is None else now - self.route_start_s
        epoch = self.last_plan_epoch = self.authority.epoch  # read once: a successor's command may raise it meanwhile
        poses, speeds, scans, reports = self._fleet_view(now)
        plan = self.last_plan = self.brain.plan(t, poses, speeds, scans, reports)
        for change in plan.changes:
            if change.kind == "promote":
                self._promotion_events(now, change)
        pose = self._pose
        if self.route_start_s is None:
            v, w = self._stop("waiting_driver")
        elif pose is None:
            v, w = self._stop("no_pose")
        elif self._held_for_wreck(now, poses, speeds):
            v, w = self._stop("wreck")
            plan = self.last_plan = self._wreck_hold.frozen(plan, poses)
        else:
            v, w = self._command(*plan.leader_cmd.get(self.vehicle_id, (0.0, 0.0)), now)
        for i, order in plan.orders.items():
            try:
                payload = encode_order(PilotOrder(self.vehicle_id, self._next_seq("order"), now, i, order, epoch))
            except MessageError as exc:  # a brain bug (a long formation name): counted, not fatal
                self._reject("order_unencodable", str(exc))
                continue
            self.bus.publish(self.keys.order(i), payload)
        self._publish_formation(plan, now, t, epoch)
        return v, w

    def _promotion_events(self, now: float, change: FormationChange) -> None:
        """A survivor leads a silent sub-fleet leader's sub-fleet: who was lost (unless
        it was the decision-maker this vehicle took over from: told already), who leads."""
        silent, new = (int(change.factors[k]) for k in VEHICLE_FACTORS)
        if silent not in self._lost:
            with self._lock:
                last = self._states.get(silent)
            quiet = f"{now - last.stamp_s:.2f} s" if last is not None else "since this vehicle listens"
            self._event(now, "leader-lost", f"sub-fleet leader {silent} silent for {quiet}", vehicle=silent)
        self._event(now, "leader-elected", f"leads the sub-fleet of silent leader {silent} (epoch {self.authority.epoch})", vehicle=new)

    def _held_for_wreck(self, now: float, poses: np.ndarray, speeds: np.ndarray) -> bool:
        """Hold the fleet while a silent vehicle stands in someone's path (:class:`WreckHold`)."""
        hold = self._wreck_hold
        if hold is None:
            return False
        if not self._states and not hold.holding:
            return False  # nobody heard, so nobody silent, and no hold: update() would find no hazard and give no event
        horizon = now - self.timings.leader_lease_s
        with self._lock:
            wrecks = {i: (st.x, st.y) for i, st in self._states.items() if st.stamp_s < horizon}
        if not wrecks and not hold.holding:
            return False  # nobody silent and no hold: the same
        for kind, vehicle, detail in hold.update(poses, speeds, wrecks):
            self._event(now, kind, detail, vehicle=vehicle)
        return hold.holding

    def _fleet_view(self, now: float) -> tuple[np.ndarray, np.ndarray, dict[int, RangeScan], dict]:
        poses = self._unknown_poses.copy()  # a copy of a NaN template: np.full costs four times as much, every tick
        speeds = self._unknown_speeds.copy()
        horizon = now - self.timings.fleet_state_timeout_s
        with self._lock:
            states = [s for s in self._states.values() if s.stamp_s >= horizon]
            reports = {m.sender: m.report for m in self._reports.values() if m.stamp_s >= horizon}
        for s in states:
            sender, _, _, x, y, theta, v, w, _, _, _ = s  # every field unpacked: a named tuple's attributes are class lookups
            poses[sender] = (x, y, theta)
            speeds[sender] = (v, w)
        pose = self._raw_pose
        if pose is not None:
            _, x, y, theta, v, w = pose
            poses[self.vehicle_id] = (x, y, theta)
            speeds[self.vehicle_id] = (v, w)
        own = self._new_own_scan()
        if own is None:
            return poses, speeds, {}, reports
        self._publish_scan(own)
        return poses, speeds, {self.vehicle_id: own}, reports

    def _publish_formation(self, plan: FleetPlan, now: float, mission_t: float, epoch: int) -> None:
        # brains hand out new arrays when roles or slots change (FleetPlan's contract): identity first, values second
        current = (plan.leader_of, plan.slots, plan.slot_rate, plan.in_transition)
        last = self._published
        # spelled out, not all() over a generator: ten times cheaper, and the decision-maker asks every tick
        same = last is not None and current[0] is last[0] and current[1] is last[1] and current[2] is last[2] and current[3] is last[3]
        if not same and last is not None:
            same = current[3] == last[3] and all(np.array_equal(a, b) for a, b in zip(current[:3], last[:3]))
        if same and now < self._next_formation_s:
            return
        leader_of = np.where(plan.leader_of < 0, np.arange(len(plan.leader_of)), plan.leader_of)
        rates = plan.slot_rate if plan.in_transition else np.zeros_like(plan.slot_rate)
        if not (np.isfinite(plan.slots).all() and np.isfinite(rates).all()):
            self.counters["formation_not_finite"] += 1  # a slot from an unknown pose: send nothing rather than garbage
            return
        seq, successor = self._next_seq("formation"), self._successor(now)
        self.authority.name_successor(successor, now)
        for i in range(len(leader_of)):
            msg = FormationCommand(self.vehicle_id, seq, now, i, int(leader_of[i]), float(plan.slots[i, 0]), float(plan.slots[i, 1]),
                                   float(rates[i, 0]), float(rates[i, 1]), plan.formation, plan.in_transition, successor, mission_t, epoch,
                                   plan.held)
            try:
                payload = encode_formation(msg)
            except MessageError as exc:  # a brain bug (a long formation name): counted, not fatal
                self._reject("formation_unencodable", str(exc))
                return
            self.bus.publish(self._formation_keys[i], payload)
        self._published = current
        self._next_formation_s = now + self.timings.formation_period_s
        self.counters["formations_published"] += 1

    # -- a sub-fleet leader
    def _pilot(self, now: float) -> tuple[float, float]:
        """Sense with the own scanner and steer by the decision-maker's order; report back."""
        if self.pilot is None:
            if self.pilot_factory is None:
                return self._stop("no_pilot")  # told to lead, but this program has no decision layer
            self.pilot, self._last_pilot_s = self.pilot_factory(), None
        with self._lock:
            msg = self._order
        raw, pose = self._raw_pose, self._pose
        if pose is None or raw is None:
            return self._stop("no_pose", now, "no fresh own pose")
        if msg is None or now - msg.stamp_s > self.timings.order_timeout_s:
            age = "none yet" if msg is None else f"{now - msg.stamp_s:.2f} s old"
            return self._stop("stale_order", now, f"order from vehicle {self.decision_maker}: {age}")
        order = msg.order
        footprint = (order.w_l, order.w_r)
        scan = self._new_own_scan()
        own = np.array([raw.x, raw.y, raw.theta])
        if scan is not None:
            self.pilot.sense(scan, own, footprint, order.side, order.n_pref, order.fit_m)
            self._publish_scan(scan)
        dt = 0.0 if self._last_pilot_s is None else now - self._last_pilot_s
        self._last_pilot_s = now
        v, w = self.pilot.command(own, (raw.v, raw.w), dt, footprint, order.spacing, order.gap_m)
        report = PilotReport(self.vehicle_id, self._next_seq("report"), now, self.pilot.report(), self.authority.epoch)
        self.bus.publish(self.keys.report(self.vehicle_id), encode_report(report))
        return self._command(v, w, now)

    def _publish_scan(self, scan: RangeScan) -> None:
        """A leader's scans on the bus: for recorders and status tools."""
        msg = ScanMessage(self.vehicle_id, self._next_seq("scan"), scan.stamp_s, scan.first_bearing_rad, scan.increment_rad,
                          scan.min_range_m, scan.max_range_m, tuple(np.asarray(scan.ranges_m, dtype=float).tolist()))
        try:
            self.bus.publish(self.keys.scan(self.vehicle_id), encode_scan(msg))
        except MessageError as exc:  # a scanner with more sectors than the protocol carries
            self._reject("scan_unencodable", str(exc))

    def _new_own_scan(self) -> RangeScan | None:
        scan = self.ranges.scan() if self.ranges is not None else None
        if scan is None or scan.stamp_s <= self._last_scan_stamp:
            return None
        self._last_scan_stamp = scan.stamp_s
        return scan

    # -- a follower
    def _follow_leader(self, now: float) -> tuple[float, float]:
        own = self._pose
        with self._lock:
            cmd = STOP if own is None else self.controller.step(now, own)
        v, w, stale, saturated = cmd  # unpacked: a named tuple's attributes are class lookups
        if stale:
            if own is None:
                return self._stop("no_pose", now, "no fresh own pose")
            return self._stop("stale", now, self._stale_reason(now))
        counters = self.counters
        if saturated or "saturated" not in counters:  # adding 0 to a count there changes nothing (and a Counter's write is slow)
            counters["saturated"] += saturated  # 0 + False is the int 0
        return self._command(v, w, now)

    def _stale_reason(self, now: float) -> str:
        lead, slot = self.controller.leader, self.controller.slot
        if slot is None:
            return "no slot from the decision-maker"
        if lead is None:
            return f"no state from leader {self.leader_id}"
        return f"leader {self.leader_id} state {now - lead.stamp_s:.2f} s old"

    def _follow(self, leader: int) -> None:
        """Listen to ``leader``'s state (or to nobody's: this vehicle now leads)."""
        if self._leader_sub is not None:
            self._leader_sub.close()
            self._leader_sub = None
        with self._lock:
            self.leader_id = self._wanted_leader = leader
            self.controller.new_leader()  # the old leader's state and trail are no reference for the new slot
        self.pilot = None  # a new role: a new pilot if it leads (orders are judged by their age)
        if leader != self.vehicle_id:
            self._leader_sub = self.bus.subscribe(self.keys.state(leader), self.on_leader_payload)
        self.counters["leader_changes"] += 1

    def _read_pose(self, now: float) -> PoseEstimate | None:
        p = self.pose_source.pose()
        if p is None:
            return None
        stamp, x, y, theta, _, _ = p
        if now - stamp > self.timings.own_pose_timeout_s:
            return None
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(theta)):
            self.counters["pose_invalid"] += 1
            return None
        return p

    def _predicted(self, p: PoseEstimate | None, now: float) -> PoseEstimate | None:
        if p is None:
            return None
        if self.predict_own_pose and now > p.stamp_s and math.isfinite(p.v) and math.isfinite(p.w):
            # The pose is as old as the telemetry period (100 ms at 10 Hz): predicting it
            # to "now" removes the bias a stale own pose puts into the slot error, as the
            # controller already does for the leader's state.
            x, y, th = predict_leader_one((p.x, p.y, p.theta), p.v, p.w, p.stamp_s, now, self.timings.own_pose_timeout_s)
            return PoseEstimate(now, x, y, th, p.v, p.w)
        return p

    # ------------------------------------------------------------ counters
    def _next_seq(self, stream: str) -> int:
        seq = self._seq[stream] = (self._seq[stream] + 1) & 0xFFFFFFFF
        return seq

    def _count(self, name: str) -> None:
        with self._lock:
            self.counters[name] += 1

    def _reject(self, name: str, detail: str = "") -> None:
        with self._lock:
            self.counters[name] += 1
            n = self.counters[name]
        if n == 1 or n % 1000 == 0:
            log.warning("vehicle %d: rejected payload (%s) %s [%d so far]", self.vehicle_id, name, detail, n)
