"""Everything a run reads, loaded and checked before the run writes anything.

``fleetctl sim`` and ``fleetctl sitl`` call :func:`check_run` after the
scenario is loaded (and ``--vehicles`` applied) and before they create an
output folder or open a port: the formation library, the mission route and
the signing key are read and checked here, so a bad one is one
:class:`~fleetctl.settings.SettingsError` (exit 2), not a traceback halfway
into a run with a half-written ``--out``.
"""

from __future__ import annotations

from dataclasses import dataclass

from fleetctl.brains import load_library
from fleetctl.core.formations import FormationLibrary
from fleetctl.core.frenet import Route
from fleetctl.scenario import Scenario
from fleetctl.settings import SettingsError


@dataclass(frozen=True)
class RunInputs:
    scenario: Scenario
    library: FormationLibrary | None  # the decision layer's, None for a scripted route
    route: Route | None  # the mission route, None without [mission]
    signing_key: bytes | None = None


def check_run(scenario: Scenario, signing_key_file: str | None = None) -> RunInputs:
    """Load and check the library, the route and the key ``scenario`` (and the command) need."""
    library = load_library(scenario.decision.library, scenario) if scenario.decision is not None else None
    route = None
    if scenario.mission is not None:
        try:
            route = Route(scenario.mission.waypoints)
        except ValueError as exc:  # MissionSpec already refuses what Route refuses; this keeps them in step
            raise SettingsError(scenario.source, "mission.waypoints", str(exc)) from None
    key = None
    if signing_key_file:
        from drivers.mavlink.config import read_signing_key  # the key file format only

        key = read_signing_key(signing_key_file)
    return RunInputs(scenario, library, route, key)
