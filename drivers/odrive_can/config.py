"""Settings of the ODrive CAN driver (validated by :func:`fleetctl.settings.from_table`).

Example node-config table::

    [driver]
    left_node_id = 0
    right_node_id = 1
    start_pose = [0.0, 0.0, 0.0]
    [driver.bus]
    interface = "socketcan"
    channel = "can0"
    [driver.wheels]
    wheel_radius_m = 0.165
    track_width_m = 0.55
    gear_ratio = 20.0
    right_sign = -1
    [driver.scanner]          # optional: the vehicle's range scanner (drivers/odrive_can/scanner.py)
    udp_port = 5765
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from drivers.odrive_can.kinematics import DiffDriveGeometry
from drivers.odrive_can.scanner import ScannerConfig
from fleetctl.settings import field

INTERFACES = ("socketcan", "virtual", "udp_multicast")


@dataclass(frozen=True)
class BusConfig:
    """A python-can bus: ``can.Bus(interface=..., channel=..., **kwargs)``."""

    interface: str = field("socketcan", choices=INTERFACES, doc="python-can interface")
    channel: str = field("can0", doc="can0/vcan0 (socketcan), any name (virtual), multicast group (udp_multicast)")
    port: int | None = field(None, ge=1, le=65535, doc="udp_multicast UDP port (python-can default 43113)")
    hop_limit: int | None = field(None, ge=1, le=255, doc="udp_multicast TTL / hop limit (python-can default 1)")
    receive_own_messages: bool = field(False, doc="socketcan/virtual: loop our own frames back")

    def __post_init__(self) -> None:
        if not self.channel:
            raise ValueError("bus.channel must not be empty")

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``can.Bus``, only those the interface understands."""
        kw: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.interface == "udp_multicast":
            if self.port is not None:
                kw["port"] = self.port
            if self.hop_limit is not None:
                kw["hop_limit"] = self.hop_limit
        elif self.receive_own_messages:
            kw["receive_own_messages"] = True
        return kw


@dataclass(frozen=True)
class OdriveCanConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    wheels: DiffDriveGeometry = field(default_factory=DiffDriveGeometry)
    left_node_id: int = field(0, ge=0, le=63, doc="CANSimple node id of the left wheel's axis")
    right_node_id: int = field(1, ge=0, le=63, doc="CANSimple node id of the right wheel's axis")
    input_mode: str = field("passthrough", choices=("passthrough", "vel_ramp"), doc="ODrive input mode")
    heartbeat_period_s: float = field(0.1, gt=0.0, le=10.0, doc="axis heartbeat_rate_ms / 1000")
    heartbeat_timeout_periods: float = field(3.0, ge=1.0, le=100.0, doc="missing this many periods = FAULT")
    encoder_mode: str = field("cyclic", choices=("cyclic", "rtr"), doc="cyclic estimates, or request them by RTR")
    encoder_period_s: float = field(0.01, gt=0.0, le=10.0, doc="RTR request period (rtr mode)")
    max_motor_turns_s: float = field(50.0, gt=0.0, le=1000.0, doc="command limit per motor (turns/s)")
    max_odometry_step_turns: float = field(25.0, gt=0.0, doc="larger position jumps re-baseline odometry")
    start_pose: tuple[float, float, float] = field((0.0, 0.0, 0.0), doc="world pose (x, y, theta) at start")
    degraded_window_s: float = field(1.0, gt=0.0, le=60.0, doc="DEGRADED while rejects happened this recently")
    rearm_after_watchdog: bool = field(True, doc="an axis whose only error is WATCHDOG_TIMER_EXPIRED is cleared and put back in closed loop when the control loop commands again (the watchdog stopped the wheels while the loop was silent); every other axis error stays latched")
    scanner: ScannerConfig | None = field(None, doc="[driver.scanner]: a range scanner sending OBSTACLE_DISTANCE over UDP; absent: no scans")

    def __post_init__(self) -> None:
        if self.left_node_id == self.right_node_id:
            raise ValueError(f"left_node_id and right_node_id are both {self.left_node_id}")
