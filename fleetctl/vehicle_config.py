"""VEHICLE.toml: what one vehicle computer runs (``fleetctl vehicle --config``).

Validated like a scenario (:func:`fleetctl.settings.from_table`: unknown keys,
wrong types and out-of-range values name the file and the key).  Example
files are in ``deploy/vehicles/``; paths inside a file are relative to it.

The fleet's mission, controller gains and vehicle limits come from the
``mission`` scenario (a built-in name or a path), so every vehicle of a fleet
reads the same one; the decision-maker also runs its brain.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleetctl import registry
from fleetctl.core.messages import MAX_VEHICLES
from fleetctl.settings import SettingsError, field, load_file
from fleetctl.transport.keys import FleetKeys

CLOCKS = ("monotonic", "wall")


@dataclass(frozen=True)
class Timings:
    leader_state_s: float = field(0.3, gt=0.0, le=5.0, doc="a leader state older than this stops a follower (the command watchdog)")
    order_s: float = field(0.3, gt=0.0, le=5.0, doc="a decision-maker's order older than this stops a sub-fleet leader")
    own_pose_s: float = field(0.5, gt=0.0, le=5.0, doc="an own pose older than this is no pose: stop")
    fleet_state_s: float = field(0.5, gt=0.0, le=5.0, doc="the decision-maker ignores vehicle states older than this")
    formation_period_s: float = field(0.5, gt=0.0, le=10.0, doc="formation commands repeated this often without a change")
    leader_lease_s: float = field(0.5, gt=0.0, le=10.0, doc="the decision-maker silent this long: its successor takes over")
    max_clock_skew_s: float = field(0.25, ge=0.0, le=10.0, doc="a message stamped further ahead of this vehicle's clock is refused")


@dataclass(frozen=True)
class ZenohSettings:
    config_file: str = field("", doc="Zenoh JSON5 config (multicast scouting off, explicit endpoints); relative to this file")
    mode: str = field("client", choices=("peer", "client"), doc="without config_file: the session's mode")
    connect: tuple[str, ...] = field((), doc="without config_file: endpoints to connect to, e.g. tcp/10.0.0.1:7447")
    listen: tuple[str, ...] = field((), doc="without config_file: endpoints to listen on (a peer must listen)")

    def __post_init__(self) -> None:
        if not self.config_file and not self.connect:
            raise ValueError("zenoh: give config_file, or connect endpoints")


@dataclass(frozen=True)
class VehicleConfig:
    vehicle_id: int = field(ge=0, lt=MAX_VEHICLES, doc="this vehicle's id in the fleet (0..fleet size - 1)")
    fleet: str = field(doc="fleet name: the Zenoh keys are fleet/<fleet>/...")
    mission: str = field(doc="scenario (built-in name or path, relative to this file) the fleet drives")
    role: str = field("follower", choices=("leader", "follower"), doc="leader: this vehicle is the decision-maker")
    decision_maker: int = field(0, ge=0, lt=MAX_VEHICLES, doc="the vehicle id of the fleet's decision-maker")
    rate_hz: float = field(20.0, ge=1.0, le=200.0, doc="control rate")
    clock: str = field("monotonic", choices=CLOCKS, doc="monotonic: one machine; wall: vehicles on synchronised clocks (chrony/PTP)")
    timings: Timings = field(default_factory=Timings)
    zenoh: ZenohSettings = field(default_factory=lambda: ZenohSettings(connect=("tcp/127.0.0.1:7447",)))
    driver: dict[str, Any] = field(default_factory=dict, doc="[driver] type = one of the registered drivers; the other keys are that driver's settings")
    # where the file came from, for the paths inside it; set by load_vehicle_config, not a key
    source_dir: str = dataclasses.field(default="", init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        FleetKeys(self.fleet)  # ValueError names the rule
        if (self.role == "leader") != (self.vehicle_id == self.decision_maker):
            raise ValueError(f"role {self.role!r} but decision_maker is {self.decision_maker} and vehicle_id {self.vehicle_id}")
        if self.timings.leader_state_s <= 2.0 / self.rate_hz:  # a state is up to a period old when used, and the command holds one more
            raise ValueError(f"timings.leader_state_s ({self.timings.leader_state_s:g} s) must exceed two control periods "
                             f"(2 / rate_hz = {2.0 / self.rate_hz:g} s), or every follower stops")

    @property
    def driver_type(self) -> str:
        return self.driver["type"]

    @property
    def driver_table(self) -> dict[str, Any]:
        return {k: v for k, v in self.driver.items() if k != "type"}

    def path(self, name: str) -> Path:
        p = Path(name)
        return p if p.is_absolute() else Path(self.source_dir or ".") / p


def load_vehicle_config(path: str | Path) -> VehicleConfig:
    source = str(path)
    cfg = load_file(VehicleConfig, path)
    kind = cfg.driver.get("type")
    if kind not in registry.available():
        raise SettingsError(source, "driver.type", f"{kind!r} is not a driver; available: {', '.join(registry.available())}")
    object.__setattr__(cfg, "source_dir", str(Path(path).resolve().parent))
    return cfg
