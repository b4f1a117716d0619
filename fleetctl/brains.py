"""Choosing the brain a scenario runs: the wiring between scenario and core."""

from __future__ import annotations

from fleetctl.core.fleet import FleetBrain
from fleetctl.core.route import ScriptedRoute
from fleetctl.scenario import Scenario


def build_brain(scenario: Scenario) -> FleetBrain:
    """The scripted route brain (formation keeping). The decision layer plugs in here."""
    r = scenario.route
    return ScriptedRoute(
        [(s.duration_s, s.v_mps, s.w_radps) for s in r.segments],
        r.blend_s,
        scenario.fleet.leader_speed_mps,
        scenario.fleet.slots(),
    )
