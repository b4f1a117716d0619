"""Fleet messages and their wire codec (docs/protocol.md is the reference).

Every message starts with one fixed little-endian header: a magic, the
protocol version, the message type, the sender's vehicle id, the leader epoch
the sender believes in, a per-sender sequence number and the sender's stamp.
So a node can reject a payload from another program, an older build or a
truncated frame before it looks at a single field.  ``decode`` raises
:class:`MessageError` naming the message and the field; it never returns
half-parsed data.  Messages are named tuples: immutable, and cheap enough to
build that decoding a fleet's states every tick stays in microseconds.  Every limit (:data:`MAX_VEHICLES`, :data:`MAX_SECTORS`) is
one the encoder enforces too, and :data:`MAX_MESSAGE_BYTES` is the size of the
largest legal message, which every transport's payload limit must admit.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

from fleetctl.core.pilot import SubFleetOrder, SubFleetReport

MAGIC = b"FC"
VERSION = 4  # 3: PilotOrder carries fit_m; 4: FormationCommand's held flag

_HEADER = struct.Struct("<2sBBHIId")  # magic, version, type, sender, epoch, seq, stamp
_VEHICLE_STATE = struct.Struct("<5dHB")  # x, y, theta, v, w, leader, health
_STATE_WIRE = struct.Struct(_HEADER.format + _VEHICLE_STATE.format[1:])  # both in one: every vehicle sends one per tick
_FORMATION = struct.Struct("<HH4d16sBHd")  # vehicle, leader, lx, ly, dlx/dt, dly/dt, formation name, flags, successor, mission t
_SCAN_HEAD = struct.Struct("<4dH")  # first bearing, increment, min range, max range, sectors
_ORDER = struct.Struct("<H16sB6d")  # vehicle, formation name, side, spacing, w_l, w_r, n_pref, gap, fit
_REPORT = struct.Struct("<B9d")  # flags, n_lo, n_hi, n, n_target, alpha_l, alpha_r, beta, W_1, W_2

TYPE_VEHICLE_STATE = 1
TYPE_FORMATION = 2
TYPE_SCAN = 3
TYPE_ORDER = 4
TYPE_REPORT = 5

MAX_VEHICLES = 1024  # vehicle ids are 0..MAX_VEHICLES-1
MAX_SECTORS = 1024
MAX_NAME_BYTES = 16
MAX_COORD_M = 1.0e6  # a fleet frame larger than 1000 km is a corrupted value
MAX_SPEED = 100.0
MAX_STAMP_S = 1.0e12
FLAG_IN_TRANSITION = 1
FLAG_HELD = 2  # FormationCommand: the slot is where the vehicle stands, rigid in the leader's frame
FLAG_OBSTACLE_AHEAD = 1
SIDES = (None, "left", "right")  # side byte of a PilotOrder
MAX_FACTOR = 1.0e6  # influence factors are unbounded in principle; beyond this they are corrupted values

# health byte <-> fleetctl.core.interfaces.HealthState values
HEALTH_CODES = ("connecting", "ok", "degraded", "fault", "stopped")
HEALTH_CODE = {name: code for code, name in enumerate(HEALTH_CODES)}

MAX_MESSAGE_BYTES = max(
    _HEADER.size + _VEHICLE_STATE.size,
    _HEADER.size + _FORMATION.size,
    _HEADER.size + _SCAN_HEAD.size + 4 * MAX_SECTORS,
    _HEADER.size + _ORDER.size,
    _HEADER.size + _REPORT.size,
)


class MessageError(ValueError):
    def __init__(self, message: str, field: str, detail: str):
        self.message_type = message
        self.field = field
        super().__init__(f"{message}.{field}: {detail}")


class VehicleState(NamedTuple):
    """One vehicle's pose and body speeds, stamped with its own clock.

    Every vehicle publishes it at the control rate; a follower steers by its
    leader's.  ``leader`` is the vehicle this one follows, its own id when it
    leads a (sub-)fleet; ``health`` indexes :data:`HEALTH_CODES`."""

    sender: int
    seq: int
    stamp_s: float
    x: float
    y: float
    theta: float
    v: float
    w: float
    leader: int = 0
    health: int = 1
    epoch: int = 0

    @property
    def leads(self) -> bool:
        return self.leader == self.sender


class FormationCommand(NamedTuple):
    """The decision-maker's word to one vehicle: follow ``leader`` at (lx, ly) in
    the leader's frame (guide point), the slot moving at (rate_x, rate_y);
    ``leader == vehicle`` means "you lead a (sub-)fleet" (and a zero slot).
    One per vehicle, on that vehicle's key: each decodes only its own.
    ``successor`` takes over if the decision-maker falls silent (the sender
    itself: nobody); ``mission_t_s`` is the mission's clock when it was sent,
    so a successor resumes the mission where it was."""

    sender: int
    seq: int
    stamp_s: float
    vehicle: int
    leader: int
    lx: float
    ly: float
    rate_x: float = 0.0
    rate_y: float = 0.0
    formation: str = ""
    in_transition: bool = False
    successor: int = 0
    mission_t_s: float = 0.0
    epoch: int = 0
    held: bool = False  # the slot is where the vehicle stands (a hold): rigid in the leader's frame, never read along its trail


class ScanMessage(NamedTuple):
    """A :class:`~fleetctl.core.interfaces.RangeScan` on the wire (NaN: no return)."""

    sender: int
    seq: int
    stamp_s: float
    first_bearing_rad: float
    increment_rad: float
    min_range_m: float
    max_range_m: float
    ranges_m: tuple[float, ...]
    epoch: int = 0


class PilotOrder(NamedTuple):
    """The decision-maker's order to the sub-fleet leader ``vehicle``: what to pilot."""

    sender: int
    seq: int
    stamp_s: float
    vehicle: int
    order: SubFleetOrder
    epoch: int = 0


