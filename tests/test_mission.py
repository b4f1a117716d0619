"""Finishing is the measure: a run passes only if the fleet completed its
mission (leaders at the end, base formation at nominal spacing, every
follower in its slot) with no collision."""

import math

import numpy as np
import pytest

from fleetctl.brains import build_brain
from fleetctl.core.fleet import FleetPlan
from fleetctl.core.mission import MissionMonitor, RouteEnd, ScriptEnd, slot_tolerance
from fleetctl.metrics import compute_metrics
from fleetctl.missions import mission_monitor
from fleetctl.scenario import parse_scenario
from fleetctl.runner import simulate

D = 0.5  # guide offset
BASE_LEADER_OF = np.array([-1, 0, 0])
BASE_SLOTS = np.array([[0.0, 0.0], [0.0, -5.0], [0.0, 5.0]])


def fleet_at(x: float, offsets=((0.0, 0.0), (0.0, 0.0))) -> np.ndarray:
    """Leader at (x, 0) heading +x, followers at their base slots plus ``offsets`` (guide points)."""
    poses = [[x, 0.0, 0.0]]
    for (sx, sy), (ox, oy) in zip(BASE_SLOTS[1:], offsets):
        poses.append([x + sx + ox - D, sy + oy, 0.0])  # axle d behind the guide point
    return np.array(poses)


def monitor(**kw) -> MissionMonitor:
    return MissionMonitor(RouteEnd(np.array([[0.0, 0.0], [100.0, 0.0]])), BASE_LEADER_OF, BASE_SLOTS, D, 0.5, **kw)


def drive(mon, xs, dt=0.5, offsets=((0.0, 0.0), (0.0, 0.0)), target=BASE_SLOTS, leader_of=BASE_LEADER_OF, changing=False):
    done = False
    for k, x in enumerate(xs):
        done = mon.observe(mon.last.t + dt if math.isfinite(mon.last.t) else 0.0, fleet_at(x, offsets), leader_of, target, changing)
    return done


def test_tolerance_scales_with_vehicle_size():
    assert slot_tolerance(2.0) == pytest.approx(0.5)
    assert slot_tolerance(1.0) == pytest.approx(0.25)
    assert slot_tolerance(2.0, 6.0) == pytest.approx(1.5)


def test_fleet_in_slot_at_the_end_completes_after_the_hold():
    mon = monitor(hold_s=1.0)
    assert not drive(mon, np.linspace(80.0, 99.0, 20))  # not at the end yet
    assert mon.last.in_base and mon.last.max_slot_error_m == pytest.approx(0.0, abs=1e-9)
    assert 0.8 < mon.last.progress < 1.0
    assert drive(mon, [100.5, 101.0])
    assert mon.completed_at is not None and mon.blocked is None


def test_leader_that_stops_early_never_completes_and_is_reported_blocked():
    mon = monitor(stall_s=10.0)
    drive(mon, np.linspace(0.0, 50.0, 51))
    assert not drive(mon, [50.0] * 60)  # 30 s standing at half way
    assert mon.completed_at is None
    assert mon.last.progress == pytest.approx(0.5)
    assert mon.blocked is not None and mon.blocked["where"]["x"] == pytest.approx(50.0)
    assert "leader 0" in mon.blocked["why"]


def test_a_stall_the_fleet_drives_on_from_is_no_block():
    """blocked is the stall the fleet is in at the end: one that stood 10 s while it
    reshaped, then drove on to 98 % of its mission, was reported blocked at 23 %
    (sweep seed 1, 0159)."""
    mon = monitor(stall_s=10.0)
    drive(mon, np.linspace(0.0, 23.0, 24))
    drive(mon, [23.0] * 30)  # 15 s standing
    assert mon.blocked is not None and mon.blocked["where"]["x"] == pytest.approx(23.0)
    drive(mon, np.linspace(23.5, 98.0, 60))
    assert mon.blocked is None and mon.completed_at is None
    drive(mon, np.linspace(98.0, 98.3, 30))  # stands again (creeping), short of the end: that is its block
    assert mon.blocked is not None and mon.blocked["where"]["x"] == pytest.approx(98.0)
    # creeping on towards its stop point is no driving on: driving on moves more than the tolerance
    # within the stall time (judged from where the stall began, 0044 "drove on" after creeping 0.7 m in 65 s)
    drive(mon, np.linspace(98.3, 98.9, 120))  # 0.6 m in 60 s
    assert mon.blocked is not None and mon.blocked["where"]["x"] == pytest.approx(98.0)


