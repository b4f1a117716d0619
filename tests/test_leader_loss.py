"""Leader loss: epochs, successors, watchdogs, and the attacks of issue 8 that
reach a vehicle program (forged, future-stamped, replayed, returning-leader
messages), on the real codec and the in-process bus; then whole lockstep runs
with kill / freeze / drop-link faults."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fleetctl.cli import main
from fleetctl.core.messages import FormationCommand, VehicleState, encode_formation, encode_vehicle_state
from fleetctl.faults import Fault, parse_fault
from fleetctl.metrics import compute_metrics
from fleetctl.missions import mission_monitor
from fleetctl.runner import simulate
from fleetctl.scenario import load_scenario
from fleetctl.settings import SettingsError
from test_node_programs import KEYS, Clock, _follower, _formation, _send, _state


def _cmd(clock, sender=0, epoch=0, leader=0, successor=1, dt=0.0, vehicle=1):
    return encode_formation(FormationCommand(sender, 1, clock() + dt, vehicle, leader, 0.0, -5.0, successor=successor, mission_t_s=12.0, epoch=epoch))


def test_a_future_stamped_state_is_refused_and_the_watchdog_still_fires():
    """The attack that took a follower over for good: one forged state an hour ahead."""
    clock = Clock()
    node, veh, bus = _follower(clock)
    _send(bus, clock, KEYS.formation(1), _formation(clock))
    _send(bus, clock, KEYS.state(0), encode_vehicle_state(VehicleState(0, 10**6, clock() + 3600.0, 300.0, 0.0, 0.0, 2.0, 0.0)))
    assert node.counters["leader_future_stamp"] == 1
    _send(bus, clock, KEYS.state(0), _state(clock))  # the real leader's next state is still taken
    assert node.counters["leader_accepted"] == 1 and node.tick()[0] > 0.0
    clock.t += 0.31  # the real leader dies: the watchdog fires as if the forgery never came
    assert node.tick() == (0.0, 0.0)
    assert [e["kind"] for e in node.events] == ["watchdog-stop"] and "0.31 s old" in node.events[0]["detail"]


def test_a_replayed_state_moved_ahead_is_refused():
    clock = Clock()
    node, _, bus = _follower(clock)
    _send(bus, clock, KEYS.formation(1), _formation(clock))
    _send(bus, clock, KEYS.state(0), _state(clock))
    _send(bus, clock, KEYS.state(0), _state(clock, dt=-0.5, x=40.0))  # an old one, 40 m ahead
    assert node.counters["leader_out_of_order"] == 1 and node.controller.leader.x == 0.0


def test_only_the_named_successor_opens_a_new_epoch_and_an_old_leader_is_refused_after():
    clock = Clock()
    node, _, bus = _follower(clock, vid=2)
    _send(bus, clock, KEYS.formation(2), _cmd(clock, vehicle=2, successor=1))  # epoch 0, successor: 1
    assert node.authority.successor == 1
    clock.t += 0.1
    _send(bus, clock, KEYS.formation(2), _cmd(clock, sender=3, epoch=1, leader=3, vehicle=2))  # a forged takeover
    assert node.counters["formation_other_sender"] == 1 and node.decision_maker == 0
    _send(bus, clock, KEYS.formation(2), _cmd(clock, sender=1, epoch=1, leader=1, vehicle=2, successor=2))
    assert node.decision_maker == 1 and node.authority.epoch == 1 and node.counters["epoch_changes"] == 1
    clock.t += 0.1
    _send(bus, clock, KEYS.formation(2), _cmd(clock, sender=0, epoch=0, vehicle=2))  # the old leader returns
    assert node.counters["formation_stale_epoch"] == 1 and node.decision_maker == 1
    node.publish_state()
    node.act()
    assert node.leader_id == 1  # following the new leader's state now


def _fk(duration=40.0):
    sc = load_scenario("formation-keeping")
    return dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, duration_s=duration))


def _run(sc, *faults):
    res = simulate(sc, 0, until=mission_monitor(sc), faults=tuple(parse_fault(f) for f in faults))
    return res, compute_metrics(res)


def _events(res, kind):
    return [e for e in res.events if e["kind"] == kind]


def _completed(m):
    assert m["passed"] and m["mission_completed"] and m["collisions"] == 0, {k: m[k] for k in ("progress", "final_max_slot_error_m", "blocked")}


def test_kill_leader_followers_stop_a_successor_leads_and_the_mission_completes():
    res, m = _run(_fk(), "kill-leader@20")
    _completed(m)
    stops = _events(res, "watchdog-stop")
    assert {e["vehicle"] for e in stops} == {1, 2, 3, 4} and all(20.0 < e["t"] <= 20.3 for e in stops)
    (elected,) = _events(res, "leader-elected")
    assert elected["vehicle"] == 1 and elected["t"] <= 21.0 and "epoch 1" in elected["detail"]
    assert _events(res, "leader-lost")[0]["vehicle"] == 0
    after = res.t > elected["t"] + 1.0  # every follower back within 1 m of its place around the new leader
    err = np.hypot(res.target_slots[..., 0] - res.lx, res.target_slots[..., 1] - res.ly)[after][:, 2:]
    assert np.nanmax(err) <= 1.0
    assert res.lost[-1, 0] and not res.lost[-1, 1:].any()
    moved = np.hypot(*(res.pose[-1, 0, :2] - res.pose[np.searchsorted(res.t, 20.5), 0, :2]))
    assert moved < 0.5  # the dead leader's vehicle stopped on its driver's timeout


@pytest.mark.parametrize("fault", ["freeze:0@20+2", "drop-link:0@20+2"])
def test_a_leader_that_comes_back_steps_down_and_rejoins(fault):
    res, m = _run(_fk(), fault)
    _completed(m)
    assert [e["vehicle"] for e in _events(res, "leader-elected")] == [1]
    (down,) = _events(res, "stepped-down")
    assert down["vehicle"] == 0 and 22.0 <= down["t"] <= 22.5
    assert res.leader_of[-1, 0] == 1  # the old leader follows the new one


def test_a_successor_whose_own_link_is_cut_does_not_take_over():
    """Cut off, the successor hears the decision-maker fall silent, and the rest of the fleet too:
    it stops and waits; a takeover then would be a second leader the moment its link returns."""
    res, m = _run(_fk(), "drop-link:1@20+2")
    _completed(m)
    assert not _events(res, "leader-elected")
    (withheld,) = _events(res, "takeover-withheld")
    assert withheld["vehicle"] == 1 and "hears only 0 of the other 3" in withheld["detail"]
    assert (res.leader_of[-1] == res.leader_of[0]).all()


def test_a_successor_takes_over_only_with_a_majority_of_the_fleet():
    from fleetctl.node.authority import Authority

    def lost_leader(fleet_size, heard):
        a = Authority(1, 0, 0.5, fleet_size)
        a.name_successor(1, 0.0)
        for i in heard:
            a.heard(i, 0, 0.2 if i == 0 else 1.0)  # the decision-maker last heard 0.8 s ago
        assert a.lost(1.0)
        return a.has_quorum(1.0)

    assert not lost_leader(2, [])  # a fleet of two: the follower cannot tell its cut link from a dead leader
    assert lost_leader(3, [2]) and not lost_leader(3, [])
    assert lost_leader(5, [2, 3]) and not lost_leader(5, [2]) and not lost_leader(5, [0, 0])  # the silent leader is no vote


def test_a_follower_that_freezes_rejoins_without_an_election():
    res, m = _run(_fk(), "freeze:3@20+2")
    _completed(m)
    assert not _events(res, "leader-elected")


def test_a_successor_takes_over_the_decision_layer_and_finishes_the_narrowing():
    """The influence-factor brain, rerooted around vehicle 1 in role space: the
    fleet still scales, reshapes, passes and restores, with a hole where the
    dead leader was."""
    res, m = _run(load_scenario("narrowing"), "kill-leader@20")
    _completed(m)
    assert [e["vehicle"] for e in _events(res, "leader-elected")] == [1]
    kinds = [c["kind"] for c in m["formation_changes"]]
    assert "reshape" in kinds and "restore" in kinds and m["final_formation"] == "line_abreast"
    assert m["min_clearance_m"] >= 0.5 and m["final_max_slot_error_m"] <= 0.5
    assert (res.leader_of[-1] == np.array([1, -1, 1, 1, 1])).all()


def _places(library, vehicle_of_role):
    """Every vehicle's place in every formation, in vehicle order, relative to the first vehicle."""
    out = {}
    for f in library.formations:
        rel = np.vstack([np.zeros((1, 2)), f.slots()])  # by role, in the leader's frame
        by_vehicle = rel[np.argsort(vehicle_of_role)]
        out[f.name] = by_vehicle - by_vehicle[0]
    return out


