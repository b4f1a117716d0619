"""Fleet messages and their wire codec.

These are what crosses Zenoh between vehicles.  The codec is a fixed
little-endian layout with a magic, a version and a message type, so a node can
reject a payload from another program, an older build or a truncated frame
before it looks at a single field.  ``decode`` raises :class:`MessageError`
naming the message and the field; it never returns half-parsed data.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

MAGIC = b"FC"
VERSION = 1

_HEADER = struct.Struct("<2sBBHI")  # magic, version, type, sender id, seq
_LEADER_STATE = struct.Struct("<d5d")  # stamp, x, y, theta, v, w
_FORMATION_HEAD = struct.Struct("<dHB16s")  # stamp, leader id, n slots, formation name
_SLOT = struct.Struct("<H4d")  # follower id, lx, ly, dlx/dt, dly/dt

TYPE_LEADER_STATE = 1
TYPE_FORMATION = 2

MAX_SLOTS = 255
MAX_COORD_M = 1.0e6  # a fleet frame larger than 1000 km is a corrupted value
MAX_SPEED = 100.0


class MessageError(ValueError):
    def __init__(self, message: str, field: str, detail: str):
        self.message_type = message
        self.field = field
        super().__init__(f"{message}.{field}: {detail}")


@dataclass(frozen=True)
class LeaderState:
    """The leader's pose and body speeds, stamped with the leader's clock."""

    sender: int
    seq: int
    stamp_s: float
    x: float
    y: float
    theta: float
    v: float
    w: float


@dataclass(frozen=True)
class Slot:
    follower: int
    lx: float
    ly: float
    rate_x: float = 0.0
    rate_y: float = 0.0


@dataclass(frozen=True)
class FormationCommand:
    """Which slot each follower of ``leader`` holds (leader frame, guide point)."""

    sender: int
    seq: int
    stamp_s: float
    leader: int
    formation: str
    slots: tuple[Slot, ...]


def _finite(name: str, fld: str, value: float, bound: float) -> float:
    if not math.isfinite(value):
        raise MessageError(name, fld, f"not finite ({value})")
    if abs(value) > bound:
        raise MessageError(name, fld, f"out of range (|{value}| > {bound})")
    return value


def encode_leader_state(m: LeaderState) -> bytes:
    return _HEADER.pack(MAGIC, VERSION, TYPE_LEADER_STATE, m.sender, m.seq) + _LEADER_STATE.pack(
        m.stamp_s, m.x, m.y, m.theta, m.v, m.w
    )


def encode_formation(m: FormationCommand) -> bytes:
    if len(m.slots) > MAX_SLOTS:
        raise MessageError("FormationCommand", "slots", f"{len(m.slots)} > {MAX_SLOTS}")
    name = m.formation.encode("utf-8")
    if len(name) > 16:
        raise MessageError("FormationCommand", "formation", "name longer than 16 bytes")
    parts = [
        _HEADER.pack(MAGIC, VERSION, TYPE_FORMATION, m.sender, m.seq),
        _FORMATION_HEAD.pack(m.stamp_s, m.leader, len(m.slots), name),
    ]
    parts += [_SLOT.pack(s.follower, s.lx, s.ly, s.rate_x, s.rate_y) for s in m.slots]
    return b"".join(parts)


def decode(payload: bytes) -> LeaderState | FormationCommand:
    """Decode any fleet message; raises :class:`MessageError` on anything malformed."""
    buf = bytes(payload)
    if len(buf) < _HEADER.size:
        raise MessageError("Header", "length", f"{len(buf)} bytes, need {_HEADER.size}")
    magic, version, mtype, sender, seq = _HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise MessageError("Header", "magic", f"{magic!r} is not {MAGIC!r}")
    if version != VERSION:
        raise MessageError("Header", "version", f"{version}, this build speaks {VERSION}")
    body = buf[_HEADER.size :]
    if mtype == TYPE_LEADER_STATE:
        return _decode_leader_state(body, sender, seq)
    if mtype == TYPE_FORMATION:
        return _decode_formation(body, sender, seq)
    raise MessageError("Header", "type", f"unknown message type {mtype}")


def _decode_leader_state(body: bytes, sender: int, seq: int) -> LeaderState:
    name = "LeaderState"
    if len(body) != _LEADER_STATE.size:
        raise MessageError(name, "length", f"{len(body)} bytes, need {_LEADER_STATE.size}")
    stamp, x, y, th, v, w = _LEADER_STATE.unpack(body)
    _finite(name, "stamp_s", stamp, 1e12)
    _finite(name, "x", x, MAX_COORD_M)
    _finite(name, "y", y, MAX_COORD_M)
    _finite(name, "theta", th, 4 * math.pi)
    _finite(name, "v", v, MAX_SPEED)
    _finite(name, "w", w, MAX_SPEED)
    return LeaderState(sender, seq, stamp, x, y, th, v, w)


def _decode_formation(body: bytes, sender: int, seq: int) -> FormationCommand:
    name = "FormationCommand"
    if len(body) < _FORMATION_HEAD.size:
        raise MessageError(name, "length", f"{len(body)} bytes, need at least {_FORMATION_HEAD.size}")
    stamp, leader, n, raw_name = _FORMATION_HEAD.unpack_from(body)
    _finite(name, "stamp_s", stamp, 1e12)
    expected = _FORMATION_HEAD.size + n * _SLOT.size
    if len(body) != expected:
        raise MessageError(name, "slots", f"{n} slots need {expected} bytes, got {len(body)}")
    try:
        formation = raw_name.rstrip(b"\0").decode("utf-8")
    except UnicodeDecodeError:
        raise MessageError(name, "formation", "not UTF-8") from None
    slots = []
    seen = set()
    for i in range(n):
        fid, lx, ly, rx, ry = _SLOT.unpack_from(body, _FORMATION_HEAD.size + i * _SLOT.size)
        if fid in seen:
            raise MessageError(name, f"slots[{i}].follower", f"duplicate follower {fid}")
        seen.add(fid)
        for fld, val, bound in (("lx", lx, MAX_COORD_M), ("ly", ly, MAX_COORD_M), ("rate_x", rx, MAX_SPEED), ("rate_y", ry, MAX_SPEED)):
            _finite(name, f"slots[{i}].{fld}", val, bound)
        slots.append(Slot(fid, lx, ly, rx, ry))
    return FormationCommand(sender, seq, stamp, leader, formation, tuple(slots))
