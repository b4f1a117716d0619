"""The follower node: leader state and formation in, one setpoint per tick out.

Payload callbacks run on the transport's threads, ``tick`` on the control
loop's; a lock makes "newest leader state + slot" and "step" atomic with
respect to each other, and nothing received can raise into either thread:
every payload is decoded and checked, and every rejection has a counter.

Safety is the controller's: :class:`FollowerController` returns a stale stop
when the leader state is older than its ``leader_timeout_s`` (the runtime's
300 ms command watchdog).  On a stop the node calls ``driver.stop()``, which
also feeds the hardware's own watchdog so it is not the one that trips.

Clocks: ``clock`` must be the clock the pose source stamps with, and the
leader's stamps are compared against it; across vehicles that is a
synchronised clock (chrony/PTP), on one machine ``time.monotonic`` will do.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from typing import Callable

from fleetctl.core.follower import FollowerCommand, FollowerController
from fleetctl.core.interfaces import MotionDriver, PoseEstimate, PoseSource
from fleetctl.core.messages import FormationCommand, LeaderState, MessageError, decode
from fleetctl.core.prediction import predict_leader_one

log = logging.getLogger(__name__)

MAX_PAYLOAD_BYTES = 8192  # a FormationCommand of 255 slots is 6.2 kB
STOP = FollowerCommand(0.0, 0.0, stale=True, saturated=False)


class FollowerNode:
    def __init__(
        self,
        controller: FollowerController,
        driver: MotionDriver,
        pose: PoseSource,
        clock: Callable[[], float] = time.monotonic,
        *,
        vehicle_id: int,
        leader_id: int = 0,
        own_pose_timeout_s: float = 0.5,
        predict_own_pose: bool = True,
    ):
        self.controller = controller
        self.driver = driver
        self.pose_source = pose
        self.clock = clock
        self.vehicle_id = vehicle_id
        self.leader_id = leader_id
        self.own_pose_timeout_s = own_pose_timeout_s
        self.predict_own_pose = predict_own_pose
        self.counters: Counter[str] = Counter()
        self.last_command: FollowerCommand = STOP
        self._lock = threading.Lock()

    # -- transport side ---------------------------------------------------

    def on_leader_payload(self, payload: bytes) -> None:
        msg = self._decode(payload, "leader")
        if msg is None:
            return
        if not isinstance(msg, LeaderState):
            self._reject("leader_wrong_type")
            return
        if msg.sender != self.leader_id:
            self._count("leader_other_sender")  # another sub-fleet's leader on the same key
            return
        with self._lock:
            before = self.controller.rejected_out_of_order
            self.controller.on_leader_state(msg)
            late = self.controller.rejected_out_of_order != before
            self.counters["leader_out_of_order" if late else "leader_accepted"] += 1

    def on_formation_payload(self, payload: bytes) -> None:
        msg = self._decode(payload, "formation")
        if msg is None:
            return
        if not isinstance(msg, FormationCommand):
            self._reject("formation_wrong_type")
            return
        if msg.leader != self.leader_id:
            self._count("formation_other_leader")
            return
        mine = next((s for s in msg.slots if s.follower == self.vehicle_id), None)
        with self._lock:
            if mine is None:
                # no slot for us: hold still rather than keep an old slot the leader withdrew
                self.controller.slot = None
                self.counters["formation_without_my_slot"] += 1
            else:
                self.controller.on_slot(mine)
                self.counters["formation_accepted"] += 1

    def _decode(self, payload: bytes, what: str) -> LeaderState | FormationCommand | None:
        try:
            if len(payload) > MAX_PAYLOAD_BYTES:
                self._reject(f"{what}_oversized")
                return None
            return decode(payload)
        except MessageError as exc:
            self._reject(f"{what}_bad_{exc.field.split('[')[0].split('.')[0]}", str(exc))
        except Exception as exc:  # not bytes at all, or a codec bug: still never raise
            self._reject(f"{what}_undecodable", repr(exc))
        return None

    # -- control side -----------------------------------------------------

    def tick(self) -> FollowerCommand:
        """Read the pose, step the controller, command the driver. Returns the command."""
        now = self.clock()
        own = self._own_pose(now)
        with self._lock:
            cmd = STOP if own is None else self.controller.step(now, own)
            self.counters["ticks"] += 1
            if cmd.stale:
                self.counters["stops_stale" if own is not None else "stops_no_pose"] += 1
            else:
                self.counters["commands"] += 1
                self.counters["saturated"] += int(cmd.saturated)
        if cmd.stale:
            self.driver.stop()
        else:
            self.driver.command(cmd.v, cmd.w, now)
        self.last_command = cmd
        return cmd

    def _own_pose(self, now: float) -> PoseEstimate | None:
        p = self.pose_source.pose()
        if p is None or now - p.stamp_s > self.own_pose_timeout_s:
            return None
        if self.predict_own_pose and math.isfinite(p.v) and math.isfinite(p.w):
            # The pose is as old as the telemetry period (100 ms at 10 Hz): predicting it
            # to "now" removes the bias a stale own pose puts into the slot error, as the
            # controller already does for the leader's state.
            x, y, th = predict_leader_one((p.x, p.y, p.theta), p.v, p.w, p.stamp_s, now, self.own_pose_timeout_s)
            return PoseEstimate(now, x, y, th, p.v, p.w)
        return p

    def stop_motion(self) -> None:
        """Best-effort zero command (the loop's on_error / on_exit)."""
        self.driver.stop()
        self.last_command = STOP

    # -- counters ---------------------------------------------------------

    def _count(self, name: str) -> None:
        with self._lock:
            self.counters[name] += 1

    def _reject(self, name: str, detail: str = "") -> None:
        with self._lock:
            self.counters[name] += 1
            n = self.counters[name]
        if n == 1 or n % 1000 == 0:
            log.warning("follower %d: rejected payload (%s) %s [%d so far]", self.vehicle_id, name, detail, n)
