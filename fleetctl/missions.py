"""The mission a scenario sets, as a core :class:`MissionMonitor`: the wiring
between a scenario and :mod:`fleetctl.core.mission` (used by the metrics and
by whoever runs the simulator with an early stop)."""

from __future__ import annotations

import numpy as np

from fleetctl.brains import build_brain, load_library
from fleetctl.core.mission import MissionMonitor, RouteEnd, ScriptEnd, slot_tolerance
from fleetctl.scenario import Scenario

SCRIPT_SLACK = 0.02  # a scripted leader may end this fraction of its distance short (actuator lag)


def mission_monitor(scenario: Scenario) -> MissionMonitor:
    """A fresh monitor for one run of ``scenario``.

    End: the last waypoint of ``[mission]``; a scripted route without one ends
    at ``sim.duration_s``, once the leader has driven the script's distance.
    Base formation: the library's base at nominal spacing (decision layer) or
    the scenario's fixed slots (scripted route)."""
    veh = scenario.vehicle
    tol = slot_tolerance(veh.width_m, veh.length_m)
    n = scenario.vehicle_count
    if scenario.decision is not None:
        base = load_library(scenario.decision.library, scenario).base
        leader_of, slots = base.leader_of(), base.vehicle_slots()
    else:
        leader_of = np.zeros(n, dtype=int)
        leader_of[0] = -1
        slots = np.vstack([np.zeros((1, 2)), scenario.fleet.slots()])
    if scenario.mission is not None:
        end = RouteEnd(np.asarray(scenario.mission.waypoints, dtype=float), tol)
    else:
        t_end = scenario.sim.duration_s
        length = build_brain(scenario).distance(t_end)
        end = ScriptEnd(t_end, length, max(tol, SCRIPT_SLACK * length))
    return MissionMonitor(end, leader_of, slots, veh.guide_offset_m, tol)
