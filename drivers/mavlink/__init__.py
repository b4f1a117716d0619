"""MAVLink 2 driver (ArduPilot Rover GUIDED / PX4 OFFBOARD) for the fleet's
MotionDriver, PoseSource and RangeSource interfaces.

Modules: :mod:`.transport` (URLs, sockets, serial), :mod:`.codec` (framing,
CRC, signing, encoders), :mod:`.frames` (NED/FRD <-> fleet frames),
:mod:`.link` (connection state machine), :mod:`.driver` (the driver),
:mod:`.bench` (follower-cycle benchmark).
"""

from drivers.mavlink.config import MavlinkSettings
from drivers.mavlink.driver import MavlinkDriver
from drivers.mavlink.link import LinkState

__all__ = ["LinkState", "MavlinkDriver", "MavlinkSettings"]