@pytest.mark.parametrize("chain", [(0, 1), (0, 1, 2), (0, 3, 1, 4)])
def test_every_takeover_holds_the_formation_as_it_is(chain):
    """Takeover after takeover, each vehicle keeps its place in every formation (the new leader
    leads from where it is): rerooting the first library around a later successor instead sent
    the deposed leader back to its first place, through its neighbours."""
    from fleetctl.brains import load_library
    from fleetctl.core.roles import succession

    library = load_library("paper", load_scenario("narrowing"))
    before = _places(*succession(library, chain[:-1]))
    after = _places(*succession(library, chain))
    for name, places in after.items():
        assert np.allclose(places, before[name]), name
    assert succession(library, chain)[1][0] == chain[-1]
    with pytest.raises(ValueError):
        succession(library, (0, 1, 1))


@pytest.mark.parametrize("spec", ["kill-leader", "kill:1@5+2", "freeze:1@5", "drop-link:x@5+1", "freeze:1@5+0", "boom@3"])
def test_bad_fault_specs_are_named(spec):
    with pytest.raises(SettingsError, match="--fault"):
        parse_fault(spec)


def test_fault_on_a_vehicle_outside_the_fleet_exits_2(tmp_path, capsys):
    assert main(["sim", "formation-keeping", "--no-plots", "--out", str(tmp_path / "o"), "--fault", "kill:9@3"]) == 2
    assert "--fault" in capsys.readouterr().err and not (tmp_path / "o").exists()
    assert Fault("kill", None, 1.0).label == "kill:leader@1"


