"""The vehicle program on a fake clock with recording drivers, over the
in-process bus and the real codec: payload validation, the 300 ms watchdogs,
roles (decision-maker, follower, sub-fleet leader after a split), what the
decision-maker publishes, and the loop's survival of a failing tick."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from fleetctl.core.control import ControllerGains, VehicleLimits
from fleetctl.core.fleet import FleetPlan
from fleetctl.core.follower import FollowerController
from fleetctl.core.interfaces import Health, HealthState, PoseEstimate, RangeScan
from fleetctl.core.decision_settings import PAPER_GEOMETRY, DecisionSettings
from fleetctl.core.frenet import Route
from fleetctl.core.messages import (
    FormationCommand, PilotOrder, VehicleState, decode, encode_formation, encode_order, encode_vehicle_state,
)
from fleetctl.core.pilot import SubFleetOrder, SubFleetPilot
from fleetctl.core.route import ScriptedRoute
from fleetctl.node.loop import WAKE_FALLBACK, WAKE_MIN_GAP, RateLoop
from fleetctl.node.vehicle import VehicleNode
from fleetctl.transport.inproc import InProcBus
from fleetctl.transport.keys import FleetKeys

KEYS = FleetKeys("t")


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class FakeVehicle:
    """MotionDriver + PoseSource that records what it was told."""

    name = "fake"

    def __init__(self, clock, pose=(0.0, 0.0, 0.0), v=math.nan, w=math.nan):
        self.clock, self.xyz, self.vw = clock, pose, (v, w)
        self.state = HealthState.OK
        self.commands: list[tuple[float, float]] = []
        self.stops = 0
        self.stamp: float | None = None  # None: stamped "now"

    def command(self, v, w, stamp_s):
        self.commands.append((v, w))

    def stop(self):
        self.stops += 1

    def health(self):
        return Health(self.state)

    def close(self):
        pass

    def pose(self):
        if self.xyz is None:
            return None
        return PoseEstimate(self.clock() if self.stamp is None else self.stamp, *self.xyz, *self.vw)


    def scan(self):
        return getattr(self, "next_scan", None)


def _node(clock, bus, vid, n=3, pose=(-0.5, -5.0, 0.0), brain=None, v=1.0):
    veh = FakeVehicle(clock, pose, v=v, w=0.0)
    ctl = FollowerController(ControllerGains(), VehicleLimits(), leader_timeout_s=0.3)
    node = VehicleNode(vid, n, veh, veh, bus, KEYS, ctl, VehicleLimits(), brain=brain, ranges=veh, clock=clock)
    return node.start(), veh


def _follower(clock, vid=1, **kw):
    bus = InProcBus()
    node, veh = _node(clock, bus, vid, **kw)
    return node, veh, bus


def _state(clock, sender=0, seq=1, dt=0.0, x=0.0):
    return encode_vehicle_state(VehicleState(sender, seq, clock() + dt, x, 0.0, 0.0, 1.0, 0.0, leader=sender))


def _formation(clock, vehicle=1, leader=0, ly=-5.0, sender=0, dt=0.0):
    return encode_formation(FormationCommand(sender, 1, clock() + dt, vehicle, leader, 0.0, ly, formation="base"))


def _send(bus, clock, key, payload):
    bus.publish(key, payload)
    bus.deliver(clock())


def test_follower_drives_with_state_and_slot_and_stops_when_the_leader_goes_quiet():
    clock = Clock()
    node, veh, bus = _follower(clock)
    node.tick()
    assert veh.stops == 1 and node.counters["stops_stale"] == 1  # nothing heard yet
    _send(bus, clock, KEYS.formation(1), _formation(clock))
    _send(bus, clock, KEYS.state(0), _state(clock))
    v, w = node.tick()
    assert v > 0.5 and veh.commands[-1] == (v, w)
    assert (node.controller.slot.lx, node.controller.slot.ly) == (0.0, -5.0)
    clock.t += 0.25
    assert node.tick() != (0.0, 0.0)  # within the 300 ms watchdog
    clock.t += 0.1
    assert node.tick() == (0.0, 0.0) and veh.stops == 2
    assert node.counters["leader_accepted"] == 1 and node.counters["formation_accepted"] == 1


@pytest.mark.parametrize(
    "payload, counter",
    [
        (b"", "leader_bad_length"),
        (b"XX" + bytes(60), "leader_bad_magic"),
        (b"\xff" * 9000, "leader_bad_length"),
        (None, "leader_undecodable"),
    ],
)
def test_follower_counts_every_bad_leader_payload_and_never_raises(payload, counter):
    clock = Clock()
    node, veh, bus = _follower(clock)
    _send(bus, clock, KEYS.formation(1), _formation(clock))
    node.on_leader_payload(payload)
    assert node.counters[counter] == 1
    assert node.tick() == (0.0, 0.0) and veh.commands == []


def test_follower_rejects_wrong_types_corrupt_fields_and_foreign_or_old_states():
    clock = Clock()
    node, _, bus = _follower(clock)
    wakes = []
    node.on_new_leader_state = lambda: wakes.append(node.controller.leader.seq)  # the real-time loop's wake
    good = _state(clock, seq=2)
    nan_x = bytearray(good)
    nan_x[22:30] = np.float64(np.nan).tobytes()  # header 22: x
    for payload in (bytes(nan_x), _state(clock, sender=2), good, _state(clock, seq=1, dt=-0.05), _formation(clock)):
        node.on_leader_payload(payload)
    c = node.counters
    assert (c["leader_bad_x"], c["leader_other_sender"], c["leader_accepted"], c["leader_out_of_order"], c["leader_wrong_type"]) == (1, 1, 1, 1, 1)
    assert wakes == [2]  # woken by the accepted state alone, after the controller has it


def test_follower_takes_its_slot_only_from_the_decision_maker_and_in_order():
    clock = Clock()
    node, _, bus = _follower(clock, vid=2)
    _send(bus, clock, KEYS.formation(2), _formation(clock, vehicle=2, sender=1))
    assert node.controller.slot is None and node.counters["formation_other_sender"] == 1
    _send(bus, clock, KEYS.formation(2), _formation(clock, vehicle=1))  # someone else's slot on our key
    assert node.controller.slot is None and node.counters["formation_other_vehicle"] == 1
    _send(bus, clock, KEYS.formation(2), _formation(clock, vehicle=2, ly=5.0))
    _send(bus, clock, KEYS.formation(2), _formation(clock, vehicle=2, ly=9.0, dt=-1.0))  # late
    assert node.controller.slot.ly == 5.0 and node.counters["formation_out_of_order"] == 1
    node.on_formation_payload(_formation(clock, vehicle=2)[:-3])
    assert node.counters["formation_bad_length"] == 1


def test_follower_stops_without_a_fresh_own_pose():
    clock = Clock()
    node, veh, bus = _follower(clock)
    _send(bus, clock, KEYS.formation(1), _formation(clock))
    _send(bus, clock, KEYS.state(0), _state(clock))
    veh.stamp = clock.t - 0.6
    assert node.tick() == (0.0, 0.0) and node.counters["stops_no_pose"] == 1
    veh.xyz = None
    assert node.tick() == (0.0, 0.0) and node.counters["stops_no_pose"] == 2


def test_own_pose_is_predicted_to_now_but_published_as_measured():
    clock = Clock()
    bus = InProcBus()
    lagging, veh = _node(clock, bus, 1)
    exact, _ = _node(clock, bus, 2, pose=(-0.4, -5.0, 0.0))  # where the lagging one really is now
    _send(bus, clock, KEYS.formation(1), _formation(clock))
    _send(bus, clock, KEYS.formation(2), _formation(clock, vehicle=2))
    _send(bus, clock, KEYS.state(0), _state(clock))
    veh.stamp = clock.t - 0.1  # 0.1 s old at 1 m/s: 0.1 m behind the truth
    sent = []
    bus.subscribe(KEYS.state(1), sent.append)
    assert lagging.tick()[0] == pytest.approx(exact.tick()[0], abs=1e-9)
    bus.deliver(clock())
    assert decode(sent[0]).stamp_s == clock.t - 0.1 and decode(sent[0]).x == -0.5


def _route():
    return ScriptedRoute([(10.0, 1.0, 0.0), (10.0, 0.8, 0.04)], 0.0, 1.0, np.array([[0.0, -5.0], [0.0, 5.0]]))


def _tap(bus, key_expr):
    got = []
    bus.subscribe(key_expr, lambda b: got.append(decode(b)))
    return got


def test_decision_maker_waits_for_its_driver_then_drives_the_route_and_publishes():
    clock = Clock()
    bus = InProcBus()
    leader, veh = _node(clock, bus, 0, pose=(20.0, 20.0, 0.0), brain=_route(), v=0.9)
    veh.vw = (0.9, 0.01)
    states, forms = _tap(bus, KEYS.states), _tap(bus, "fleet/t/vehicle/*/formation")
    veh.state = HealthState.CONNECTING
    assert leader.tick() == (0.0, 0.0) and veh.stops == 1 and leader.route_start_s is None
    veh.state = HealthState.OK
    clock.t += 0.25  # past the health poll period
    assert leader.tick() == (1.0, 0.0) and leader.route_start_s == clock.t
    clock.t += 10.5
    assert leader.tick() == pytest.approx((0.8, 0.04))
    bus.deliver(clock())
    assert [s.seq for s in states] == [1, 2, 3]
    assert (states[-1].x, states[-1].v, states[-1].w, states[-1].leads) == (20.0, 0.9, 0.01, True)  # measured speeds
    assert states[0].health == 0 and states[-1].health == 1  # connecting, then ok
    by_tick = sorted({f.seq for f in forms})
    assert len(by_tick) == 2  # at start, and again after formation_period_s: late joiners learn their slot
    first = [f for f in forms if f.seq == by_tick[0]]
    assert [(f.vehicle, f.leader, f.ly) for f in first] == [(0, 0, 0.0), (1, 0, -5.0), (2, 0, 5.0)]


def test_decision_maker_never_repeats_a_pose_and_stops_itself_without_one():
    clock = Clock()
    bus = InProcBus()
    leader, veh = _node(clock, bus, 0, pose=(0.0, 0.0, 0.0), brain=_route(), v=math.nan)
    veh.vw = (math.nan, math.nan)
    veh.stamp = clock.t
    states = _tap(bus, KEYS.states)
    leader.tick()
    clock.t += 0.05
    leader.tick()  # same pose stamp: nothing new to say
    bus.deliver(clock())
    assert len(states) == 1
    clock.t += 0.6  # the pose is now stale: the leader stops itself and says nothing
    assert leader.tick() == (0.0, 0.0) and leader.counters["stops_no_pose"] == 1
    bus.deliver(clock())
    assert len(states) == 1


class SplitBrain:
    """Vehicle 1 leads a sub-fleet (vehicle 2 follows it), piloting itself on an order."""

    needs_fleet_state = True

    def __init__(self):
        self.leader_of = np.array([-1, -1, 1])
        self.slots = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, -4.0]])
        self.seen = []

    def plan(self, t, poses, speeds, scans, reports):
        self.seen.append((poses.copy(), dict(scans), dict(reports)))
        order = SubFleetOrder("split", 4.0, "right", 1.0, 5.0, -5.0, 0.0, 7.0)
        return FleetPlan(self.leader_of, self.slots, np.zeros_like(self.slots), self.slots, {0: (1.0, 0.0)}, {1: order}, "split")


def _pilot():
    return SubFleetPilot(Route([(-10.0, 0.0), (200.0, 0.0)]), DecisionSettings(), PAPER_GEOMETRY)


def test_after_a_split_the_sub_fleet_leader_pilots_itself_from_its_own_scan_and_reports_back():
    clock = Clock()
    bus = InProcBus()
    brain = SplitBrain()
    lead, _ = _node(clock, bus, 0, pose=(0.0, 0.0, 0.0), brain=brain)
    sub, sub_veh = _node(clock, bus, 1, pose=(-0.5, -5.0, 0.0))
    sub.pilot_factory = _pilot
    fol, fol_veh = _node(clock, bus, 2, pose=(-0.5, -9.0, 0.0))
    scans = _tap(bus, "fleet/t/vehicle/*/scan")
    nodes = (lead, sub, fol)

    def tick():
        clock.t += 0.05
        # a road 20 m wide around the route: returns at +/-10 m abeam, nothing elsewhere
        bearings = np.radians(np.arange(-180, 180, 5))
        ranges = np.where(np.abs(np.abs(bearings) - np.pi / 2) < 0.05, 5.0, np.nan)
        sub_veh.next_scan = RangeScan(clock.t, -math.pi, math.radians(5), ranges, 0.1, 60.0)
        for node in nodes:
            node.publish_state(clock())
        bus.deliver(clock())
        out = [node.act(clock()) for node in nodes]
        bus.deliver(clock())
        return out

    tick()
    out = tick()
    assert sub.leads and sub.pilot is not None and fol.leader_id == 1
    assert out[1][0] > 0.0 and sub.counters["order_accepted"] >= 1  # its own steering, on the order
    for _ in range(3):
        tick()
    assert fol_veh.commands and fol.counters["leader_accepted"] >= 1  # steering by vehicle 1's state now
    poses, _, reports = brain.seen[-1]
    assert poses[1, 1] == -5.0 and poses[2, 1] == -9.0  # the fleet's states reached the brain
    assert 1 in reports and math.isfinite(reports[1].n)  # and the sub-fleet leader's reports
    assert scans and scans[-1].sender == 1  # leaders publish their scans for recorders
    lead.close()  # the decision-maker goes silent: the sub-fleet leader's order watchdog stops it
    clock.t += 0.31
    sub.publish_state(clock())
    bus.deliver(clock())
    assert sub.act(clock()) == (0.0, 0.0) and sub.counters["stops_stale_order"] == 1


def test_orders_for_another_vehicle_or_from_another_sender_are_refused():
    clock = Clock()
    node, _, bus = _follower(clock)
    node.pilot_factory = _pilot
    order = SubFleetOrder("split", 4.0, None, 1.0, 1.0, 0.0, 0.0, 3.0)
    _send(bus, clock, KEYS.order(1), encode_order(PilotOrder(2, 1, clock(), 1, order)))
    _send(bus, clock, KEYS.order(1), encode_order(PilotOrder(0, 1, clock(), 2, order)))
    assert node.counters["order_other_sender"] == 1 and node.counters["order_other_vehicle"] == 1
    _send(bus, clock, KEYS.formation(1), _formation(clock, leader=1))  # now it leads, with no order yet
    node.publish_state()
    assert node.act() == (0.0, 0.0) and node.counters["stops_stale_order"] == 1


def test_a_vehicle_told_to_lead_without_a_decision_layer_stops():
    clock = Clock()
    node, veh, bus = _follower(clock)
    _send(bus, clock, KEYS.formation(1), _formation(clock, leader=1))
    node.publish_state()
    assert node.act() == (0.0, 0.0) and node.counters["stops_no_pilot"] == 1 and veh.commands == []


def test_loop_survives_a_failing_tick_and_stops_cleanly():
    calls, errors, exits = [], [], threading.Event()

    def tick():
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("boom")

    loop = RateLoop(tick, 200.0, on_error=lambda: errors.append(1), on_exit=exits.set, name="t").start()
    end = threading.Event()
    for _ in range(200):
        if len(calls) >= 5:
            break
        end.wait(0.01)
    loop.stop()
    assert len(calls) >= 5 and errors == [1] and loop.counters["tick_errors"] == 1
    assert exits.is_set() and not loop.running
    with pytest.raises(ValueError):
        RateLoop(tick, 0.0)


def test_a_woken_loop_ticks_early_but_never_within_the_minimum_gap_and_then_keeps_the_wakers_phase():
    """RateLoop.wake (a follower's new leader state): the held wake fires once the
    minimum gap is up, and the next tick of the loop's own clock comes a fallback
    later.  Only lower bounds on the intervals: a loaded machine delays, never hastens."""
    stamps: list[float] = []
    loop = RateLoop(lambda: stamps.append(time.monotonic()), 2.0, name="t")  # period 0.5 s
    loop.start()
    end = time.monotonic() + 5.0
    while not stamps and time.monotonic() < end:
        time.sleep(0.001)
    loop.wake()  # right after the first tick: too soon, held for 0.8 periods
    while len(stamps) < 3 and time.monotonic() < end:
        time.sleep(0.01)
    loop.stop()
    assert len(stamps) >= 3
    period = loop.period_s
    assert stamps[1] - stamps[0] >= WAKE_MIN_GAP * period - 1e-3
    assert loop.counters["woken_ticks"] >= 1  # the second tick was the wake's, not the 0.5 s clock's
    assert stamps[2] - stamps[1] >= WAKE_FALLBACK * period - 1e-3  # not 0.5 s after the first: re-phased to the wake