def test_a_leader_waiting_at_the_end_for_its_fleet_is_not_blocked():
    mon = monitor(stall_s=10.0)
    out = ((0.0, -2.0), (0.0, 0.0))  # a follower 2 m out
    assert not drive(mon, np.linspace(80.0, 100.2, 41), offsets=out)
    assert not drive(mon, [100.2] * 60, offsets=out)  # 30 s standing at the end
    assert mon.completed_at is None and mon.blocked is None and mon.last.leaders_at_end
    assert drive(mon, [100.2] * 4)  # in its slot at last


def test_half_reformed_fleet_at_the_end_fails():
    xs = np.linspace(100.0, 120.0, 41)
    # a follower 4.2 m off its slot (restore in progress)
    assert not drive(monitor(), xs, offsets=((0.0, -4.2), (0.0, 0.0)))
    # in its slot but the slots are still moving
    assert not drive(monitor(), xs, changing=True)
    # in slot, but of a narrower formation than the base at nominal spacing
    narrow = BASE_SLOTS * np.array([1.0, 0.8])
    mon = monitor()
    assert not drive(mon, xs, offsets=((0.0, 1.0), (0.0, -1.0)), target=narrow)
    assert not mon.last.in_base and mon.last.max_slot_error_m == pytest.approx(0.0, abs=1e-9)
    # still split: two leaders
    assert not drive(monitor(), xs, leader_of=np.array([-1, 0, -1]))
    # just outside the tolerance
    assert not drive(monitor(), xs, offsets=((0.51, 0.0), (0.0, 0.0)))
    assert drive(monitor(), xs, offsets=((0.49, 0.0), (0.0, 0.0)))


def test_a_route_end_is_reached_within_its_slack():
    """The leaders stop at the last waypoint (braking onto it, they may stand a few cm short)."""
    end = RouteEnd(np.array([[0.0, 0.0], [100.0, 0.0]]), slack_m=0.5)
    assert end.reached(0.0, np.array([99.6, 3.0]), 0.0) and not end.reached(0.0, np.array([99.4, 0.0]), 0.0)
    assert not RouteEnd(np.array([[0.0, 0.0], [100.0, 0.0]])).reached(0.0, np.array([99.9, 0.0]), 0.0)


def test_script_end_needs_the_time_and_the_distance():
    end = ScriptEnd(end_t=100.0, length_m=100.0, slack_m=2.0)
    assert not end.reached(99.0, np.zeros(2), 100.0)
    assert not end.reached(100.0, np.zeros(2), 50.0)  # a leader that stalled half way
    assert end.reached(100.0, np.zeros(2), 98.5)
    assert end.progress(50.0, np.zeros(2), 50.0) == pytest.approx(0.5)


# ------------------------------------------------------- runs, ground truth
def scripted(duration, segments, mission=None, vehicle=None, **fleet):
    table = {
        "vehicle": vehicle or {},
        "name": "m", "sim": {"duration_s": duration, "physics_dt_s": 0.02, "control_period_s": 0.02},
        "fleet": {"leader_start": [0.0, 0.0, 0.0], "leader_speed_mps": 1.0, "slots_x": [0.0, 0.0], "slots_y": [-5.0, 5.0], **fleet},
        "route": {"blend_s": 1.0, "segments": segments},
    }
    if mission is not None:
        table["mission"] = {"waypoints": mission}
    return parse_scenario(table)


def run(sc, brain=None, until=None):
    return simulate(sc, 0, brain=brain, until=until)


def test_leader_that_stops_at_5s_fails():
    sc = scripted(60.0, [{"duration_s": 5.0, "v_mps": 1.0}, {"duration_s": 55.0, "v_mps": 0.0}], mission=[[0.0, 0.0], [100.0, 0.0]])
    m = compute_metrics(run(sc))
    assert m["collisions"] == 0 and m["sim_time_s"] == pytest.approx(60.0)
    assert m["passed"] is False and m["mission_completed"] is False and m["time_to_complete_s"] is None
    assert m["progress"] < 0.1
    assert m["blocked"] is not None and 4.0 <= m["blocked"]["t"] <= 8.0