def _obstruction(duration=200.0):
    sc = load_scenario("obstruction")  # splits at ~52 s, merges at ~119 s
    return dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, duration_s=duration))


def _first(res, kind, vehicle, after):
    return next(e["t"] for e in res.events if e["kind"] == kind and e["vehicle"] == vehicle and e["t"] >= after)


@pytest.mark.parametrize("fault", ["kill:1@60", "drop-link:1@60+2"])
def test_a_sub_fleet_leader_lost_while_split_is_replaced_and_the_mission_completes(fault):
    """Sub-fleet B's leader (vehicle 1) falls silent past the obstacle: its follower stops
    within 300 ms, the decision-maker makes it B's leader within 1 s, B goes on past the
    obstacle and merges; a leader that comes back rejoins as a follower."""
    res, m = _run(_obstruction(), fault)
    _completed(m)
    assert m["min_clearance_m"] >= 0.5 and m["final_formation"] == "line_abreast"
    assert _first(res, "watchdog-stop", 2, 60.0) - 60.0 <= 0.3
    assert _first(res, "leader-elected", 2, 60.0) - 60.0 <= 1.0
    assert [e["vehicle"] for e in _events(res, "leader-lost")] == [1]
    assert [c["kind"] for c in m["formation_changes"]][:3] == ["split", "promote", "merge"]
    assert res.leader_of[-1].tolist() == [-1, 0, 0, 0, 0]
    if fault.startswith("drop-link"):  # back in touch: a follower in its slot (it is not lost, so it is judged)
        assert not res.lost[-1, 1] and m["final_max_slot_error_m"] <= 0.5


