"""The decision channel: a :class:`~fleetctl.core.fleet.FleetPlan` per tick and back.

Written by the lockstep recorder and by the decision-maker's vehicle
process alike; :func:`plan_from_json` gives replay what the runner's
recorder reads of a plan, with the same floats.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from fleetctl.core.fleet import FleetPlan, FormationChange
from fleetctl.recording.channels import DECISION
from fleetctl.recording.recorder import Recorder, number


def write_decision(recorder: Recorder, plan: FleetPlan, t_s: float, vehicle: int, tick: int | None = None) -> None:
    obj = {
        "t": t_s, "vehicle": vehicle, "formation": plan.formation, "in_transition": bool(plan.in_transition),
        "leader_of": plan.leader_of, "slots": plan.slots, "target_slots": plan.target_slots,
        "factors": {k: float(v) for k, v in plan.telemetry.items()}, "changes": [ch.as_dict() for ch in plan.changes],
    }
    if tick is not None:
        obj["tick"] = tick
    recorder.json(DECISION, "fleetctl.Decision", obj, t_s)


def _array(rows) -> np.ndarray:
    return np.array([[number(v) for v in row] for row in rows], dtype=float)


def plan_from_json(obj: dict) -> SimpleNamespace:
    """The fields of a plan the runner's recorder reads (``telemetry`` = the factors)."""
    changes = tuple(FormationChange(number(c["t"]), c["kind"], c["formation"], c["reason"], {k: number(v) for k, v in c["factors"].items()})
                    for c in obj["changes"])
    return SimpleNamespace(
        leader_of=np.asarray(obj["leader_of"], dtype=int), slots=_array(obj["slots"]), target_slots=_array(obj["target_slots"]),
        in_transition=bool(obj["in_transition"]), formation=obj["formation"], changes=changes,
        telemetry={k: number(v) for k, v in obj["factors"].items()},
    )