class PilotReport(NamedTuple):
    """A sub-fleet leader's report of its lane and factors to the decision-maker."""

    sender: int
    seq: int
    stamp_s: float
    report: SubFleetReport
    epoch: int = 0


Message = VehicleState | FormationCommand | ScanMessage | PilotOrder | PilotReport
STAMP_FIELD = 2  # stamp_s's position in every message (sender, seq, stamp_s, ...): for readers on a hot path


def _finite(name: str, fld: str, value: float, bound: float) -> float:
    if not math.isfinite(value):
        raise MessageError(name, fld, f"not finite ({value})")
    if abs(value) > bound:
        raise MessageError(name, fld, f"out of range (|{value}| > {bound})")
    return value


def _vehicle_id(name: str, fld: str, value: int) -> int:
    if not 0 <= value < MAX_VEHICLES:
        raise MessageError(name, fld, f"vehicle id {value} not in 0..{MAX_VEHICLES - 1}")
    return value


def _header(mtype: int, m) -> bytes:
    _vehicle_id(type(m).__name__, "sender", m.sender)
    return _HEADER.pack(MAGIC, VERSION, mtype, m.sender, m.epoch, m.seq & 0xFFFFFFFF, m.stamp_s)


def encode_vehicle_state(m: VehicleState) -> bytes:
    return encode_state_fields(*m)


def encode_state_fields(sender: int, seq: int, stamp_s: float, x: float, y: float, theta: float, v: float, w: float,
                        leader: int = 0, health: int = 1, epoch: int = 0) -> bytes:
    """:func:`encode_vehicle_state` of ``VehicleState(sender, seq, ...)`` (the same
    fields in the same order) without building the message: every vehicle sends
    one per tick, and the named tuple would be built only to be taken apart."""
    if not 0 <= sender < MAX_VEHICLES:  # the test inline
        _vehicle_id("VehicleState", "sender", sender)
    return _STATE_WIRE.pack(MAGIC, VERSION, TYPE_VEHICLE_STATE, sender, epoch, seq & 0xFFFFFFFF, stamp_s, x, y, theta, v, w, leader, health)


def _name(message: str, text: str) -> bytes:
    """A formation name for the wire: UTF-8, NUL-padded, so no NUL of its own."""
    try:
        name = text.encode("utf-8")
    except UnicodeEncodeError:  # a lone surrogate: no UTF-8 for it
        raise MessageError(message, "formation", "name is not valid UTF-8 text") from None
    if len(name) > MAX_NAME_BYTES:
        raise MessageError(message, "formation", f"name longer than {MAX_NAME_BYTES} bytes")
    if b"\0" in name:
        raise MessageError(message, "formation", "name contains NUL")
    return name


