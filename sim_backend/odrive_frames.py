"""The emulator's own CANSimple codec (axis side), written apart from ``drivers``.

Layouts as in ODrive's published ``odrive-cansimple.dbc`` (firmware 0.5.6):
id = node << 5 | cmd (11 bit); little-endian uint32 / float32 fields.
The tests check these bytes against that DBC with cantools, so both this
codec and the driver's are held to the published definition, not to each other.
"""

from __future__ import annotations

import math
import struct

# cmd ids an axis acts on or sends
CMD_HEARTBEAT = 0x01
CMD_ESTOP = 0x02
CMD_SET_AXIS_STATE = 0x07
CMD_ENCODER_ESTIMATES = 0x09
CMD_SET_CONTROLLER_MODE = 0x0B
CMD_SET_INPUT_VEL = 0x0D
CMD_CLEAR_ERRORS = 0x18
AXIS_TO_MASTER = frozenset({0x01, 0x03, 0x04, 0x05, 0x09, 0x0A, 0x14, 0x15, 0x17, 0x1C, 0x1D})

STATE_IDLE = 1
STATE_CLOSED_LOOP = 8
CONTROL_VELOCITY = 2
CONTROL_POSITION = 3
INPUT_PASSTHROUGH = 1
INPUT_VEL_RAMP = 2

# Axis error bits, firmware 0.5.x (DBC VAL_ table Axis_Error)
ERR_INVALID_STATE = 0x1
ERR_WATCHDOG_TIMER_EXPIRED = 0x800
ERR_ESTOP_REQUESTED = 0x4000

# Linux can/error.h class bit carried by an error frame's id
CAN_ERR_BUSOFF = 0x40


def frame_id(node: int, cmd: int) -> int:
    return (node & 0x3F) << 5 | (cmd & 0x1F)


def split(arb_id: int) -> tuple[int, int]:
    return (arb_id >> 5) & 0x3F, arb_id & 0x1F


def heartbeat(axis_error: int, state: int, motor_flag: bool = False, encoder_flag: bool = False,
              controller_flag: bool = False, trajectory_done: bool = False) -> bytes:
    last = (1 if controller_flag else 0) | (0x80 if trajectory_done else 0)
    return (axis_error & 0xFFFFFFFF).to_bytes(4, "little") + bytes([state & 0xFF, int(motor_flag), int(encoder_flag), last])


def encoder_estimates(pos_turns: float, vel_turns_s: float) -> bytes:
    return struct.pack("<2f", pos_turns, vel_turns_s)


def read_u32(data: bytes, offset: int = 0) -> int:
    return int.from_bytes(data[offset : offset + 4], "little")


def read_finite_f32(data: bytes, offset: int = 0) -> float | None:
    (value,) = struct.unpack_from("<f", data, offset)
    return value if math.isfinite(value) else None
