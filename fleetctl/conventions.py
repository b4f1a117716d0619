"""Numbering rules that two programs must agree on, written once.

``fleetctl sitl`` (the emulator side) and ``fleetctl launch`` / the deploy
configs (the driver side) both derive a vehicle's ports and CAN node ids
from here, so a change to a rule cannot leave one side behind.  The Zenoh
key space has its own single home, :class:`fleetctl.transport.keys.FleetKeys`.
"""

from __future__ import annotations

PORT_STRIDE = 10  # vehicle i's ports start at base + 10*i, like ArduPilot SITL instances (5760, 5770, ...)
SCAN_PORT_OFFSET = 5  # base + 10*i + 5: the scanner stream of a vehicle without a MAVLink autopilot link
MAX_PORT = 65535
CAN_VEHICLES_PER_BUS = 32  # CANSimple node ids 0..63, two axes per vehicle


def mavlink_port(base: int, vehicle: int) -> int:
    """UDP (and TCP) port of vehicle ``vehicle``'s emulated autopilot."""
    return base + PORT_STRIDE * vehicle


def scan_port(base: int, vehicle: int) -> int:
    """UDP port on which vehicle ``vehicle``'s scanner source receives OBSTACLE_DISTANCE."""
    return base + PORT_STRIDE * vehicle + SCAN_PORT_OFFSET


def last_port(base: int, vehicles: int) -> int:
    """The highest port a fleet of ``vehicles`` uses from ``base``."""
    return scan_port(base, vehicles - 1)


def can_node_ids(vehicle: int) -> tuple[int, int]:
    """(left, right) CANSimple node ids of vehicle ``vehicle``'s two ODrive axes on a shared bus."""
    if not 0 <= vehicle < CAN_VEHICLES_PER_BUS:
        raise ValueError(f"vehicle {vehicle}: one CAN bus has node ids for vehicles 0..{CAN_VEHICLES_PER_BUS - 1}")
    return 2 * vehicle, 2 * vehicle + 1