def encode_formation(m: FormationCommand) -> bytes:
    name = _name("FormationCommand", m.formation)
    flags = (FLAG_IN_TRANSITION if m.in_transition else 0) | (FLAG_HELD if m.held else 0)
    return _header(TYPE_FORMATION, m) + _FORMATION.pack(m.vehicle, m.leader, m.lx, m.ly, m.rate_x, m.rate_y, name, flags, m.successor, m.mission_t_s)


def encode_scan(m: ScanMessage) -> bytes:
    n = len(m.ranges_m)
    if n > MAX_SECTORS:
        raise MessageError("ScanMessage", "ranges_m", f"{n} sectors > {MAX_SECTORS}")
    head = _SCAN_HEAD.pack(m.first_bearing_rad, m.increment_rad, m.min_range_m, m.max_range_m, n)
    return _header(TYPE_SCAN, m) + head + struct.pack(f"<{n}f", *m.ranges_m)


def encode_order(m: PilotOrder) -> bytes:
    o = m.order
    name = _name("PilotOrder", o.formation)
    if o.side not in SIDES:
        raise MessageError("PilotOrder", "side", f"{o.side!r} is not one of {SIDES}")
    return _header(TYPE_ORDER, m) + _ORDER.pack(m.vehicle, name, SIDES.index(o.side), o.spacing, o.w_l, o.w_r, o.n_pref, o.gap_m, o.fit_m)


def encode_report(m: PilotReport) -> bytes:
    r = m.report
    flags = FLAG_OBSTACLE_AHEAD if r.obstacle_ahead else 0
    return _header(TYPE_REPORT, m) + _REPORT.pack(flags, r.n_lo, r.n_hi, r.n, r.n_target, r.alpha_l, r.alpha_r, r.beta, r.W_1, r.W_2)


def decode(payload: bytes) -> Message:
    """Decode any fleet message; raises :class:`MessageError` on anything malformed."""
    buf = payload if isinstance(payload, bytes) else bytes(payload)
    if len(buf) == _STATE_WIRE.size:
        # the message of every vehicle at every tick: header and body in one unpack;
        # anything but a well-formed state header takes the general path, which names the fault
        magic, version, mtype, sender, epoch, seq, stamp, *body = _STATE_WIRE.unpack_from(buf)
        if magic == MAGIC and version == VERSION and mtype == TYPE_VEHICLE_STATE:
            if sender >= MAX_VEHICLES or not abs(stamp) <= MAX_STAMP_S:  # _check_sender_stamp's tests inline, it names the field
                _check_sender_stamp("VehicleState", sender, stamp)
            return _vehicle_state((sender, seq, stamp), epoch, *body)
    if len(buf) > MAX_MESSAGE_BYTES:
        raise MessageError("Header", "length", f"{len(buf)} bytes, the largest message is {MAX_MESSAGE_BYTES}")
    if len(buf) < _HEADER.size:
        raise MessageError("Header", "length", f"{len(buf)} bytes, need {_HEADER.size}")
    magic, version, mtype, sender, epoch, seq, stamp = _HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise MessageError("Header", "magic", f"{magic!r} is not {MAGIC!r}")
    if version != VERSION:
        raise MessageError("Header", "version", f"{version}, this build speaks {VERSION}")
    entry = _DECODERS.get(mtype)
    if entry is None:
        raise MessageError("Header", "type", f"unknown message type {mtype}")
    name, decoder = entry
    _check_sender_stamp(name, sender, stamp)
    return decoder(buf, (sender, seq, stamp), epoch)


def _check_sender_stamp(name: str, sender: int, stamp: float) -> None:
    if sender >= MAX_VEHICLES:
        _vehicle_id(name, "sender", sender)
    if not abs(stamp) <= MAX_STAMP_S:  # also catches NaN
        _finite(name, "stamp_s", stamp, MAX_STAMP_S)


