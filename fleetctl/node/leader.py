"""The leader node: own pose in, own setpoint and the fleet's messages out.

Each tick it reads its pose, asks the brain for its (v, w) and the slots,
commands its own driver and publishes a :class:`LeaderState` (its pose and
body speeds, measured if the pose source knows them) and, every
``formation_period_s`` or when the slots change, a :class:`FormationCommand`
(repeated because a follower that joins late, or lost a sample, must still
learn its slot; Zenoh pub/sub keeps no history).

The LeaderState is stamped with the pose's own stamp, not "now": a follower
predicts the leader forward over exactly the pose's age, and if the leader's
telemetry stops, no new state goes out and the followers' 300 ms watchdog
stops them.  A leader without a fresh pose stops itself, too.

The brain's clock starts when the driver first reports it can move (OK or
DEGRADED): a scripted route that ran on while the autopilot was still arming
would start the fleet mid-route.

The brain sees only this vehicle's pose (other rows NaN): enough for the
scripted route; a brain that needs the whole fleet needs the fleet-state
topic of the next runtime step.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from typing import Callable

import numpy as np

from fleetctl.core.fleet import FleetBrain, FleetPlan
from fleetctl.core.interfaces import HealthState, MotionDriver, PoseSource
from fleetctl.core.messages import FormationCommand, LeaderState, MessageError, Slot, encode_formation, encode_leader_state
from fleetctl.transport.keys import FleetKeys

log = logging.getLogger(__name__)

_CAN_MOVE = (HealthState.OK, HealthState.DEGRADED)


class LeaderNode:
    def __init__(
        self,
        brain: FleetBrain,
        driver: MotionDriver,
        pose: PoseSource,
        publish: Callable[[str, bytes], None],
        *,
        keys: FleetKeys,
        clock: Callable[[], float] = time.monotonic,
        vehicle_id: int = 0,
        formation_period_s: float = 0.5,
        pose_timeout_s: float = 0.5,
    ):
        self.brain = brain
        self.driver = driver
        self.pose_source = pose
        self.publish = publish
        self.keys = keys
        self.clock = clock
        self.vehicle_id = vehicle_id
        self.formation_period_s = formation_period_s
        self.pose_timeout_s = pose_timeout_s
        self.route_start_s: float | None = None
        self.counters: Counter[str] = Counter()
        self.last_command: tuple[float, float] = (0.0, 0.0)
        self._state_seq = 0
        self._formation_seq = 0
        self._last_stamp = -math.inf
        self._last_slots: tuple[Slot, ...] | None = None
        self._next_formation_s = -math.inf

    def tick(self) -> tuple[float, float]:
        """One control tick; returns the (v, w) commanded."""
        now = self.clock()
        self.counters["ticks"] += 1
        if self.route_start_s is None and self.driver.health().state in _CAN_MOVE:
            self.route_start_s = now
        t = 0.0 if self.route_start_s is None else now - self.route_start_s
        pose = self.pose_source.pose()
        fresh = pose is not None and now - pose.stamp_s <= self.pose_timeout_s
        if fresh and not all(math.isfinite(c) for c in (pose.x, pose.y, pose.theta)):
            self.counters["pose_invalid"] += 1
            fresh = False
        n = self.vehicle_id + 1
        poses = np.full((n, 3), np.nan)
        speeds = np.full((n, 2), np.nan)
        if fresh:
            poses[self.vehicle_id] = (pose.x, pose.y, pose.theta)
            speeds[self.vehicle_id] = (pose.v, pose.w)
        plan = self.brain.plan(t, poses, speeds, {})
        v, w = plan.leader_cmd.get(self.vehicle_id, (0.0, 0.0))
        if self.route_start_s is None or not fresh:
            self.counters["stops_waiting_driver" if self.route_start_s is None else "stops_no_pose"] += 1
            v, w = 0.0, 0.0
            self.driver.stop()
        else:
            self.counters["commands"] += 1
            self.driver.command(v, w, now)
        self.last_command = (v, w)
        if fresh and pose.stamp_s > self._last_stamp:
            self._publish_state(pose, v, w)
        self._publish_formation(plan, now)
        return v, w

    def stop_motion(self) -> None:
        self.driver.stop()
        self.last_command = (0.0, 0.0)

    def _publish_state(self, pose, v_cmd: float, w_cmd: float) -> None:
        v = pose.v if math.isfinite(pose.v) else v_cmd
        w = pose.w if math.isfinite(pose.w) else w_cmd
        self._state_seq = (self._state_seq + 1) & 0xFFFFFFFF
        msg = LeaderState(self.vehicle_id, self._state_seq, pose.stamp_s, pose.x, pose.y, pose.theta, v, w)
        self._last_stamp = pose.stamp_s
        self.publish(self.keys.leader_state, encode_leader_state(msg))
        self.counters["states_published"] += 1

    def _publish_formation(self, plan: FleetPlan, now: float) -> None:
        slots = tuple(
            Slot(i, float(plan.slots[i, 0]), float(plan.slots[i, 1]), float(plan.slot_rate[i, 0]), float(plan.slot_rate[i, 1]))
            for i in range(len(plan.leader_of))
            if int(plan.leader_of[i]) == self.vehicle_id and i != self.vehicle_id
        )
        if slots == self._last_slots and now < self._next_formation_s:
            return
        self._formation_seq = (self._formation_seq + 1) & 0xFFFFFFFF
        msg = FormationCommand(self.vehicle_id, self._formation_seq, now, self.vehicle_id, plan.formation, slots)
        try:
            payload = encode_formation(msg)
        except MessageError as exc:  # a brain bug (too many slots, a long name): counted, not fatal
            self.counters["formation_unencodable"] += 1
            if self.counters["formation_unencodable"] == 1:
                log.warning("leader %d: cannot encode formation: %s", self.vehicle_id, exc)
            return
        self._last_slots = slots
        self._next_formation_s = now + self.formation_period_s
        self.publish(self.keys.formation, payload)
        self.counters["formations_published"] += 1