@pytest.mark.parametrize("faults", [("kill-leader@70",), ("kill:1@60", "kill-leader@70")])
def test_a_decision_maker_lost_while_split_is_succeeded_by_a_sub_fleet_leader(faults):
    """The decision-maker names a sub-fleet leader its successor while split: the successor
    resumes the split in role space (its own sub-fleet, and the lost leader's led by a
    survivor), merges past the obstacle and finishes; so does a fleet that lost a
    sub-fleet leader first (the survivor leading its sub-fleet succeeds)."""
    res, m = _run(_obstruction(), *faults)
    _completed(m)
    assert m["min_clearance_m"] >= 0.5 and m["final_formation"] == "line_abreast"
    successor = 1 if len(faults) == 1 else 2
    assert _first(res, "leader-elected", successor, 70.0) - 70.0 <= 1.0
    assert _first(res, "leader-elected", 3, 70.0) - 70.0 <= 1.0  # sub-fleet A (vehicles 0, 3, 4) led by 3
    assert all(_first(res, "watchdog-stop", v, 70.0) - 70.0 <= 0.3 for v in (3, 4))
    assert (res.leader_of[-1] >= 0).sum() == 4 and res.leader_of[-1][successor] == -1


def _split_places(library, vehicle_of_role, name):
    """Every vehicle's place in split ``name`` (each sub-leader where the whole fleet's slots put it,
    each member at its sub-fleet slot from its sub-leader), in vehicle order, relative to vehicle 0."""
    f = library.get(name)
    full = np.vstack([np.zeros((1, 2)), np.stack([f.spec.lx, f.spec.ly], axis=1)])
    places = np.full_like(full, np.nan)
    for sf in f.spec.subfleet:
        places[sf.leader] = full[sf.leader]
        for m, lx, ly in zip(sf.members, sf.lx, sf.ly):
            places[m] = full[sf.leader] + (lx, ly)
    by_vehicle = places[np.argsort(vehicle_of_role)]
    return by_vehicle - by_vehicle[0]


@pytest.mark.parametrize("chain", [(0, 1), (0, 2), (0, 3), (0, 1, 2), (0, 3, 1, 4)])
def test_a_takeover_keeps_every_vehicle_where_it_is_in_a_split(chain):
    """Rerooted around a sub-fleet leader or a member, a split keeps every vehicle's place
    (a member that leads now leads its sub-fleet from where it is), and the new leader leads
    one sub-fleet (the library's rule for splits)."""
    from fleetctl.brains import load_library
    from fleetctl.core.roles import succession

    library = load_library("paper", load_scenario("obstruction"))
    before = _split_places(*succession(library, chain[:-1]), "split_3_2")
    rerooted, vehicle_of_role = succession(library, chain)
    assert np.allclose(_split_places(rerooted, vehicle_of_role, "split_3_2"), before)
    assert any(sf.leader == 0 for sf in rerooted.get("split_3_2").spec.subfleet)


def test_the_fleet_stops_short_of_a_dead_leader_in_a_followers_path():
    """Killed at 115 s, 3 s into the narrowed fleet's restore: the dead leader stands in the lanes
    of followers 2 and 4 behind it, which drove into it (two contacts).  Now the successor
    stops the fleet within their stopping distance and says why; the run ends blocked."""
    sc = load_scenario("narrowing")
    res, m = _run(dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, duration_s=140.0)), "kill-leader@115")
    assert m["collisions"] == 0 and not m["mission_completed"]
    stop = _events(res, "wreck-stop")
    assert len(stop) == 1 and stop[0]["vehicle"] == 0 and "within its stopping distance" in stop[0]["detail"], stop
    assert np.abs(res.v[-1]).max() < 0.05 and m["min_vehicle_distance_m"] > 2.0


@pytest.mark.parametrize("fault", ["kill-leader@44", "kill-leader@118.5"])
def test_a_takeover_mid_change_finishes_it_in_the_librarys_stages(fault):
    """Killed during the reshape to narrowed (44 s) or the restore to line abreast (118.5 s):
    the successor finishes the change staged as the library stages it.  Moving every follower
    straight to its slot, two drove into each other or into the dead leader; at 44 s the
    mission completes."""
    res, m = _run(load_scenario("narrowing"), fault)
    assert m["collisions"] == 0, _events(res, "collision")
    if fault.endswith("@44"):
        _completed(m)
