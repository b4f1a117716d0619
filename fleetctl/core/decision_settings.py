"""Settings of the influence-factor decision layer (the scenario's ``[decision]``
table), shared by the decision-maker's brain and every sub-fleet pilot.

Every length in these settings that depends on the size of things defaults to
a value *derived* from the fleet (:class:`FleetGeometry`: the vehicle's width
and guide offset, the library's spacing and margin, the sensor's range), so a
fleet of 0.6 m robots at 1 m spacing needs no ``[decision.*]`` tuning.  In a
file such a key is simply left out (its default is "absent": derived); a value
given overrides the derivation.  :func:`resolve_lengths` fills the derived
values in; the brain and the pilots only ever see resolved settings.  The
rules reproduce the lengths once tuned for the paper's 2 m vehicles at 5 m
spacing with a 60 m scanner (:data:`PAPER_GEOMETRY`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

from fleetctl.core.corridor import CorridorSettings
from fleetctl.core.estimation import EstimatorSettings
from fleetctl.core.influence import InfluenceSettings
from fleetctl.core.steering import SteeringSettings
from fleetctl.settings import field


@dataclass(frozen=True)
class FleetGeometry:
    """The sizes the decision layer's lengths are derived from."""

    vehicle_width_m: float  # e
    guide_offset_m: float  # d of the control law
    spacing_m: float  # the base formation's nominal spacing
    width_margin_m: float  # the library's clearance each side when checking a fit
    sensor_range_m: float  # the scanner's maximum range


PAPER_GEOMETRY = FleetGeometry(vehicle_width_m=2.0, guide_offset_m=0.5, spacing_m=5.0, width_margin_m=0.5, sensor_range_m=60.0)

_Rule = Callable[[FleetGeometry], float]
# (sub-table or "" for [decision] itself, key) -> how its default is derived; the
# field's doc says the same in words
DERIVED: dict[tuple[str, str], _Rule] = {
    ("", "obstacle_trigger_m"): lambda g: 0.5 * g.sensor_range_m,
    ("", "lane_min_width_m"): lambda g: g.vehicle_width_m + g.width_margin_m,
    ("", "stop_margin_m"): lambda g: 1.5 * g.vehicle_width_m + g.guide_offset_m,
    ("corridor", "lookahead_m"): lambda g: 0.75 * g.sensor_range_m,
    ("corridor", "max_lateral_m"): lambda g: 0.75 * g.sensor_range_m,
    ("corridor", "behind_m"): lambda g: 1.6 * g.spacing_m,
    ("corridor", "bin_m"): lambda g: g.vehicle_width_m / 16.0,
    ("corridor", "join_min_m"): lambda g: g.vehicle_width_m / 4.0,
    ("corridor", "min_gap_m"): lambda g: g.vehicle_width_m / 2.0,
    ("corridor", "near_ahead_m"): lambda g: 1.25 * g.vehicle_width_m,
    ("steering", "deadband_m"): lambda g: g.vehicle_width_m / 40.0,
    ("estimator", "corridor_half_width_m"): lambda g: 1.6 * g.spacing_m,
    ("estimator", "lookahead_m"): lambda g: g.sensor_range_m * 2.0 / 3.0,
    ("estimator", "cluster_min_gap_m"): lambda g: g.vehicle_width_m / 4.0,
    ("estimator", "boundary_min_length_m"): lambda g: g.spacing_m,
}


@dataclass(frozen=True)
class DecisionSettings:
    cruise_speed_mps: float = field(2.0, gt=0.0, le=50.0, doc="v_0 of eqs. 30 and 40: the fleet's speed on an open road")
    library: str = field("paper", doc="formation library: a shipped name ('paper', 'line7') or a TOML path relative to the scenario file")
    slot_speed_mps: float = field(1.0, gt=0.0, le=10.0, doc="fastest a slot moves in its leader's frame during a change")
    obstacle_trigger_m: float | None = field(None, gt=0.0, le=200.0, doc="an obstacle confirmed this close ahead of a sub-fleet holds the merge; absent: half the sensor range (30 m for a 60 m scanner)")
    merge_gap_spacings: float = field(2.0, gt=0.0, le=20.0, doc="sub-fleets merge only once their leaders are this many base spacings or less from their base-formation places along the road")
    catch_up_mps: float = field(0.5, ge=0.0, le=10.0, doc="while split, a lagging sub-fleet drives up to this much faster than its steering speed (scaled by it); a leading one is capped at cruise less catch_up_gain per metre ahead, down to a stop (it waits); the vehicle's v_max still caps it")
    catch_up_gain: float = field(0.2, gt=0.0, le=10.0, doc="speed change per metre of along-road gap (1/s), before the catch_up_mps bound")
    restore_hold_s: float = field(2.0, ge=0.0, le=60.0, doc="a wider formation must fit this long before the fleet widens")
    widen_dwell_s: float = field(6.0, ge=0.0, le=120.0, doc="no widening this soon after a narrowing change (lane estimates on a bend fluctuate)")
    lane_min_width_m: float | None = field(None, gt=0.0, le=50.0, doc="free gaps narrower than this are not lanes; absent: the vehicle width plus the library's width_margin_m (2.5 m for 2 m vehicles)")
    stop_margin_m: float | None = field(None, gt=0.0, le=50.0, doc="a (sub-)leader stops this far (along the road) before a surface in the strip its fleet sweeps; absent: 1.5 vehicle widths plus the guide offset (3.5 m for the paper's vehicles)")
    use_eq31: bool = field(True, doc="bound the spacing by eq. 31 as well as by the measured width")
    influence: InfluenceSettings = field(default_factory=lambda: InfluenceSettings(B=20.0, B1=20.0))
    corridor: CorridorSettings = field(default_factory=CorridorSettings)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    steering: SteeringSettings = field(default_factory=SteeringSettings)


def resolve_lengths(settings: DecisionSettings, geometry: FleetGeometry) -> DecisionSettings:
    """``settings`` with every derived length that was left absent (None) filled
    in from ``geometry``; lengths given explicitly are kept."""
    changes: dict[str, dict[str, float]] = {}
    for (table, key), rule in DERIVED.items():
        holder = getattr(settings, table) if table else settings
        if getattr(holder, key) is None:
            changes.setdefault(table, {})[key] = rule(geometry)
    subs = {table: dataclasses.replace(getattr(settings, table), **kv) for table, kv in changes.items() if table}
    return dataclasses.replace(settings, **changes.get("", {}), **subs)


def is_resolved(settings: DecisionSettings) -> bool:
    return all(getattr(getattr(settings, t) if t else settings, k) is not None for t, k in DERIVED)
