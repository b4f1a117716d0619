"""One follower's controller: the piece a follower node runs every control tick.

It keeps its leader's newest :class:`VehicleState` and slot, predicts the leader forward
to "now" (latency compensation), applies the law and returns (v, w).  It has
no clock and no I/O: the node passes ``now_s`` in, so the same object runs in
lockstep SITL, in real time over Zenoh and in tests.

Stale input is not hidden: if the leader state is older than
``leader_timeout_s`` (the 300 ms command watchdog of the runtime) less one
``command_period_s`` ``step`` returns a stop command and :attr:`stale` is
True.  A command holds until the next tick, so it must still be based on a
state younger than the timeout when it ends: a follower then stops within
``leader_timeout_s`` of its leader's last state at any control rate (at
300 ms sharp it stopped up to one tick later, 0.31 s after a kill at 50 Hz).  Its speed never exceeds
the leader's by more than ``catch_up_mps``: a follower that stopped on the
watchdog, or starts far behind, closes in at a bounded speed, not at v_max.
"""

from __future__ import annotations

from typing import NamedTuple

from fleetctl.core.control import ControllerGains, VehicleLimits, follower_law_one
from fleetctl.core.interfaces import PoseEstimate
from fleetctl.core.messages import STAMP_FIELD, FormationCommand, VehicleState
from fleetctl.core.prediction import predict_leader_one
from fleetctl.core.trail import LeaderTrail


LEADER_STATE_TIMEOUT_S = 0.3  # the runtime's command watchdog


class FollowerCommand(NamedTuple):  # one per follower per tick: a tuple is built in a third of a frozen dataclass's time
    v: float
    w: float
    stale: bool
    saturated: bool


_STALE = FollowerCommand(0.0, 0.0, stale=True, saturated=False)  # immutable: one for every stop
# Fields by position where every follower reads them every tick: one slice and an unpack, where each
# attribute of a named tuple is a lookup on its class (tests/test_follower_controller.py checks the order)
LEADER_MOTION = slice(2, 8)  # VehicleState: stamp_s, x, y, theta, v, w
SLOT_TARGET = slice(5, 9)  # FormationCommand: lx, ly, rate_x, rate_y
OWN_POSE = slice(1, 4)  # PoseEstimate: x, y, theta


class FollowerController:
    def __init__(
        self,
        gains: ControllerGains,
        limits: VehicleLimits,
        *,
        compensate_latency: bool = True,
        leader_timeout_s: float = LEADER_STATE_TIMEOUT_S,
        command_period_s: float = 0.0,
        catch_up_mps: float = 1.5,
    ):
        if not 0.0 <= command_period_s < leader_timeout_s:
            raise ValueError(f"command period {command_period_s} s must be shorter than the leader timeout {leader_timeout_s} s")
        self.gains = gains
        self.limits = limits
        self.compensate_latency = compensate_latency
        self.leader_timeout_s = leader_timeout_s
        self._max_state_age_s = leader_timeout_s - command_period_s  # at the tick that commands
        self.catch_up_mps = catch_up_mps  # never faster than the leader by more: a follower rejoining after a stop closes in gently
        self.leader: VehicleState | None = None
        self.trail = LeaderTrail() if gains.slot_frame == "trail" else None
        self.slot: FormationCommand | None = None
        self.rejected_out_of_order = 0

    def on_leader_state(self, msg: VehicleState) -> None:
        # Zenoh may reorder across reconnects; never step back in time.
        if self.leader is not None and msg[STAMP_FIELD] <= self.leader[STAMP_FIELD]:  # stamp_s, by position (every state)
            self.rejected_out_of_order += 1
            return
        self.leader = msg
        if self.trail is not None:
            self.trail.add(msg[3], msg[4], msg[5])  # x, y, theta by position (LEADER_MOTION)

    def new_leader(self) -> None:
        """Another leader from now on: its predecessor's state and trail are no reference."""
        self.leader = None
        if self.trail is not None:
            self.trail.clear()

    def on_slot(self, slot: FormationCommand) -> None:
        self.slot = slot

    def step(self, now_s: float, own: PoseEstimate | None) -> FollowerCommand:
        lead, slot = self.leader, self.slot
        if lead is None or slot is None or own is None:
            return _STALE
        stamp, xl, yl, thl, vl, wl = lead[LEADER_MOTION]
        if now_s - stamp > self._max_state_age_s:
            return _STALE
        lpose = (xl, yl, thl)
        if self.compensate_latency:
            lpose = predict_leader_one(lpose, vl, wl, stamp, now_s, self.leader_timeout_s)
        lx, ly, rate_x, rate_y = slot[SLOT_TARGET]
        if self.trail is not None and lx < 0.0 and not slot.held:
            lx, ly, rate_x, rate_y = self.trail.slot_and_rate(lpose, vl, wl, lx, ly, rate_x, rate_y)
        v, w, sat = follower_law_one(own[OWN_POSE], lpose, vl, wl, (lx, ly), self.gains, self.limits, (rate_x, rate_y))
        cap = vl + self.catch_up_mps
        if v > cap:
            v, sat = cap, True
        # FollowerCommand(v, w, stale, saturated) without the named tuple's Python-level __new__ (which is this tuple.__new__)
        return tuple.__new__(FollowerCommand, (v, w, False, sat))
