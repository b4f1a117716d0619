"""MAVLink 2 framing, CRC, signing checks and the few encoders the driver needs.

Why not ``mavutil``: importing it reads ``MAVLINK20`` / ``MAVLINK_DIALECT``
from the environment, picks a dialect module into a module global, and later
*writes* ``os.environ['MAVLINK20']`` when it sees a v2 frame.  A driver whose
wire format depends on the shell it was started from is not a driver.  So:

* the dialect module is imported explicitly from ``pymavlink.dialects.v20``
  (``WIRE_PROTOCOL_VERSION`` is a constant "2.0" there, so every frame we pack
  is MAVLink 2) and we build its ``MAVLink`` object ourselves over our own
  transport (``file=None``: we only ever ``pack``, never ``send``);
* the dialect module still reads ``MAV_IGNORE_CRC`` at import, so the
  :class:`Framer` checks the CRC itself before pymavlink sees a byte, and
  pymavlink's ``decode`` is used only to unpack an already-verified payload;
* signatures are checked here too (see :class:`SignatureVerifier` for why we
  do not use pymavlink's ``check_signature``).
"""

from __future__ import annotations

import hashlib
import hmac
import importlib
import struct
import time
from collections import Counter
from types import ModuleType

DIALECTS = ("ardupilotmega", "common")

MARKER_V2 = 0xFD
MARKER_V1 = 0xFE
HEADER_LEN = 10  # marker, len, incompat, compat, seq, sysid, compid, msgid(3)
CRC_LEN = 2
SIGNATURE_LEN = 13  # link id (1), timestamp (6), signature (6)
IFLAG_SIGNED = 0x01

# Signing timestamps count 10 us since 2015-01-01 00:00 UTC (MAVLink 2 signing spec).
SIGNING_EPOCH_UNIX_S = 1420070400
SIGNING_NEW_STREAM_SLACK = 60 * 100_000  # a new stream may lag our clock by 1 minute

# SET_POSITION_TARGET_LOCAL_NED.type_mask: a set bit means "ignore this field"
# (MAVLink POSITION_TARGET_TYPEMASK).  We use vx, vy and yaw_rate only:
#   bit 0-2  (0x007) X/Y/Z position ignored
#   bit 5    (0x020) VZ ignored (ground vehicle)
#   bit 6-8  (0x1C0) acceleration ignored
#   bit 10   (0x400) yaw ignored
#   bit 3, 4 (VX, VY) and bit 11 (YAW_RATE) clear: used.
# = 0x05E7 = 1511, ArduPilot Rover's documented "Use Vel+Yaw Rate" mask.
TYPE_MASK_VELOCITY_YAW_RATE = 0x0001 | 0x0002 | 0x0004 | 0x0020 | 0x0040 | 0x0080 | 0x0100 | 0x0400
MAV_FRAME_BODY_NED = 8


def load_dialect(name: str) -> ModuleType:
    """The MAVLink 2 module of dialect ``name`` (one of :data:`DIALECTS`)."""
    if name not in DIALECTS:
        raise ValueError(f"unsupported MAVLink dialect {name!r}; use one of {', '.join(DIALECTS)}")
    return importlib.import_module(f"pymavlink.dialects.v20.{name}")


def signing_timestamp_now(wall_s: float | None = None) -> int:
    now = time.time() if wall_s is None else wall_s
    return int(max(now - SIGNING_EPOCH_UNIX_S, 0.0) * 100_000)


def new_packer(dialect: ModuleType, system_id: int, component_id: int, key: bytes | None, link_id: int = 0):
    """A dialect ``MAVLink`` object used only to pack outgoing frames (signed if ``key``)."""
    mav = dialect.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    if key is not None:
        mav.signing.secret_key = bytes(key)
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_timestamp_now()
    return mav


def pack(mav, msg) -> bytes:
    """Frame ``msg`` with ``mav``'s sequence number and signing state; advance the sequence.

    (``MAVLink.send`` would also write to ``mav.file``; we send on our own transport.)
    """
    if mav.signing.sign_outgoing:
        # pymavlink adds only 1 (10 us) per frame; without this the stamp falls
        # behind the wall clock and a peer that starts a minute later rejects
        # our stream as stale
        mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp_now())
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return bytes(buf)


def crc_x25(dialect: ModuleType, data: bytes) -> int:
    return dialect.x25crc(data).crc


