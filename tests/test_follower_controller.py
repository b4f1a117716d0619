import math

import pytest

from fleetctl.core.control import ControllerGains, VehicleLimits
from fleetctl.core.control import follower_law_one
from fleetctl.core.follower import LEADER_MOTION, OWN_POSE, SLOT_TARGET, FollowerController
from fleetctl.core.prediction import predict_leader_one
from fleetctl.core.interfaces import PoseEstimate
from fleetctl.core.messages import FormationCommand, VehicleState


def make():
    fc = FollowerController(ControllerGains(), VehicleLimits(), leader_timeout_s=0.3)
    fc.on_slot(FormationCommand(0, 1, 0.0, 1, 0, 0.0, -5.0))
    return fc


def test_the_fields_read_by_position_are_the_ones_named():
    """step() reads the leader's state, the slot and the own pose by position (every follower, every tick)."""
    assert VehicleState._fields[LEADER_MOTION] == ("stamp_s", "x", "y", "theta", "v", "w")
    assert FormationCommand._fields[SLOT_TARGET] == ("lx", "ly", "rate_x", "rate_y")
    assert PoseEstimate._fields[OWN_POSE] == ("x", "y", "theta")


def test_the_command_is_the_law_on_the_predicted_leader():
    """Every field goes where the law wants it: no two of the inputs are equal."""
    gains, limits = ControllerGains(k1=1.3, k2=0.7), VehicleLimits()
    fc = FollowerController(gains, limits, leader_timeout_s=0.3)
    slot = FormationCommand(0, 1, 0.0, 1, 0, 0.4, -4.0, 0.03, -0.02)
    lead = VehicleState(0, 1, 10.0, 2.0, 3.0, 0.2, 0.9, 0.05)
    own = PoseEstimate(10.1, 1.1, -1.3, 0.25, 0.8, 0.01)
    fc.on_slot(slot)
    fc.on_leader_state(lead)
    cmd = fc.step(10.1, own)
    lpose = predict_leader_one((lead.x, lead.y, lead.theta), lead.v, lead.w, lead.stamp_s, 10.1, 0.3)
    v, w, sat = follower_law_one((own.x, own.y, own.theta), lpose, lead.v, lead.w, (slot.lx, slot.ly), gains, limits,
                                 (slot.rate_x, slot.rate_y))
    assert (cmd.v, cmd.w, cmd.stale, cmd.saturated) == (min(v, lead.v + fc.catch_up_mps), w, False, sat or v > lead.v + fc.catch_up_mps)
    assert type(cmd).__name__ == "FollowerCommand" and cmd._fields == ("v", "w", "stale", "saturated")


def test_no_leader_or_stale_leader_means_stop():
    fc = make()
    own = PoseEstimate(0.0, -0.5, -5.0, 0.0)
    assert fc.step(0.0, own).stale
    fc.on_leader_state(VehicleState(0, 1, 10.0, 0, 0, 0, 1.0, 0.0))
    cmd = fc.step(10.1, own)
    assert not cmd.stale and cmd.v > 0
    cmd = fc.step(10.31, own)
    assert cmd.stale and cmd.v == 0.0 and cmd.w == 0.0


def test_a_command_that_would_outlive_the_watchdog_is_not_given():
    """At 20 Hz a command holds 50 ms: based on a state 0.26 s old it would still be driving
    on it at 0.31 s. The follower stops one period early, so it is stopped by 0.3 s."""
    fc = FollowerController(ControllerGains(), VehicleLimits(), leader_timeout_s=0.3, command_period_s=0.05)
    fc.on_slot(FormationCommand(0, 1, 0.0, 1, 0, 0.0, -5.0))
    fc.on_leader_state(VehicleState(0, 1, 10.0, 0, 0, 0, 1.0, 0.0))
    own = PoseEstimate(0.0, -0.5, -5.0, 0.0)
    assert not fc.step(10.249, own).stale and fc.step(10.251, own).stale
    with pytest.raises(ValueError, match="shorter than the leader timeout"):
        FollowerController(ControllerGains(), VehicleLimits(), leader_timeout_s=0.3, command_period_s=0.3)


def test_out_of_order_states_are_counted_and_ignored():
    fc = make()
    fc.on_leader_state(VehicleState(0, 2, 10.0, 5.0, 0, 0, 1.0, 0.0))
    fc.on_leader_state(VehicleState(0, 1, 9.9, 0.0, 0, 0, 1.0, 0.0))
    assert fc.rejected_out_of_order == 1 and fc.leader.x == 5.0


def test_latency_compensation_removes_the_delay_error():
    """A follower exactly in its slot behind a leader at 1 m/s: fed a 100 ms old
    state it sees a 0.1 m error unless it predicts the leader forward."""
    own = PoseEstimate(10.1, 1.0 - 0.5, -5.0, 0.0)  # guide point at (1, -5): slot of leader at x=1
    old = VehicleState(0, 1, 10.0, 0.9, 0.0, 0.0, 1.0, 0.0)  # leader was at 0.9 at t=10.0, at 1.0 now
    cmds = {}
    for comp in (False, True):
        fc = FollowerController(ControllerGains(), VehicleLimits(), compensate_latency=comp)
        fc.on_slot(FormationCommand(0, 1, 0.0, 1, 0, 0.0, -5.0))
        fc.on_leader_state(old)
        cmds[comp] = fc.step(10.1, own)
    assert math.isclose(cmds[True].v, 1.0, abs_tol=1e-9)  # in slot: just match the leader
    assert math.isclose(cmds[False].v, 0.9, abs_tol=1e-9)  # thinks it is 0.1 m ahead
