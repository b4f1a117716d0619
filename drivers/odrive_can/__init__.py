"""ODrive motor controllers over CAN (CANSimple), one axis per wheel of a
differential-drive vehicle.

Modules: :mod:`.protocol` (frame codec), :mod:`.kinematics` (wheel/body
speeds, odometry), :mod:`.config` (validated settings), :mod:`.bus` (opening
python-can buses with clear errors), :mod:`.driver` (the MotionDriver and
PoseSource), :mod:`.bench` (follower-cycle benchmark).
"""

from drivers.odrive_can.bus import BusOpenError
from drivers.odrive_can.config import BusConfig, OdriveCanConfig
from drivers.odrive_can.driver import OdriveCanDriver
from drivers.odrive_can.kinematics import DiffDriveGeometry

__all__ = ["BusConfig", "BusOpenError", "DiffDriveGeometry", "OdriveCanConfig", "OdriveCanDriver"]
