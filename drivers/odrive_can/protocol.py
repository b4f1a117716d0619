"""ODrive CANSimple frame codec (firmware 0.5.x), master side.

Layouts follow ODrive's published ``odrive-cansimple.dbc`` (VERSION "0.5.6",
a copy is in ``tests/data``): 11-bit arbitration id ``node_id << 5 | cmd_id``,
node ids 0..63, every multi-byte field little-endian, floats IEEE float32.

Decoding never trusts the frame: :func:`decode` either returns a typed value
or raises :class:`FrameError` whose ``reason`` is a short counter name, so the
driver can count rejects by kind without parsing messages.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

NODE_ID_MAX = 0x3F
CMD_MASK = 0x1F

# Command ids (cmd_id field), from the published DBC / can-protocol docs.
HEARTBEAT = 0x01
ESTOP = 0x02
GET_MOTOR_ERROR = 0x03
GET_ENCODER_ERROR = 0x04
SET_AXIS_NODE_ID = 0x06
SET_AXIS_STATE = 0x07
GET_ENCODER_ESTIMATES = 0x09
SET_CONTROLLER_MODE = 0x0B
SET_INPUT_VEL = 0x0D
SET_LIMITS = 0x0F
REBOOT = 0x16
CLEAR_ERRORS = 0x18
GET_CONTROLLER_ERROR = 0x1D

# Ids a master sends and an axis only receives: seeing them on the bus is
# normal (another master, or our own echo on udp_multicast), not bad input.
MASTER_TO_AXIS = frozenset({ESTOP, SET_AXIS_NODE_ID, SET_AXIS_STATE, 0x08, SET_CONTROLLER_MODE, 0x0C, SET_INPUT_VEL,
                            0x0E, SET_LIMITS, 0x10, 0x11, 0x12, 0x13, REBOOT, CLEAR_ERRORS, 0x19, 0x1A, 0x1B})

# Axis_State values (VAL_ table of Axis_State).
AXIS_STATE_UNDEFINED = 0
AXIS_STATE_IDLE = 1
AXIS_STATE_CLOSED_LOOP_CONTROL = 8
AXIS_STATE_NAMES = {0: "UNDEFINED", 1: "IDLE", 2: "STARTUP_SEQUENCE", 3: "FULL_CALIBRATION_SEQUENCE",
                    4: "MOTOR_CALIBRATION", 6: "ENCODER_INDEX_SEARCH", 7: "ENCODER_OFFSET_CALIBRATION",
                    8: "CLOSED_LOOP_CONTROL", 9: "LOCKIN_SPIN", 10: "ENCODER_DIR_FIND", 11: "HOMING",
                    12: "ENCODER_HALL_POLARITY_CALIBRATION", 13: "ENCODER_HALL_PHASE_CALIBRATION"}

CONTROL_MODE_VELOCITY_CONTROL = 2
INPUT_MODE_PASSTHROUGH = 1
INPUT_MODE_VEL_RAMP = 2

# Axis_Error bits (VAL_ table of Axis_Error, firmware 0.5.x).
AXIS_ERROR_NAMES = {0x1: "INVALID_STATE", 0x40: "MOTOR_FAILED", 0x80: "SENSORLESS_ESTIMATOR_FAILED",
                    0x100: "ENCODER_FAILED", 0x200: "CONTROLLER_FAILED", 0x800: "WATCHDOG_TIMER_EXPIRED",
                    0x1000: "MIN_ENDSTOP_PRESSED", 0x2000: "MAX_ENDSTOP_PRESSED", 0x4000: "ESTOP_REQUESTED",
                    0x20000: "HOMING_WITHOUT_ENDSTOP", 0x40000: "OVER_TEMP", 0x80000: "UNKNOWN_POSITION"}
AXIS_ERROR_WATCHDOG_TIMER_EXPIRED = 0x800

_U32 = struct.Struct("<I")
_U32X2 = struct.Struct("<II")
_F32X2 = struct.Struct("<ff")
_HEARTBEAT = struct.Struct("<IBBBB")  # axis error, axis state, motor flag, encoder flag, ctrl flag | traj done << 7


class FrameError(ValueError):
    """A frame we cannot use; ``reason`` names the counter it goes to."""

    def __init__(self, reason: str, detail: str):
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


@dataclass(frozen=True)
class Heartbeat:
    node: int
    axis_error: int
    axis_state: int
    motor_error_flag: bool
    encoder_error_flag: bool
    controller_error_flag: bool
    trajectory_done: bool


@dataclass(frozen=True)
class EncoderEstimates:
    node: int
    pos_turns: float
    vel_turns_s: float


def arbitration_id(node: int, cmd: int) -> int:
    if not 0 <= node <= NODE_ID_MAX:
        raise ValueError(f"ODrive node id {node} outside 0..{NODE_ID_MAX}")
    if not 0 <= cmd <= CMD_MASK:
        raise ValueError(f"CANSimple command id {cmd} outside 0..{CMD_MASK}")
    return node << 5 | cmd


def split_id(arb_id: int) -> tuple[int, int]:
    return arb_id >> 5, arb_id & CMD_MASK


def axis_error_text(bits: int) -> str:
    names = [name for bit, name in AXIS_ERROR_NAMES.items() if bits & bit]
    unknown = bits & ~sum(AXIS_ERROR_NAMES)
    if unknown:
        names.append(f"0x{unknown:x}")
    return "|".join(names) or "NONE"


# --- encoders: (arbitration id, payload) pairs; the caller wraps them in can.Message


def set_input_vel(node: int, vel_turns_s: float, torque_ff: float = 0.0) -> tuple[int, bytes]:
    if not (math.isfinite(vel_turns_s) and math.isfinite(torque_ff)):
        raise ValueError("Set_Input_Vel needs finite values")
    return arbitration_id(node, SET_INPUT_VEL), _F32X2.pack(vel_turns_s, torque_ff)


def set_axis_state(node: int, state: int) -> tuple[int, bytes]:
    # DBC: Axis_Requested_State 0|32, DLC 8 (upper 4 bytes unused).
    return arbitration_id(node, SET_AXIS_STATE), _U32X2.pack(state, 0)


def set_controller_mode(node: int, control_mode: int, input_mode: int) -> tuple[int, bytes]:
    return arbitration_id(node, SET_CONTROLLER_MODE), _U32X2.pack(control_mode, input_mode)


def clear_errors(node: int) -> tuple[int, bytes]:
    return arbitration_id(node, CLEAR_ERRORS), b""


# --- decoders


def decode_heartbeat(node: int, data: bytes) -> Heartbeat:
    if len(data) != _HEARTBEAT.size:
        raise FrameError("bad_dlc", f"Heartbeat from node {node} has {len(data)} bytes, need {_HEARTBEAT.size}")
    err, state, motor, enc, last = _HEARTBEAT.unpack(data)
    return Heartbeat(node, err, state, bool(motor & 1), bool(enc & 1), bool(last & 1), bool(last & 0x80))


def decode_encoder_estimates(node: int, data: bytes) -> EncoderEstimates:
    if len(data) != _F32X2.size:
        raise FrameError("bad_dlc", f"Get_Encoder_Estimates from node {node} has {len(data)} bytes, need 8")
    pos, vel = _F32X2.unpack(data)
    if not (math.isfinite(pos) and math.isfinite(vel)):
        raise FrameError("non_finite", f"Get_Encoder_Estimates from node {node}: pos={pos} vel={vel}")
    return EncoderEstimates(node, pos, vel)


def decode(arb_id: int, data: bytes, *, is_extended: bool = False, is_remote: bool = False,
           is_error: bool = False) -> Heartbeat | EncoderEstimates | None:
    """Decode one received data frame from an axis.

    Returns None for frames that are legitimately not for a master (commands
    from a master, remote requests); raises :class:`FrameError` for frames
    that are wrong.  The caller filters node ids.
    """
    if is_error:
        raise FrameError("error_frame", f"error frame class 0x{arb_id:x}")
    if is_extended or not 0 <= arb_id <= 0x7FF:
        raise FrameError("bad_id", f"id 0x{arb_id:x} is not an 11-bit CANSimple id")
    node, cmd = split_id(arb_id)
    if is_remote:
        return None  # a request from some master; axes answer those, we do not
    if cmd == HEARTBEAT:
        return decode_heartbeat(node, data)
    if cmd == GET_ENCODER_ESTIMATES:
        return decode_encoder_estimates(node, data)
    if cmd in MASTER_TO_AXIS:
        return None
    raise FrameError("unknown_cmd", f"cmd 0x{cmd:02x} from node {node} is not handled")
