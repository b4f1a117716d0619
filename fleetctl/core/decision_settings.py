"""Settings of the influence-factor decision layer (the scenario's ``[decision]``
table), shared by the decision-maker's brain and every sub-fleet pilot."""

from __future__ import annotations

from dataclasses import dataclass

from fleetctl.core.corridor import CorridorSettings
from fleetctl.core.estimation import EstimatorSettings
from fleetctl.core.influence import InfluenceSettings
from fleetctl.core.steering import SteeringSettings
from fleetctl.settings import field


@dataclass(frozen=True)
class DecisionSettings:
    cruise_speed_mps: float = field(2.0, gt=0.0, le=50.0, doc="v_0 of eqs. 30 and 40: the fleet's speed on an open road")
    library: str = field("paper", doc="formation library: a shipped name ('paper', 'line7') or a TOML path relative to the scenario file")
    slot_speed_mps: float = field(1.0, gt=0.0, le=10.0, doc="fastest a slot moves in its leader's frame during a change")
    obstacle_trigger_m: float = field(30.0, gt=0.0, le=200.0, doc="an obstacle confirmed this close ahead triggers the split decision")
    merge_gap_spacings: float = field(2.0, gt=0.0, le=20.0, doc="sub-fleets merge only once their leaders are this many base spacings or less from their base-formation places along the road")
    catch_up_mps: float = field(0.5, ge=0.0, le=10.0, doc="while split, a lagging sub-fleet drives up to this much faster than its steering speed (scaled by it), a leading one as much slower; the vehicle's v_max still caps it")
    catch_up_gain: float = field(0.2, gt=0.0, le=10.0, doc="speed change per metre of along-road gap (1/s), before the catch_up_mps bound")
    restore_hold_s: float = field(2.0, ge=0.0, le=60.0, doc="a wider formation must fit this long before the fleet widens")
    widen_dwell_s: float = field(6.0, ge=0.0, le=120.0, doc="no widening this soon after a narrowing change (lane estimates on a bend fluctuate)")
    lane_min_width_m: float = field(2.5, gt=0.0, le=50.0, doc="free gaps narrower than this are not lanes")
    use_eq31: bool = field(True, doc="bound the spacing by eq. 31 as well as by the measured width")
    influence: InfluenceSettings = field(default_factory=lambda: InfluenceSettings(B=20.0, B1=20.0))
    corridor: CorridorSettings = field(default_factory=CorridorSettings)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    steering: SteeringSettings = field(default_factory=SteeringSettings)