def test_run_completes_and_ends_early():
    sc = scripted(100.0, [{"duration_s": 100.0, "v_mps": 1.0}], mission=[[0.0, 0.0], [30.0, 0.0]])
    res = run(sc, until=mission_monitor(sc))
    m = compute_metrics(res)
    assert m["passed"] and m["mission_completed"] and m["final_formation"] == "base"
    assert 29.0 < m["time_to_complete_s"] < 32.0
    assert m["sim_time_s"] == pytest.approx(m["time_to_complete_s"]) and len(res.t) == len(res.pose)
    assert m["final_max_slot_error_m"] <= 0.5 and m["progress"] == 1.0


def test_formation_keeping_completes_at_the_end_of_the_route_in_slot():
    sc = scripted(20.0, [{"duration_s": 20.0, "v_mps": 1.0, "w_radps": 0.02}])
    m = compute_metrics(run(sc))
    assert m["passed"] and m["time_to_complete_s"] == pytest.approx(20.0)
    # followers that never reach their slots: the route ran, the mission did not complete
    slow = {"v_max_mps": 1.2}  # 0.2 m/s to spare: 4 m gained in 20 s
    sc = scripted(20.0, [{"duration_s": 20.0, "v_mps": 1.0}], vehicle=slow, follower_starts=[[-30.0, -5.0, 0.0], [-30.0, 5.0, 0.0]])
    m = compute_metrics(run(sc))
    assert m["passed"] is False and m["final_max_slot_error_m"] > 0.5


class MergeTooEarly:
    """A brain that "merges" with follower 1 twenty metres behind: its slot
    starts where the follower is and creeps towards the base slot, so the
    follower tracks the moving slot closely while it is far out of place."""

    needs_fleet_state = False

    def __init__(self, sc):
        self.leader_of = np.array([-1, 0, 0])
        self.target = np.vstack([np.zeros((1, 2)), sc.fleet.slots()])
        self.rate = np.array([[0.0, 0.0], [0.2, 0.0], [0.0, 0.0]])

    def plan(self, t, poses, speeds, scans, reports):
        slots = self.target.copy()
        slots[1, 0] = -20.0 + 0.2 * t
        return FleetPlan(self.leader_of, slots, self.rate, self.target, {0: (1.0, 0.0)}, formation="base", in_transition=True)


def test_slot_error_against_the_target_catches_a_follower_20m_out_of_place():
    sc = scripted(30.0, [{"duration_s": 30.0, "v_mps": 1.0}], follower_starts=[[-20.5, -5.0, 0.0], [-0.5, 5.0, 0.0]])
    res = run(sc, brain=MergeTooEarly(sc))
    assert np.nanmax(res.slot_error[50:, 1]) < 0.5  # against the moving slot it looks fine
    m = compute_metrics(res)
    assert m["transition_max_error_m"] >= 19.5
    assert m["final_max_slot_error_m"] >= 13.0
    assert m["passed"] is False and m["mission_completed"] is False


def test_a_sub_leader_s_stall_ends_when_it_no_longer_leads_and_a_completed_fleet_is_not_blocked():
    """A sub-leader that stood 12 s, then became a follower at the merge, left its
    stall reported for good, and a fleet that then completed was counted blocked."""
    split_of = np.array([-1, -1, 0])  # vehicle 1 leads a sub-fleet of its own
    split_slots = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 5.0]])
    mon = monitor(stall_s=10.0)
    t = 0.0
    for k in range(30):  # 15 s: leader 0 drives on, sub-leader 1 stands at x = 20
        poses = fleet_at(20.0 + k)
        poses[1] = [20.0, -5.0, 0.0]
        mon.observe(t, poses, split_of, split_slots, False)
        t += 0.5
    assert mon.blocked is not None and "leader 1" in mon.blocked["why"]
    mon.observe(t, fleet_at(50.0), BASE_LEADER_OF, BASE_SLOTS, True)  # merged: 1 follows again
    assert mon.blocked is None and mon.drove_on_at == t
    drive(mon, np.linspace(50.0, 99.0, 50))
    assert drive(mon, [100.5] * 4)  # completes
    assert mon.blocked is None
