"""What a fleet "brain" decides each control tick, and the interface it implements.

A brain runs on the fleet's decision-maker.  It sees estimated poses, its own
scans and the sub-fleet leaders' reports, and returns a :class:`FleetPlan`:
who leads whom, the slot of every follower in its leader's frame, its own
(v, w), and an order for every other (sub-)leader, which pilots itself.  The scripted route
of the formation-keeping scenarios and the influence-factor decision layer are
both brains, so the lockstep simulator and the distributed runtime run either.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Protocol

import numpy as np

from fleetctl.core.interfaces import RangeScan
from fleetctl.core.pilot import SubFleetOrder, SubFleetPilot, SubFleetReport


VEHICLE_FACTORS = ("silent_leader", "new_leader")  # the factors of a "promote" change that name vehicles (a role, in role space)


@dataclass(frozen=True)
class FormationChange:
    t: float
    kind: str  # scale | reshape | restore | split | merge | blocked | promote (a survivor leads a silent leader's sub-fleet)
    formation: str
    reason: str
    factors: Mapping[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"t": self.t, "kind": self.kind, "formation": self.formation, "reason": self.reason, "factors": dict(self.factors)}


@dataclass(frozen=True)
class FleetPlan:
    leader_of: np.ndarray  # (n,) int: each vehicle's leader, -1 for a (sub-)leader; a NEW array whenever roles change (consumers cache by identity)
    slots: np.ndarray  # (n, 2) guide-point slot in the leader's frame (rows of leaders unused)
    slot_rate: np.ndarray  # (n, 2) d(slot)/dt, feed-forward for moving slots
    target_slots: np.ndarray  # (n, 2) slots of the formation the fleet is changing to (== slots once a change is done)
    leader_cmd: Mapping[int, tuple[float, float]]  # the decision-maker's own (v, w), by its index
    orders: Mapping[int, SubFleetOrder] = field(default_factory=dict)  # every other sub-fleet leader: what to pilot
    formation: str = ""
    in_transition: bool = False  # slots are moving: excluded from steady-state error metrics
    held: bool = False  # slots are where the followers stand (a hold): rigid in the leader's frame, not read along its trail
    changes: tuple[FormationChange, ...] = ()
    telemetry: Mapping[str, float] = field(default_factory=dict)  # factors, spacing, ... for plots


@dataclass(frozen=True)
class Takeover:
    """A brain that starts mid-mission: vehicle ``vehicle`` leads now, in place
    of ``previous``, ``mission_t_s`` into the mission."""

    vehicle: int
    previous: int
    mission_t_s: float
    formation: str = ""  # the formation the fleet was last told: the successor resumes in it
    leaders: tuple[int, ...] = ()  # the decision-maker of each epoch so far (epoch 0 first, ``previous`` last); () if one was missed
    pilot: SubFleetPilot | None = None  # the successor's own, while it led a sub-fleet: it goes on seeing what it saw


class FleetBrain(Protocol):
    needs_fleet_state: bool  # False: plan() reads no pose but the leader's own (the vehicle program then listens to no fleet state)

    def plan(self, t: float, poses: np.ndarray, speeds: np.ndarray, scans: Mapping[int, RangeScan], reports: Mapping[int, SubFleetReport]) -> FleetPlan:
        """``poses[n, 3]`` estimated poses, ``speeds[n, 2]`` (v, w), ``scans`` by
        vehicle (the decision-maker's own), ``reports`` of the sub-fleet leaders."""
