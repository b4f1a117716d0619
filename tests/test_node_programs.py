"""Leader and follower nodes on a fake clock with recording drivers: payload
validation, the 300 ms watchdog, slot selection, what the leader publishes,
and the loop's survival of a failing tick.  The wire between them is the real
codec (the publish callable hands the leader's bytes to the follower)."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from fleetctl.core.control import ControllerGains, VehicleLimits
from fleetctl.core.follower import FollowerController
from fleetctl.core.interfaces import Health, HealthState, PoseEstimate
from fleetctl.core.messages import (FormationCommand, LeaderState, Slot, decode, encode_formation,
                                    encode_leader_state)
from fleetctl.core.route import ScriptedRoute
from fleetctl.node.follower import FollowerNode
from fleetctl.node.leader import LeaderNode
from fleetctl.node.loop import RateLoop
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


def _follower(clock, vid=1, pose=(-0.5, -5.0, 0.0), **kw):
    veh = FakeVehicle(clock, pose, v=1.0, w=0.0)
    ctl = FollowerController(ControllerGains(), VehicleLimits(), leader_timeout_s=0.3)
    return FollowerNode(ctl, veh, veh, clock, vehicle_id=vid, **kw), veh


def _state(clock, sender=0, seq=1, dt=0.0):
    return encode_leader_state(LeaderState(sender, seq, clock() + dt, 0.0, 0.0, 0.0, 1.0, 0.0))


def _formation(leader=0, slots=((1, 0.0, -5.0), (2, 0.0, 5.0))):
    return encode_formation(FormationCommand(leader, 1, 0.0, leader, "base", tuple(Slot(*s) for s in slots)))


def test_follower_drives_with_state_and_slot_and_stops_when_the_leader_goes_quiet():
    clock = Clock()
    node, veh = _follower(clock)
    node.tick()
    assert veh.stops == 1 and node.counters["stops_stale"] == 1  # nothing heard yet
    node.on_formation_payload(_formation())
    node.on_leader_payload(_state(clock))
    cmd = node.tick()
    assert not cmd.stale and cmd.v > 0.5 and veh.commands[-1] == (cmd.v, cmd.w)
    assert node.controller.slot == Slot(1, 0.0, -5.0)
    clock.t += 0.25
    assert not node.tick().stale  # within the 300 ms watchdog
    clock.t += 0.1
    assert node.tick().stale and veh.stops == 2
    assert node.counters["leader_accepted"] == 1 and node.counters["formation_accepted"] == 1


@pytest.mark.parametrize(
    "payload, counter",
    [
        (b"", "leader_bad_length"),
        (b"XX" + bytes(60), "leader_bad_magic"),
        (b"\xff" * 9000, "leader_oversized"),
        (None, "leader_undecodable"),
        (_formation(), "leader_wrong_type"),
    ],
)
def test_follower_counts_every_bad_leader_payload_and_never_raises(payload, counter):
    clock = Clock()
    node, veh = _follower(clock)
    node.on_formation_payload(_formation())
    node.on_leader_payload(payload)
    assert node.counters[counter] == 1
    assert node.tick().stale and veh.commands == []


def test_follower_rejects_corrupt_fields_and_foreign_or_old_states():
    clock = Clock()
    node, _ = _follower(clock)
    good = _state(clock, seq=2)
    nan_x = bytearray(good)
    nan_x[18:26] = np.float64(np.nan).tobytes()  # header 10 + stamp 8: x
    node.on_leader_payload(bytes(nan_x))
    node.on_leader_payload(_state(clock, sender=7))
    node.on_leader_payload(good)
    node.on_leader_payload(_state(clock, seq=1, dt=-0.05))  # older stamp arriving late
    c = node.counters
    assert (c["leader_bad_x"], c["leader_other_sender"], c["leader_accepted"], c["leader_out_of_order"]) == (1, 1, 1, 1)


def test_follower_takes_only_its_own_slot_from_its_own_leader():
    clock = Clock()
    node, veh = _follower(clock, vid=2)
    node.on_formation_payload(_formation(leader=3))
    assert node.controller.slot is None and node.counters["formation_other_leader"] == 1
    node.on_formation_payload(_formation())
    assert node.controller.slot == Slot(2, 0.0, 5.0)
    node.on_formation_payload(_formation(slots=((1, 0.0, -5.0),)))  # our slot withdrawn: hold still
    node.on_leader_payload(_state(clock))
    assert node.controller.slot is None and node.tick().stale
    node.on_formation_payload(_formation()[:-3])
    assert node.counters["formation_bad_slots"] == 1


def test_follower_stops_without_a_fresh_own_pose():
    clock = Clock()
    node, veh = _follower(clock)
    node.on_formation_payload(_formation())
    node.on_leader_payload(_state(clock))
    veh.stamp = clock.t - 0.6
    assert node.tick().stale and node.counters["stops_no_pose"] == 1
    veh.xyz = None
    assert node.tick().stale and node.counters["stops_no_pose"] == 2


def test_own_pose_is_predicted_to_now():
    clock = Clock()
    lagging, veh = _follower(clock)
    exact, _ = _follower(clock, pose=(-0.4, -5.0, 0.0))  # where the lagging one really is now
    for node in (lagging, exact):
        node.on_formation_payload(_formation())
        node.on_leader_payload(_state(clock))
    veh.stamp = clock.t - 0.1  # 0.1 s old at 1 m/s: 0.1 m behind the truth
    assert lagging.tick().v == pytest.approx(exact.tick().v, abs=1e-9)


def _route():
    return ScriptedRoute([(10.0, 1.0, 0.0), (10.0, 0.8, 0.04)], 0.0, 1.0, np.array([[0.0, -5.0], [0.0, 5.0]]))


def test_leader_waits_for_its_driver_then_drives_the_route_and_publishes():
    clock = Clock()
    veh = FakeVehicle(clock, (20.0, 20.0, 0.0), v=0.9, w=0.01)
    veh.state = HealthState.CONNECTING
    sent: list[tuple[str, bytes]] = []
    leader = LeaderNode(_route(), veh, veh, lambda k, b: sent.append((k, b)), keys=KEYS, clock=clock)
    assert leader.tick() == (0.0, 0.0) and veh.stops == 1 and leader.route_start_s is None
    veh.state = HealthState.OK
    clock.t += 0.05
    assert leader.tick() == (1.0, 0.0) and leader.route_start_s == clock.t
    clock.t += 10.5
    assert leader.tick() == pytest.approx((0.8, 0.04))
    states = [decode(b) for k, b in sent if k == KEYS.leader_state]
    forms = [decode(b) for k, b in sent if k == KEYS.formation]
    assert [s.seq for s in states] == [1, 2, 3]
    assert (states[-1].x, states[-1].v, states[-1].w) == (20.0, 0.9, 0.01)  # measured speeds
    assert len(forms) == 2  # once at start, again after formation_period_s
    assert [(s.follower, s.ly) for s in forms[0].slots] == [(1, -5.0), (2, 5.0)]


def test_leader_publishes_commanded_speeds_without_measured_ones_and_never_repeats_a_pose():
    clock = Clock()
    veh = FakeVehicle(clock, (0.0, 0.0, 0.0))
    veh.stamp = clock.t
    sent = []
    leader = LeaderNode(_route(), veh, veh, lambda k, b: sent.append(decode(b)), keys=KEYS, clock=clock)
    leader.tick()
    clock.t += 0.05
    leader.tick()  # same pose stamp: nothing new to say
    states = [m for m in sent if isinstance(m, LeaderState)]
    assert len(states) == 1 and (states[0].v, states[0].w) == (1.0, 0.0)
    clock.t += 0.6  # the pose is now stale: the leader stops itself and says nothing
    assert leader.tick() == (0.0, 0.0) and leader.counters["stops_no_pose"] == 1
    assert len([m for m in sent if isinstance(m, LeaderState)]) == 1


def test_leader_to_follower_through_the_codec():
    clock = Clock()
    lveh = FakeVehicle(clock, (0.0, 0.0, 0.0), v=1.0, w=0.0)
    follower, fveh = _follower(clock, vid=1)
    route = {KEYS.leader_state: follower.on_leader_payload, KEYS.formation: follower.on_formation_payload}
    leader = LeaderNode(_route(), lveh, lveh, lambda k, b: route[k](b), keys=KEYS, clock=clock)
    leader.tick()
    cmd = follower.tick()
    assert not cmd.stale and cmd.v > 0.0 and follower.controller.slot.ly == -5.0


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