class DecodeOnce:
    """:func:`decode` for a transport that hands one payload to many subscribers
    (the lockstep bus gives every follower of a leader the same bytes object):
    each distinct payload is decoded once and every caller gets the same
    message.  That is :func:`decode`'s result exactly, since decoding is a pure
    function of the bytes and messages are immutable.  Failures are not kept:
    each caller gets its own :class:`MessageError`."""

    def __init__(self, capacity: int = 4096):
        self.capacity = capacity  # payloads remembered; a tick's worth is plenty, older ones never come again
        self._memo: dict[bytes, Message] = {}

    def decode(self, payload: bytes) -> Message:
        """The same as calling the instance; pass this bound method where it is called per
        message (an instance's ``__call__`` goes through a slower slot lookup)."""
        if type(payload) is not bytes:  # unhashable or mutable: no memo
            return decode(payload)
        msg = self._memo.get(payload)
        if msg is None:
            msg = decode(payload)
            if len(self._memo) >= self.capacity:
                self._memo.clear()
            self._memo[payload] = msg
        return msg

    __call__ = decode


def _decode_vehicle_state(buf: bytes, head: tuple, epoch: int) -> VehicleState:
    name = "VehicleState"
    if len(buf) != _HEADER.size + _VEHICLE_STATE.size:
        raise MessageError(name, "length", f"{len(buf) - _HEADER.size} bytes, need {_VEHICLE_STATE.size}")
    return _vehicle_state(head, epoch, *_VEHICLE_STATE.unpack_from(buf, _HEADER.size))


def _vehicle_state(head: tuple, epoch: int, x: float, y: float, th: float, v: float, w: float, leader: int, health: int) -> VehicleState:
    """A VehicleState from its unpacked body, every field checked."""
    name = "VehicleState"
    # one comparison chain on the hot path (NaN fails every comparison); the slow path names the field
    if not (abs(x) <= MAX_COORD_M and abs(y) <= MAX_COORD_M and abs(th) <= 4 * math.pi and abs(v) <= MAX_SPEED and abs(w) <= MAX_SPEED):
        for fld, val, bound in (("x", x, MAX_COORD_M), ("y", y, MAX_COORD_M), ("theta", th, 4 * math.pi), ("v", v, MAX_SPEED), ("w", w, MAX_SPEED)):
            _finite(name, fld, val, bound)
    if leader >= MAX_VEHICLES:
        _vehicle_id(name, "leader", leader)
    if health >= len(HEALTH_CODES):
        raise MessageError(name, "health", f"unknown health code {health}")
    # VehicleState(...) without the named tuple's Python-level __new__ (which is this tuple.__new__): decoded every tick
    return tuple.__new__(VehicleState, (*head, x, y, th, v, w, leader, health, epoch))


def _decode_formation(buf: bytes, head: tuple, epoch: int) -> FormationCommand:
    name = "FormationCommand"
    if len(buf) != _HEADER.size + _FORMATION.size:
        raise MessageError(name, "length", f"{len(buf) - _HEADER.size} bytes, need {_FORMATION.size}")
    vehicle, leader, lx, ly, rx, ry, raw_name, flags, successor, mission_t = _FORMATION.unpack_from(buf, _HEADER.size)
    _vehicle_id(name, "vehicle", vehicle)
    _vehicle_id(name, "leader", leader)
    _vehicle_id(name, "successor", successor)
    _finite(name, "mission_t_s", mission_t, MAX_STAMP_S)
    for fld, val, bound in (("lx", lx, MAX_COORD_M), ("ly", ly, MAX_COORD_M), ("rate_x", rx, MAX_SPEED), ("rate_y", ry, MAX_SPEED)):
        _finite(name, fld, val, bound)
    if flags & ~(FLAG_IN_TRANSITION | FLAG_HELD):
        raise MessageError(name, "flags", f"unknown flags 0x{flags:02x}")
    try:
        formation = raw_name.rstrip(b"\0").decode("utf-8")
    except UnicodeDecodeError:
        raise MessageError(name, "formation", "not UTF-8") from None
    return FormationCommand(*head, vehicle, leader, lx, ly, rx, ry, formation, bool(flags & FLAG_IN_TRANSITION), successor, mission_t, epoch,
                            bool(flags & FLAG_HELD))


