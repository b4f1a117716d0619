"""Choosing the brain a scenario runs: the wiring between scenario and core."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from fleetctl.core.decision import DecisionBrain
from fleetctl.core.decision_settings import FleetGeometry
from fleetctl.core.fleet import FleetBrain, Takeover
from fleetctl.core.formations import FormationLibrary, paper_library_path
from fleetctl.core.frenet import Route
from fleetctl.core.pilot import SubFleetPilot
from fleetctl.core.roles import RolePermutedBrain, succession
from fleetctl.core.route import ScriptedRoute
from fleetctl.core.wrecks import DEFAULT_DECEL_MPS2, WreckGuard
from fleetctl.scenario import Scenario
from fleetctl.settings import MissingFileError, SettingsError, load_toml

BASELINES = ("traditional",)


def build_brain(scenario: Scenario, baseline: str | None = None) -> FleetBrain:
    """The decision layer where the scenario has one, else its scripted route.

    ``baseline="traditional"`` runs the decision layer's leader on the same
    route with no influence factor and no formation change (the paper's
    comparison)."""
    if baseline is not None and baseline not in BASELINES:
        raise SettingsError("--baseline", "", f"unknown baseline {baseline!r} (have: {', '.join(BASELINES)})")
    if scenario.decision is None:
        r = scenario.route
        return ScriptedRoute(
            [(s.duration_s, s.v_mps, s.w_radps) for s in r.segments],
            r.blend_s,
            scenario.fleet.leader_speed_mps,
            scenario.fleet.slots(),
        )
    library = load_library(scenario.decision.library, scenario)
    return DecisionBrain(
        library,
        Route(scenario.mission.waypoints),
        scenario.decision,
        fleet_geometry(scenario, library),
        baseline=baseline == "traditional",
    )


def fleet_geometry(scenario: Scenario, library: FormationLibrary) -> FleetGeometry:
    """The sizes the decision layer derives its default lengths from."""
    return FleetGeometry(
        vehicle_width_m=scenario.vehicle.width_m,
        guide_offset_m=scenario.vehicle.guide_offset_m,
        spacing_m=library.base.spec.spacing,
        width_margin_m=library.spec.width_margin_m,
        sensor_range_m=scenario.sensor.max_range_m,
    )


def build_pilot_factory(scenario: Scenario) -> Callable[[], SubFleetPilot] | None:
    """What a vehicle promoted to sub-fleet leader pilots with (None: a scripted
    route, which never splits)."""
    if scenario.decision is None:
        return None
    geometry = fleet_geometry(scenario, load_library(scenario.decision.library, scenario))
    route = Route(scenario.mission.waypoints)
    return lambda: SubFleetPilot(route, scenario.decision, geometry)


def build_takeover_factory(scenario: Scenario) -> Callable[[Takeover], FleetBrain | None]:
    """What a successor decides with when the decision-maker is lost: the same
    brain led by the successor, every formation held around it (nobody moves
    at the takeover; the lost leader's place stays free).  The decision layer
    runs on the library rerooted around the successor, in role space, after
    every earlier takeover of the mission (:func:`~fleetctl.core.roles.succession`),
    and resumes in the formation the fleet was last told, a split too (the
    lost leader's sub-fleet gets a survivor as its leader).  None (the fleet
    stays stopped on its watchdogs, which is safe) for a vehicle that missed
    an epoch (it does not know who plays which role) or a formation the
    rerooted library has not (a split the successor had no sub-fleet of)."""
    if scenario.decision is None:
        return lambda takeover: build_brain(scenario).led_by(takeover.vehicle)
    library = load_library(scenario.decision.library, scenario)
    route = Route(scenario.mission.waypoints)
    geometry = fleet_geometry(scenario, library)

    def take_over(takeover: Takeover) -> FleetBrain | None:
        if not takeover.leaders or takeover.leaders[-1] != takeover.previous:
            return None
        try:
            rerooted, vehicle_of_role = succession(library, (*takeover.leaders, takeover.vehicle))
        except ValueError:  # a chain this library cannot follow (a decision-maker other than vehicle 0 at first)
            return None
        formation = takeover.formation or rerooted.spec.base  # told nothing yet: the mission starts in the base
        if formation not in rerooted.names:
            return None
        brain = DecisionBrain(rerooted, route, scenario.decision, geometry, resume_in=formation, pilot=takeover.pilot)
        return RolePermutedBrain(brain, vehicle_of_role)

    return take_over


def wreck_guard(scenario: Scenario) -> WreckGuard:
    """The decision-maker's guard against silent fleet mates, sized from the scenario's vehicle."""
    accel = scenario.vehicle.actuator.accel_max_mps2
    return WreckGuard(scenario.vehicle.bounding_radius_m, accel if accel is not None else DEFAULT_DECEL_MPS2)


def library_path(name: str, scenario: Scenario) -> Path:
    """A bare name ("paper", "line7") is a library shipped in fleetctl/formations;
    anything else is a file path, relative paths taken from the scenario file's
    folder (so a scenario and its library travel together)."""
    if "/" not in name and not name.endswith(".toml"):
        return paper_library_path().with_name(f"{name}.toml")
    path = Path(name)
    return path if path.is_absolute() else Path(scenario.source_dir or ".") / path


def load_library(name: str, scenario: Scenario) -> FormationLibrary:
    """The scenario's formation library, checked against its fleet.  Errors in
    the library name the library file; a missing one names the scenario's key."""
    path = library_path(name, scenario)
    source = str(path)
    try:
        table = load_toml(path)
    except MissingFileError:
        raise SettingsError(scenario.source or scenario.name, "decision.library", f"no formation library {name!r} (looked for {path})") from None
    lib = FormationLibrary.from_table(table, source=source)
    if lib.spec.vehicles != scenario.vehicle_count:
        raise SettingsError(source, "vehicles", f"library is for {lib.spec.vehicles} vehicles, scenario {scenario.name!r} has {scenario.vehicle_count}")
    if abs(lib.spec.vehicle_width_m - scenario.vehicle.width_m) > 1e-9:
        raise SettingsError(source, "vehicle_width_m", f"library vehicle width {lib.spec.vehicle_width_m} m differs from the scenario's {scenario.vehicle.width_m} m")
    return lib
