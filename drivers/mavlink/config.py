"""Validated settings of the MAVLink driver (a ``[driver]`` table of a node config)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from drivers.mavlink.codec import DIALECTS
from drivers.mavlink.transport import parse_url
from fleetctl.limits import MAX_SIGNING_KEY_BYTES
from fleetctl.settings import SettingsError, field, read_bytes


@dataclass(frozen=True)
class MavlinkSettings:
    url: str = field("udpout:127.0.0.1:14550", doc="udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT or /dev/ttyX:BAUD")
    dialect: str = field("ardupilotmega", choices=DIALECTS, doc="MAVLink 2 dialect module, chosen here, never from the environment")
    system_id: int = field(245, ge=1, le=255, doc="our MAVLink system id")
    component_id: int = field(191, ge=1, le=255, doc="our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)")
    target_system: int = field(0, ge=0, le=255, doc="autopilot system id; 0 = the first autopilot heard")
    target_component: int = field(1, ge=0, le=255, doc="autopilot component id (1 = MAV_COMP_ID_AUTOPILOT1)")
    heartbeat_period_s: float = field(1.0, gt=0.0, le=10.0, doc="our HEARTBEAT period (MAVLink: 1 Hz)")
    heartbeat_timeout_s: float = field(3.0, gt=0.0, le=60.0, doc="autopilot silent this long = FAULT (3 missed at 1 Hz)")
    ack_timeout_s: float = field(1.0, gt=0.0, le=30.0, doc="wait for COMMAND_ACK / confirming HEARTBEAT before a retry")
    command_retries: int = field(3, ge=0, le=20, doc="retries of a mode or arm command before FAULT")
    px4_prestream_s: float = field(1.2, ge=0.0, le=10.0, doc="PX4: stream setpoints this long before asking for OFFBOARD")
    prestream_rate_hz: float = field(10.0, gt=2.0, le=100.0, doc="rate of zero setpoints during the PX4 handshake (PX4 needs > 2 Hz)")
    reconnect_backoff_s: float = field(1.0, gt=0.0, le=60.0, doc="first wait after a FAULT before handshaking again (doubles)")
    reconnect_backoff_max_s: float = field(10.0, gt=0.0, le=600.0, doc="cap of the doubling reconnect wait")
    reacquire_after_mode_loss: bool = field(False, doc="if the autopilot leaves GUIDED/OFFBOARD or disarms under us, take it back (default: stay in FAULT; a human may have taken over)")
    disarm_on_close: bool = field(False, doc="send a disarm command when the driver is closed")
    setpoint_timeout_s: float = field(0.3, ge=0.0, le=5.0, doc="set on connect as the autopilot's GUID_TIMEOUT (ArduPilot) / COM_OF_LOSS_T (PX4) and confirmed by PARAM_VALUE, so the vehicle stops this soon after our process dies; 0 = leave the autopilot's own (firmware without the parameter, e.g. Rover 4.x's fixed 3 s)")
    signing_key_file: str = field("", doc="file with the 32-byte MAVLink 2 signing key (raw, or 64 hex digits); empty = no signing")
    signing_link_id: int = field(0, ge=0, le=255, doc="our signing link id")
    accept_unsigned: bool = field(False, doc="with signing on, still accept unsigned frames (migration only)")
    degraded_window_s: float = field(5.0, gt=0.0, le=600.0, doc="health is DEGRADED while rejections happened this recently")
    max_speed_mps: float = field(20.0, gt=0.0, le=100.0, doc="commands beyond this are refused (stop sent instead)")
    max_yaw_rate_radps: float = field(10.0, gt=0.0, le=100.0, doc="yaw-rate commands beyond this are refused (stop sent instead)")

    def __post_init__(self):
        parse_url(self.url)  # raises ValueError -> SettingsError naming the table
        if 0.0 < self.setpoint_timeout_s < 0.1:
            raise ValueError("setpoint_timeout_s must be 0 (leave it) or >= 0.1 s (GUID_TIMEOUT's minimum)")
        if self.reconnect_backoff_max_s < self.reconnect_backoff_s:
            raise ValueError("reconnect_backoff_max_s must be >= reconnect_backoff_s")


def read_signing_key(path: str | Path) -> bytes:
    """A 32-byte key from ``path``: 32 raw bytes, or 64 hex digits (whitespace ignored).
    Anything else is a :class:`~fleetctl.settings.SettingsError` naming the file."""
    raw = read_bytes(path, MAX_SIGNING_KEY_BYTES)
    if len(raw) == 32:
        return raw
    text = b"".join(raw.split())
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SettingsError(str(path), "", f"a MAVLink signing key is 32 raw bytes or 64 hex digits, this file has {len(raw)} bytes")