def _decode_scan(buf: bytes, head: tuple, epoch: int) -> ScanMessage:
    name = "ScanMessage"
    body = buf[_HEADER.size :]
    if len(body) < _SCAN_HEAD.size:
        raise MessageError(name, "length", f"{len(body)} bytes, need at least {_SCAN_HEAD.size}")
    first, inc, lo, hi, n = _SCAN_HEAD.unpack_from(body)
    if n > MAX_SECTORS:
        raise MessageError(name, "ranges_m", f"{n} sectors > {MAX_SECTORS}")
    if len(body) != _SCAN_HEAD.size + 4 * n:
        raise MessageError(name, "ranges_m", f"{n} sectors need {_SCAN_HEAD.size + 4 * n} bytes, got {len(body)}")
    _finite(name, "first_bearing_rad", first, 4 * math.pi)
    _finite(name, "increment_rad", inc, 2 * math.pi)
    _finite(name, "min_range_m", lo, MAX_COORD_M)
    _finite(name, "max_range_m", hi, MAX_COORD_M)
    if not 0.0 <= lo < hi:
        raise MessageError(name, "max_range_m", f"range limits {lo}..{hi} are not 0 <= min < max")
    ranges = struct.unpack_from(f"<{n}f", body, _SCAN_HEAD.size)
    for i, r in enumerate(ranges):
        if not math.isnan(r) and not lo <= r <= hi:  # NaN is "no return", anything else is a distance
            raise MessageError(name, f"ranges_m[{i}]", f"{r} outside {lo}..{hi}")
    return ScanMessage(*head, first, inc, lo, hi, ranges, epoch)


def _decode_order(buf: bytes, head: tuple, epoch: int) -> PilotOrder:
    name = "PilotOrder"
    if len(buf) != _HEADER.size + _ORDER.size:
        raise MessageError(name, "length", f"{len(buf) - _HEADER.size} bytes, need {_ORDER.size}")
    vehicle, raw_name, side, spacing, w_l, w_r, n_pref, gap, fit = _ORDER.unpack_from(buf, _HEADER.size)
    _vehicle_id(name, "vehicle", vehicle)
    try:
        formation = raw_name.rstrip(b"\0").decode("utf-8")
    except UnicodeDecodeError:
        raise MessageError(name, "formation", "not UTF-8") from None
    if side >= len(SIDES):
        raise MessageError(name, "side", f"unknown side code {side}")
    for fld, val, bound in (("spacing", spacing, MAX_COORD_M), ("w_l", w_l, MAX_COORD_M), ("w_r", w_r, MAX_COORD_M), ("fit_m", fit, MAX_COORD_M)):
        _finite(name, fld, val, bound)
        if val < 0.0:
            raise MessageError(name, fld, f"negative ({val})")
    _finite(name, "n_pref", n_pref, MAX_COORD_M)
    _finite(name, "gap_m", gap, MAX_COORD_M)
    return PilotOrder(*head, vehicle, SubFleetOrder(formation, spacing, SIDES[side], w_l, w_r, n_pref, gap, fit), epoch)


def _decode_report(buf: bytes, head: tuple, epoch: int) -> PilotReport:
    name = "PilotReport"
    if len(buf) != _HEADER.size + _REPORT.size:
        raise MessageError(name, "length", f"{len(buf) - _HEADER.size} bytes, need {_REPORT.size}")
    flags, *values = _REPORT.unpack_from(buf, _HEADER.size)
    if flags & ~FLAG_OBSTACLE_AHEAD:
        raise MessageError(name, "flags", f"unknown flags 0x{flags:02x}")
    for fld, val in zip(SubFleetReport._fields[:2] + SubFleetReport._fields[3:], values):
        if not math.isnan(val):  # NaN: not known yet; anything else is a number in range
            _finite(name, fld, val, MAX_FACTOR if fld.startswith(("alpha", "beta")) else MAX_COORD_M)
    n_lo, n_hi, n, n_target, a_l, a_r, beta, w1, w2 = values
    return PilotReport(*head, SubFleetReport(n_lo, n_hi, bool(flags & FLAG_OBSTACLE_AHEAD), n, n_target, a_l, a_r, beta, w1, w2), epoch)


_DECODERS = {
    TYPE_VEHICLE_STATE: ("VehicleState", _decode_vehicle_state),
    TYPE_FORMATION: ("FormationCommand", _decode_formation),
    TYPE_SCAN: ("ScanMessage", _decode_scan),
    TYPE_ORDER: ("PilotOrder", _decode_order),
    TYPE_REPORT: ("PilotReport", _decode_report),
}
