"""Whom a vehicle obeys: the decision-maker, its leader epoch and its successor.

Every command (FormationCommand, PilotOrder) carries the epoch of the
decision-maker that sent it.  A vehicle obeys the decision-maker of the epoch
it is in, and moves to a higher epoch only when the vehicle the decision-maker
named as its ``successor`` announces it: a returning old leader (a lower
epoch), a forged takeover (a higher epoch from anyone else) or a stale one are
refused and counted, so a fleet never obeys two leaders.

Loss is detected by the successor alone: the decision-maker's VehicleState is
its heartbeat, and no state for ``lease_s`` (0.5 s; the followers' 300 ms
watchdog has stopped them by then) means it is gone.  The rule that picks the
successor is the decision-maker's (the lowest-id vehicle it hears, a sub-fleet leader while split, or the
lowest id but its own), sent in every FormationCommand, so every vehicle
agrees on it before anything fails.

The successor takes over only while it hears a majority of the fleet (itself
and the vehicles whose states reached it within the lease; the silent
decision-maker is not counted; the vehicle program listens to the others
only once the decision-maker has been quiet for half the lease): a successor whose own link is cut hears the
decision-maker fall silent too, and taking over then would make it a second
leader the moment its link returns.  A fleet of two therefore never fails
over (its follower stops and stays stopped), and neither does a fleet that
has lost half its vehicles.

Thread-safety: :meth:`judge` and :meth:`heard` run on the
transport's threads, the rest on the control loop's; a lock guards the state.
"""

from __future__ import annotations

import threading
from collections import Counter


class Authority:
    def __init__(self, vehicle_id: int, decision_maker: int, lease_s: float, fleet_size: int):
        self.vehicle_id = vehicle_id
        self.fleet_size = fleet_size
        self.decision_maker = decision_maker
        self.epoch = 0
        self.successor: int | None = None
        self.lease_s = lease_s
        self._heard_s: float | None = None  # stamp of the decision-maker's newest state (the successor watches)
        self._others_s: dict[int, float] = {}  # the other vehicles' newest state stamps (the successor's quorum)
        self._leaders: dict[int, int] = {0: decision_maker}  # epoch -> its decision-maker, as this vehicle saw them
        self._lock = threading.Lock()

    def judge(self, sender: int, epoch: int, counters: Counter, what: str) -> bool:
        """Is a command from ``sender`` in ``epoch`` one to obey?  Moves to the
        successor's higher epoch when the successor announces it."""
        with self._lock:
            if epoch < self.epoch:
                counters[f"{what}_stale_epoch"] += 1
                return False
            if epoch == self.epoch and sender == self.decision_maker:
                return True
            if epoch > self.epoch and sender == self.successor:
                self.epoch, self.decision_maker = epoch, sender
                self._leaders[epoch] = sender
                self._heard_s = None
                counters["epoch_changes"] += 1
                return True
            counters[f"{what}_other_sender"] += 1
            return False

    def name_successor(self, successor: int, now: float) -> None:
        """The decision-maker said who takes over; the successor starts watching."""
        with self._lock:
            if successor != self.successor and successor == self.vehicle_id:
                self._heard_s = now  # a grace of one lease from the moment it knows
            self.successor = successor

    def heard(self, sender: int, epoch: int, stamp_s: float) -> None:
        """A vehicle's state reached the successor: the decision-maker's heartbeat, or a vote of the quorum."""
        with self._lock:
            if sender == self.decision_maker:
                if epoch >= self.epoch:
                    self._heard_s = stamp_s if self._heard_s is None else max(self._heard_s, stamp_s)
            elif sender != self.vehicle_id and 0 <= sender < self.fleet_size:
                self._others_s[sender] = max(self._others_s.get(sender, stamp_s), stamp_s)

    def has_quorum(self, now: float) -> bool:
        """This vehicle and those it heard within the lease (not the decision-maker) are a majority of the fleet."""
        return 2 * (1 + self.heard_count(now)) > self.fleet_size

    def heard_count(self, now: float) -> int:
        """The vehicles (not the decision-maker) whose states reached this one within the lease."""
        with self._lock:
            return sum(1 for i, s in self._others_s.items() if i != self.decision_maker and now - s <= self.lease_s)

    def lost(self, now: float) -> bool:
        """True on the successor once the decision-maker has been silent for the lease."""
        with self._lock:
            return (self.successor == self.vehicle_id and self.decision_maker != self.vehicle_id
                    and self._heard_s is not None and now - self._heard_s > self.lease_s)

    def leaders(self) -> tuple[int, ...]:
        """The decision-maker of every epoch up to this one, or () if this vehicle missed one."""
        with self._lock:
            chain = tuple(self._leaders.get(e, -1) for e in range(self.epoch + 1))
        return () if -1 in chain else chain

    def silent_for(self, now: float) -> float:
        with self._lock:
            return float("inf") if self._heard_s is None else now - self._heard_s

    def take_over(self) -> tuple[int, int]:
        """This vehicle becomes the decision-maker of the next epoch: (previous one, new epoch)."""
        with self._lock:
            previous = self.decision_maker
            self.epoch += 1
            self.decision_maker = self.vehicle_id
            self._leaders[self.epoch] = self.vehicle_id
            self.successor = None
            return previous, self.epoch
