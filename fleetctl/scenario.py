"""Scenario files: what to simulate, validated on load.

A scenario is a TOML file (see docs/scenarios.md).  Built-ins ship in
``fleetctl/scenarios/``; ``load_scenario`` takes a built-in name or a path.
Validation is strict: an unknown key, a wrong type or an out-of-range value
raises :class:`~fleetctl.settings.SettingsError` naming the file and the key,
which the CLI turns into exit status 2.  So do a fleet that would start in
contact (slots closer than a vehicle plus a gap) and a run bigger than the
bounds of :mod:`fleetctl.limits` (checked again after ``--vehicles``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from fleetctl.core.control import ControllerGains, VehicleLimits
from fleetctl.core.decision_settings import DecisionSettings
from fleetctl.core.follower import LEADER_STATE_TIMEOUT_S
from fleetctl.core.formations import MIN_SLOT_GAP_M
from fleetctl.core.frenet import repeated_point
from fleetctl.core.geometry import slot_pose_world
from fleetctl.limits import (
    MAX_CONTACT_TESTS, MAX_COORDINATE_M, MAX_PHYSICS_STEPS, MAX_POINTS_PER_POLYLINE, MAX_RAY_TESTS,
    MAX_RECORDED_VEHICLE_TICKS, MAX_SCAN_CELLS, MAX_VEHICLES,
)
from fleetctl.settings import FieldError, SettingsError, field, from_table, load_toml
from sim_backend.range_sensor import RangeSensorSpec
from sim_backend.vehicle import ActuatorModel
from sim_backend.world import WorldSpec

BUILTIN_PACKAGE = "fleetctl.scenarios"
_XY = {"ge": -MAX_COORDINATE_M, "le": MAX_COORDINATE_M}  # bounds of every position a file gives


@dataclass(frozen=True)
class VehicleSpec:
    width_m: float = field(2.0, gt=0.0, le=20.0, doc="vehicle width e (m); the footprint is a disc of this diameter")
    length_m: float | None = field(None, gt=0.0, le=50.0, doc="if given, the footprint is a length x width rectangle")
    guide_offset_m: float = field(0.5, gt=0.0, le=10.0, doc="d: axle midpoint to guide point (m)")
    v_max_mps: float = field(5.0, gt=0.0, le=50.0, doc="maximum forward speed")
    v_min_mps: float = field(0.0, ge=-50.0, le=0.0, doc="minimum speed; 0 forbids reversing")
    w_max_radps: float = field(2.0, gt=0.0, le=20.0, doc="maximum yaw rate")
    actuator: ActuatorModel = field(default_factory=ActuatorModel, doc="actuator dynamics")

    @property
    def limits(self) -> VehicleLimits:
        return VehicleLimits(self.guide_offset_m, self.v_max_mps, self.v_min_mps, self.w_max_radps)

    @property
    def bounding_radius_m(self) -> float:
        if self.length_m is None:
            return self.width_m / 2.0
        return math.hypot(self.width_m, self.length_m) / 2.0


@dataclass(frozen=True)
class SimSpec:
    duration_s: float = field(60.0, gt=0.0, le=86400.0, doc="simulated time")
    physics_dt_s: float = field(0.01, gt=0.0, le=0.1, doc="physics integration step")
    control_period_s: float = field(0.05, gt=0.0, le=1.0, doc="control period of every vehicle (multiple of physics_dt_s)")
    command_latency_s: float = field(0.0, ge=0.0, le=1.0, doc="age of the leader state when a follower acts on it")
    latency_compensation: bool = field(True, doc="followers predict the leader forward over the message age")
    pose_noise_m: float = field(0.0, ge=0.0, le=5.0, doc="std dev of each vehicle's own position estimate")
    heading_noise_rad: float = field(0.0, ge=0.0, le=1.0, doc="std dev of each vehicle's own heading estimate")
    settle_tolerance_m: float = field(0.1, gt=0.0, le=10.0, doc="slot error that counts as settled")

    def __post_init__(self):
        ratio = self.control_period_s / self.physics_dt_s
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError("sim.control_period_s must be a whole multiple of sim.physics_dt_s")
        # a follower uses a state command_latency_s + up to one period old, and its command holds one more period
        if self.command_latency_s + 2.0 * self.control_period_s >= LEADER_STATE_TIMEOUT_S:
            raise ValueError(f"sim.command_latency_s + 2 x sim.control_period_s must stay below the followers' "
                             f"{LEADER_STATE_TIMEOUT_S:g} s leader-state watchdog, or every follower stops")


@dataclass(frozen=True)
class RouteSegment:
    duration_s: float = field(gt=0.0, le=86400.0, doc="how long the segment lasts")
    v_mps: float = field(ge=-50.0, le=50.0, doc="leader speed")
    w_radps: float = field(0.0, ge=-20.0, le=20.0, doc="leader yaw rate")


@dataclass(frozen=True)
class RouteSpec:
    segments: tuple[RouteSegment, ...] = field((), max_len=MAX_POINTS_PER_POLYLINE, limit="MAX_POINTS_PER_POLYLINE", doc="scripted leader (v, w); after the last one the leader keeps it")
    blend_s: float = field(2.0, ge=0.0, le=60.0, doc="cosine blend between segments, so (v, w) are smooth")


@dataclass(frozen=True)
class FleetSpec:
    leader_start: tuple[float, float, float] = field(**_XY, doc="leader (x, y, theta) at t=0")
    leader_speed_mps: float = field(0.0, ge=-50.0, le=50.0, doc="leader's initial speed")
    slots_x: tuple[float, ...] = field((), max_len=MAX_VEHICLES - 1, limit="MAX_VEHICLES", **_XY, doc="l_x' of each follower (guide point, leader frame)")
    slots_y: tuple[float, ...] = field((), max_len=MAX_VEHICLES - 1, limit="MAX_VEHICLES", **_XY, doc="l_y' of each follower")
    vehicles: int | None = field(None, ge=1, le=MAX_VEHICLES, limit="MAX_VEHICLES", doc="generate a line abreast of this many vehicles instead of slots")
    spacing_m: float = field(5.0, gt=0.0, le=1000.0, doc="spacing of a generated line abreast")
    follower_starts: tuple[tuple[float, float, float], ...] = field((), max_len=MAX_VEHICLES - 1, limit="MAX_VEHICLES", **_XY, doc="followers' (x, y, theta) at t=0")
    start_offset_m: tuple[float, float] = field((0.0, 0.0), **_XY, doc="without follower_starts: offset of each start from its slot, leader frame")
    start_jitter_m: float = field(0.0, ge=0.0, le=100.0, doc="seeded random start offset added per follower")

    def __post_init__(self):
        if self.vehicles is not None:
            if self.slots_x or self.slots_y:
                raise ValueError("give either fleet.vehicles or fleet.slots_x/slots_y, not both")
        elif len(self.slots_x) != len(self.slots_y):
            raise ValueError(f"fleet.slots_x has {len(self.slots_x)} entries but fleet.slots_y has {len(self.slots_y)}")
        if self.follower_starts and len(self.follower_starts) != self.follower_count:
            raise ValueError(f"fleet.follower_starts has {len(self.follower_starts)} entries for {self.follower_count} followers")

    @property
    def follower_count(self) -> int:
        return self.vehicles - 1 if self.vehicles is not None else len(self.slots_x)

    def slots(self) -> np.ndarray:
        if self.vehicles is None:
            return np.column_stack([self.slots_x, self.slots_y]).reshape(-1, 2)
        # line abreast, alternating right/left outwards: -s, +s, -2s, +2s, ...
        k = np.arange(1, self.vehicles)
        side = np.where(k % 2 == 1, -1.0, 1.0)
        return np.column_stack([np.zeros(len(k)), side * ((k + 1) // 2) * self.spacing_m])


@dataclass(frozen=True)
class MissionSpec:
    waypoints: tuple[tuple[float, float], ...] = field(
        min_len=2, max_len=MAX_POINTS_PER_POLYLINE, limit="MAX_POINTS_PER_POLYLINE", **_XY, doc="the mission route [[x, y], ...]: coarse, along the road")

    def __post_init__(self):
        k = repeated_point(np.asarray(self.waypoints))
        if k is not None:
            raise FieldError(f"waypoints[{k}]", f"coincides with waypoint {k - 1}: the route would have a zero-length segment")


@dataclass(frozen=True)
class Scenario:
    name: str = field(doc="scenario name, reported in metrics.json")
    description: str = field("", doc="one line for `fleetctl sim --list`")
    seed: int = field(0, ge=0, doc="default seed (the CLI's --seed overrides it)")
    vehicle: VehicleSpec = field(default_factory=VehicleSpec)
    sim: SimSpec = field(default_factory=SimSpec)
    controller: ControllerGains = field(default_factory=ControllerGains)
    fleet: FleetSpec | None = field(None, doc="required")
    route: RouteSpec = field(default_factory=RouteSpec)
    world: WorldSpec = field(default_factory=WorldSpec)
    mission: MissionSpec | None = field(None, doc="route of a leader driven by the decision layer")
    sensor: RangeSensorSpec | None = field(None, doc="range scanner on every vehicle")
    decision: DecisionSettings | None = field(None, doc="run the influence-factor decision layer instead of [route]")
    # where the file came from (errors name it, paths inside it are relative to its folder); not keys
    source: str = dataclasses.field(default="", init=False, repr=False, compare=False)
    source_dir: str = dataclasses.field(default="", init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.fleet is None:
            raise ValueError("missing required table [fleet]")
        if self.decision is not None and (self.mission is None or self.sensor is None):
            raise ValueError("a scenario with [decision] needs [mission] and [sensor] too")
        brake, accel = (self.decision.steering.brake_mps2 if self.decision else None), self.vehicle.actuator.accel_max_mps2
        if brake is not None and accel is not None and brake > accel:
            # the stop cap counts on it: a leader that cannot brake so hard stops past its stop point
            raise ValueError(f"decision.steering.brake_mps2 = {brake:g} m/s^2 is more than the vehicle's actuator.accel_max_mps2 = {accel:g}: it cannot brake that hard")

    @property
    def vehicle_count(self) -> int:
        return self.fleet.follower_count + 1

    def initial_poses(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """(n, 3) axle poses at t=0, vehicle 0 the leader."""
        f = self.fleet
        lead = np.array(f.leader_start, dtype=float)
        if f.follower_starts:
            followers = np.array(f.follower_starts, dtype=float).reshape(-1, 3)
        else:
            slots = self.fleet.slots() + np.array(f.start_offset_m)
            if f.start_jitter_m > 0.0:
                rng = rng or np.random.default_rng(self.seed)
                slots = slots + rng.uniform(-f.start_jitter_m, f.start_jitter_m, slots.shape)
            followers = slot_pose_world(slots, lead, self.vehicle.guide_offset_m).reshape(-1, 3)
        return np.vstack([lead[None, :], followers])


def builtin_names() -> list[str]:
    files = resources.files(BUILTIN_PACKAGE)
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a scenario file by path."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists() or path.is_symlink():
        sc = parse_scenario(load_toml(path), source=str(path))
        object.__setattr__(sc, "source_dir", str(path.resolve().parent))
        return sc
    if name_or_path in builtin_names():
        ref = resources.files(BUILTIN_PACKAGE) / f"{name_or_path}.toml"
        with resources.as_file(ref) as p:
            return parse_scenario(load_toml(p), source=f"built-in:{name_or_path}")
    raise SettingsError(name_or_path, "", f"no such file or built-in scenario (built-ins: {', '.join(builtin_names())})")


def parse_scenario(table: dict, source: str = "") -> Scenario:
    sc = from_table(Scenario, table, source=source)
    object.__setattr__(sc, "source", source)
    check_scenario(sc)
    return sc


def with_vehicles(s: Scenario, vehicles: int) -> Scenario:
    """The same scenario with a generated line abreast of ``vehicles`` vehicles."""
    if not 1 <= vehicles <= MAX_VEHICLES:
        raise SettingsError("--vehicles", "", f"must be between 1 and {MAX_VEHICLES} (MAX_VEHICLES); got {vehicles}")
    fleet = dataclasses.replace(s.fleet, vehicles=vehicles, slots_x=(), slots_y=(), follower_starts=())
    out = dataclasses.replace(s, fleet=fleet, name=f"{s.name}@{vehicles}")
    for attr in ("source", "source_dir"):
        object.__setattr__(out, attr, getattr(s, attr))
    check_scenario(out)
    return out


def check_scenario(sc: Scenario) -> None:
    """What the schema cannot say: the fleet starts apart and the run is bounded."""
    _check_fleet_apart(sc)
    _check_budget(sc)


def _check_fleet_apart(sc: Scenario) -> None:
    """Slots at least a vehicle (plus a gap) apart from each other and from the
    leader, with every vehicle on the leader's heading as in formation; and, if
    the starts are deterministic, no two vehicles touching at t=0."""
    veh, fleet = sc.vehicle, sc.fleet
    slots = fleet.slots()
    if len(slots) == 0:
        return
    # axle positions in the leader's frame: a slot is a guide point, d ahead of its axle
    axles = np.vstack([[0.0, 0.0], slots - [veh.guide_offset_m, 0.0]])
    names = ["the leader", *(f"follower {i}" for i in range(1, len(axles)))]
    gap = np.abs(axles[:, None] - axles[None])
    if veh.length_m is None:  # discs
        short = np.hypot(gap[..., 0], gap[..., 1]) < veh.width_m + MIN_SLOT_GAP_M - 1e-9
        need = f"the vehicle width {veh.width_m} m + {MIN_SLOT_GAP_M} m"
    else:  # aligned rectangles are apart if apart along x or along y
        short = (gap[..., 0] < veh.length_m + MIN_SLOT_GAP_M - 1e-9) & (gap[..., 1] < veh.width_m + MIN_SLOT_GAP_M - 1e-9)
        need = f"{veh.length_m} x {veh.width_m} m vehicles + {MIN_SLOT_GAP_M} m"
    short[np.tril_indices(len(axles))] = False
    if short.any():
        i, j = np.argwhere(short)[0]
        key = "fleet.spacing_m" if fleet.vehicles is not None else f"fleet.slots_y[{j - 1}]"
        raise SettingsError(sc.source, key, f"{names[i]} and {names[j]} are closer at their slots than {need}")
    if fleet.start_jitter_m > 0.0:
        return  # seeded starts: contacts at t=0 are the run's to report
    poses = sc.initial_poses()
    d = np.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))
    d[np.tril_indices(len(poses))] = np.inf
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    if d[i, j] < 2.0 * veh.bounding_radius_m:
        key = "fleet.follower_starts" if fleet.follower_starts else "fleet.start_offset_m"
        raise SettingsError(sc.source, key, f"{names[i]} and {names[j]} start {d[i, j]:.2f} m apart, on top of each other")


def _check_budget(sc: Scenario) -> None:
    """Time and memory of a run, bounded by :mod:`fleetctl.limits`."""
    sim, n = sc.sim, sc.vehicle_count
    steps = math.ceil(sim.duration_s / sim.physics_dt_s - 1e-9)
    ticks = math.floor(sim.duration_s / sim.control_period_s + 1e-9) + 1
    segments = sum(len(b.points) - 1 for b in sc.world.boundaries) + sum(len(o.points) for o in sc.world.obstacles)
    checks = (
        ("sim.physics_dt_s", steps, MAX_PHYSICS_STEPS, "MAX_PHYSICS_STEPS",
         f"duration_s / physics_dt_s = {steps} physics steps"),
        ("sim.duration_s", n * ticks, MAX_RECORDED_VEHICLE_TICKS, "MAX_RECORDED_VEHICLE_TICKS",
         f"{n} vehicles x {ticks} control ticks = {n * ticks} recorded vehicle-ticks"),
        ("sim.duration_s", n * (n + segments) * steps, MAX_CONTACT_TESTS, "MAX_CONTACT_TESTS",
         f"{n} vehicles x ({n} vehicles + {segments} world segments) x {steps} physics steps = {n * (n + segments) * steps:.2e} contact tests"),
    )
    if sc.sensor is not None:
        rays = sc.sensor.sectors * sc.sensor.rays_per_sector
        cells = n * rays * max(segments, 1)
        scans = math.floor(sim.duration_s * min(sc.sensor.rate_hz, 1.0 / sim.control_period_s)) + 1
        checks += (
            ("sensor", cells, MAX_SCAN_CELLS, "MAX_SCAN_CELLS",
             f"{n} vehicles x {rays} rays x {segments} world segments = {cells} ray tests per scan"),
            ("sensor.rate_hz", cells * scans, MAX_RAY_TESTS, "MAX_RAY_TESTS",
             f"{cells} ray tests x {scans} scans = {cells * scans:.2e} ray tests"),
        )
    for key, value, limit, name, what in checks:
        if value > limit:
            raise SettingsError(sc.source, key, f"{what}, more than the limit of {limit:.3g} ({name}, see docs/scenarios.md)")