class SignatureVerifier:
    """MAVLink 2 signature and replay checks, done in the order that cannot be abused.

    pymavlink's ``check_signature`` records a stream's timestamp *before*
    comparing the signature, so one forged frame with a huge timestamp would
    lock the genuine stream out.  Here the HMAC is checked first and only an
    authentic frame advances the per-(link, system, component) timestamp;
    a frame whose timestamp is not newer than the last authentic one of its
    stream is a replay.
    """

    def __init__(self, key: bytes, now_timestamp: int | None = None):
        if len(key) != 32:
            raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(key)}")
        self._key = bytes(key)
        self.timestamp = signing_timestamp_now() if now_timestamp is None else now_timestamp
        self._streams: dict[tuple[int, int, int], int] = {}

    def check(self, frame: bytes) -> str | None:
        """None if ``frame`` (a complete signed MAVLink 2 frame) is authentic and new,
        else the counter name of the reason it is rejected."""
        sig = frame[-6:]
        expect = hashlib.sha256(self._key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(sig, expect):
            return "rejected_bad_signature"
        link_id = frame[-13]
        stamp = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])
        last = self._streams.get(stream)
        if last is not None and stamp <= last:
            return "rejected_replay"
        if last is None and stamp + SIGNING_NEW_STREAM_SLACK < self.timestamp:
            return "rejected_stale_timestamp"
        self._streams[stream] = stamp
        self.timestamp = max(self.timestamp, stamp)
        return None


class Framer:
    """Splits bytes into verified MAVLink 2 messages; never raises on input.

    Everything that is not a well-formed, CRC-correct (and, with signing,
    authentic) MAVLink 2 frame of a known message is counted in
    :attr:`counters` and skipped.  After a bad CRC we drop one byte and hunt
    for the next marker: a 0xFD inside garbage must not swallow the real
    frame that follows it.
    """

    def __init__(self, dialect: ModuleType, verifier: SignatureVerifier | None = None, accept_unsigned: bool = False):
        self.dialect = dialect
        self.verifier = verifier
        self.accept_unsigned = accept_unsigned
        self.counters: Counter[str] = Counter()
        self._buf = bytearray()
        # decoding only: no key here, so pymavlink does no signature work of its own
        self._decoder = dialect.MAVLink(None)
        self._map = dialect.mavlink_map

    def feed(self, data: bytes, *, datagram: bool = False) -> list:
        """Messages completed by ``data``.  With ``datagram`` the input is one
        whole UDP datagram: a frame cut off at its end is counted and dropped
        rather than glued to the next datagram."""
        self._buf += data
        out = []
        while self._buf:
            step = self._one(out)
            if step == 0:
                break
        if datagram and self._buf:
            self.counters["rejected_truncated"] += 1
            self._buf.clear()
        if len(self._buf) > 4096:  # only possible for a stream that never completes a frame
            self.counters["rejected_overflow"] += 1
            self._buf.clear()
        return out

    def _one(self, out: list) -> int:
        """Consume at most one frame (or one run of garbage); 0 = need more bytes."""
        buf = self._buf
        if buf[0] != MARKER_V2:
            nxt = buf.find(MARKER_V2, 1)
            skip = len(buf) if nxt < 0 else nxt
            self.counters["rejected_mavlink1" if buf[0] == MARKER_V1 else "rejected_garbage"] += 1
            del buf[:skip]
            return skip
        if len(buf) < HEADER_LEN:
            return 0
        plen, incompat = buf[1], buf[2]
        if incompat & ~IFLAG_SIGNED:
            self.counters["rejected_bad_header"] += 1
            del buf[:1]
            return 1
        signed = bool(incompat & IFLAG_SIGNED)
        total = HEADER_LEN + plen + CRC_LEN + (SIGNATURE_LEN if signed else 0)
        if len(buf) < total:
            return 0
        frame = bytes(buf[:total])
        msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        cls = self._map.get(msgid)
        if cls is None:
            # without the message's CRC_EXTRA we cannot even tell a frame from noise
            self.counters["rejected_unknown_msgid"] += 1
            del buf[:1]
            return 1
        crc_end = HEADER_LEN + plen
        crc = crc_x25(self.dialect, frame[1:crc_end] + bytes([cls.crc_extra]))
        if crc != struct.unpack_from("<H", frame, crc_end)[0]:
            self.counters["rejected_bad_crc"] += 1
            del buf[:1]
            return 1
        del buf[:total]
        reason = self._signature_verdict(frame, signed)
        if reason is not None:
            self.counters[reason] += 1
            return total
        try:
            msg = self._decoder.decode(bytearray(frame))
        except Exception:  # pymavlink raises MAVError, struct.error, ValueError...
            self.counters["rejected_decode"] += 1
            return total
        self.counters["rx_frames"] += 1
        out.append(msg)
        return total

    def _signature_verdict(self, frame: bytes, signed: bool) -> str | None:
        if self.verifier is None:
            return None
        if not signed:
            return None if self.accept_unsigned else "rejected_unsigned"
        return self.verifier.check(frame)


def encode_velocity_yaw_rate(mav, target_system: int, target_component: int, time_boot_ms: int, vx: float, yaw_rate: float) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED: forward speed ``vx``
    (m/s) and ``yaw_rate`` (rad/s, NED: positive turns right)."""
    msg = mav.set_position_target_local_ned_encode(
        time_boot_ms & 0xFFFFFFFF, target_system, target_component, MAV_FRAME_BODY_NED,
        TYPE_MASK_VELOCITY_YAW_RATE, 0.0, 0.0, 0.0, vx, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_rate,
    )
    return pack(mav, msg)
