"""An emulated autopilot for one simulated vehicle, speaking MAVLink 2 over UDP.

It behaves like ArduPilot Rover SITL as far as a companion computer can see
(or like PX4 with ``flavour = "px4"``):

* LISTENS on a UDP port and answers every peer that sent it a valid frame;
* HEARTBEAT at 1 Hz: MAV_TYPE_GROUND_ROVER, autopilot ARDUPILOTMEGA (or PX4),
  custom mode, MAV_MODE_FLAG_SAFETY_ARMED in base_mode when armed;
* MAV_CMD_DO_SET_MODE, SET_MODE and MAV_CMD_COMPONENT_ARM_DISARM, each
  answered with COMMAND_ACK (ArduPilot acknowledges SET_MODE with
  ``command = MAVLINK_MSG_ID_SET_MODE``);
* SET_POSITION_TARGET_LOCAL_NED velocity + yaw rate in MAV_FRAME_BODY_NED
  (vx forward) or MAV_FRAME_LOCAL_NED (vx north, vy east; the forward speed
  is the projection on the heading), acted on only in GUIDED (Rover mode 15) /
  OFFBOARD (PX4 main mode 6) while armed;
* a setpoint timeout: Rover stops a velocity/turn-rate target not renewed
  within 3 s; PX4 leaves OFFBOARD (to AUTO.LOITER) after COM_OF_LOSS_T,
  default 1 s.  PX4 also refuses OFFBOARD unless setpoints are streaming;
* LOCAL_POSITION_NED, ATTITUDE, SYS_STATUS and, given a ``scan_provider``,
  OBSTACLE_DISTANCE and DISTANCE_SENSOR at configurable rates.

Decoding uses pymavlink's own parser (``robust_parsing`` and its signing
support), the driver uses its own framer: the two sides share no code.
Vehicle state comes from, and commands go to, a
:class:`sim_backend.vehicle.FleetPhysics` at one vehicle index; the runner
calls :meth:`step` every physics tick.
"""

from __future__ import annotations

import math
import socket
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass
from typing import Callable

from fleetctl.core.interfaces import RangeScan
from fleetctl.settings import field
from sim_backend import mavlink_sensors
from sim_backend.mavlink_faults import FaultInjector, FaultSettings
from sim_backend.vehicle import FleetPhysics

# One dialect, imported explicitly as MAVLink 2 (never via mavutil / env vars).
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

MAV_TYPE_GROUND_ROVER = 10
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4 = 3, 12
FLAG_CUSTOM, FLAG_GUIDED, FLAG_ARMED = 1, 8, 128
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
CMD_DO_SET_MODE, CMD_ARM_DISARM = 176, 400
MSG_ID_SET_MODE = 11
RESULT_ACCEPTED, RESULT_TEMP_REJECTED, RESULT_DENIED, RESULT_UNSUPPORTED, RESULT_FAILED = 0, 1, 2, 3, 4
FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = 1, 7, 8, 9
MASK_POS = 0x007  # x, y, z ignore bits
MASK_VXY = 0x018  # vx, vy ignore bits
MASK_YAW_RATE_IGNORE = 0x800

ROVER_MANUAL, ROVER_GUIDED = 0, 15
ROVER_MODES = (0, 1, 3, 4, 5, 6, 7, 10, 11, 12, 15, 16)
PX4_MANUAL, PX4_AUTO, PX4_OFFBOARD = 1, 4, 6
PX4_AUTO_LOITER = 3


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 packs main mode in bits 16-23 and sub mode in bits 24-31 (px4_custom_mode.h)."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


@dataclass(frozen=True)
class AutopilotSettings:
    flavour: str = field("ardupilot", choices=("ardupilot", "px4"), doc="which autopilot to behave like")
    system_id: int = field(1, ge=1, le=255, doc="MAVLink system id")
    component_id: int = field(1, ge=1, le=255, doc="MAVLink component id")
    setpoint_timeout_s: float | None = field(None, gt=0.0, le=60.0, doc="stop when setpoints stop; absent = 3 s (Rover) / 1 s (PX4 COM_OF_LOSS_T)")
    px4_prestream_s: float = field(1.0, ge=0.0, le=10.0, doc="PX4: setpoints must have streamed this long before OFFBOARD")
    heartbeat_hz: float = field(1.0, gt=0.0, le=50.0)
    local_position_hz: float = field(10.0, gt=0.0, le=200.0)
    attitude_hz: float = field(10.0, gt=0.0, le=200.0)
    sys_status_hz: float = field(1.0, gt=0.0, le=50.0)
    obstacle_distance_hz: float = field(10.0, gt=0.0, le=100.0)
    distance_sensor_hz: float = field(10.0, gt=0.0, le=100.0)
    max_speed_mps: float = field(10.0, gt=0.0, le=100.0, doc="setpoints are clipped to this (like WP_SPEED limits)")
    max_yaw_rate_radps: float = field(4.0, gt=0.0, le=100.0, doc="turn-rate setpoints are clipped to this")
    accept_unsigned: bool = field(False, doc="with a signing key, still accept unsigned frames")
    max_peers: int = field(4, ge=1, le=64, doc="how many recent peers receive telemetry")

    @property
    def timeout_s(self) -> float:
        if self.setpoint_timeout_s is not None:
            return self.setpoint_timeout_s
        return 3.0 if self.flavour == "ardupilot" else 1.0


class MavlinkAutopilot:
    def __init__(
        self,
        physics: FleetPhysics,
        index: int,
        *,
        port: int = 0,
        host: str = "127.0.0.1",
        settings: AutopilotSettings | None = None,
        scan_provider: Callable[[], RangeScan | None] | None = None,
        signing_key: bytes | None = None,
        faults: FaultSettings | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        if not 0 <= index < physics.n:
            raise ValueError(f"vehicle index {index} out of range 0..{physics.n - 1}")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("signing key must be 32 bytes")
        self.s = settings or AutopilotSettings()
        self.physics, self.index = physics, index
        self.scan_provider = scan_provider
        self.faults = FaultInjector(faults)
        self._clock = clock
        self._t0 = clock()
        self._key = signing_key
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self._tx = mavlink2.MAVLink(None, srcSystem=self.s.system_id, srcComponent=self.s.component_id)
        if signing_key is not None:
            self._setup_signing(self._tx)
        self._parsers: OrderedDict[tuple, object] = OrderedDict()  # peer -> its own parser
        self.counters: Counter[str] = Counter()
        self.px4 = self.s.flavour == "px4"
        self.custom_mode = px4_custom_mode(PX4_MANUAL) if self.px4 else ROVER_MANUAL
        self.armed = False
        self.setpoint = (0.0, 0.0)  # (v forward, w CCW) in fleet convention
        self.last_setpoint_s = -math.inf
        self.first_setpoint_s = -math.inf  # start of the current unbroken setpoint stream
        self.timeout_stops = 0
        self.stop_events: list[tuple[float, float]] = []  # (last setpoint time, stop time)
        self._timed_out = False
        self._next: dict[str, float] = {}
        self._peers: list = []  # most recent last; telemetry goes to all of them

    # -- public ---------------------------------------------------------

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    @property
    def in_control_mode(self) -> bool:
        if self.px4:
            return (self.custom_mode >> 16) & 0xFF == PX4_OFFBOARD
        return self.custom_mode == ROVER_GUIDED

    def configure_faults(self, faults: FaultSettings) -> None:
        self.faults.configure(faults)

    def step(self, now: float | None = None) -> None:
        now = self._clock() if now is None else now
        self._receive(now)
        self._watchdog(now)
        v, w = self.setpoint if (self.armed and self.in_control_mode and not self._timed_out) else (0.0, 0.0)
        self.physics.command(self.index, v, w)
        self._telemetry(now)
        for data in self.faults.due(now):
            self._sendto_peers(data)

    def close(self) -> None:
        self.sock.close()

    # -- receive --------------------------------------------------------

    def _setup_signing(self, mav) -> None:
        mav.signing.secret_key = self._key
        mav.signing.sign_outgoing = mav is self._tx
        mav.signing.link_id = 0
        mav.signing.timestamp = int(max(time.time() - 1420070400, 0) * 100_000)
        if self.s.accept_unsigned:
            mav.signing.allow_unsigned_callback = lambda _mav, _msgid: True

    def _parser_for(self, addr):
        p = self._parsers.get(addr)
        if p is None:
            p = mavlink2.MAVLink(None)
            p.robust_parsing = True  # bad data comes back as MAVLink_bad_data, not as exceptions
            if self._key is not None:
                self._setup_signing(p)
            self._parsers[addr] = p
            while len(self._parsers) > 4 * self.s.max_peers:
                self._parsers.popitem(last=False)
        return p

    def _receive(self, now: float) -> None:
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            try:
                msgs = self._parser_for(addr).parse_buffer(data) or []
            except Exception:  # pymavlink may still raise on odd input
                self.counters["rejected_parse_error"] += 1
                continue
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    reason = getattr(msg, "reason", "")
                    self.counters["rejected_signature" if "signature" in reason.lower() else "rejected_bad_data"] += 1
                    continue
                self._parsers.move_to_end(addr)
                try:
                    self._handle(msg, addr, now)
                except Exception:
                    self.counters["rejected_handler_error"] += 1

    def _for_me(self, msg) -> bool:
        return getattr(msg, "target_system", 0) in (0, self.s.system_id)

    def _handle(self, msg, addr, now: float) -> None:
        self.counters["rx_" + msg.get_type().lower()] += 1
        self._peers_add(addr)
        kind = msg.get_type()
        if kind == "COMMAND_LONG" and self._for_me(msg):
            self._on_command(msg, addr, now)
        elif kind == "SET_MODE" and self._for_me(msg):
            ok = bool(msg.base_mode & FLAG_CUSTOM) and self._set_mode(msg.custom_mode, now)
            self._ack(MSG_ID_SET_MODE, RESULT_ACCEPTED if ok else RESULT_FAILED, msg, now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED" and self._for_me(msg):
            self._on_setpoint(msg, now)

    def _on_command(self, msg, addr, now: float) -> None:
        if msg.command == CMD_DO_SET_MODE:
            if not int(msg.param1) & FLAG_CUSTOM or not math.isfinite(msg.param2):
                result = RESULT_FAILED
            else:
                custom = px4_custom_mode(int(msg.param2), int(msg.param3) if math.isfinite(msg.param3) else 0) if self.px4 else int(msg.param2)
                result = self._set_mode_result(custom, now)
        elif msg.command == CMD_ARM_DISARM:
            if msg.param1 == 1.0:
                self.armed, result = True, RESULT_ACCEPTED
            elif msg.param1 == 0.0:
                self.armed, result = False, RESULT_ACCEPTED
                self.setpoint = (0.0, 0.0)
            else:
                result = RESULT_DENIED
        else:
            result = RESULT_UNSUPPORTED
        self._ack(msg.command, result, msg, now)

    def _set_mode(self, custom: int, now: float) -> bool:
        return self._set_mode_result(custom, now) == RESULT_ACCEPTED

    def _set_mode_result(self, custom: int, now: float) -> int:
        if self.px4:
            main = (custom >> 16) & 0xFF
            if main not in range(1, 9):
                return RESULT_FAILED
            if main == PX4_OFFBOARD and not self._px4_stream_ok(now):
                return RESULT_TEMP_REJECTED  # "no offboard signal": stream setpoints first
        elif custom not in ROVER_MODES:
            return RESULT_FAILED
        if custom != self.custom_mode:
            self.setpoint = (0.0, 0.0)  # entering a mode starts from "stopped", like Rover's start_stop()
        self.custom_mode = custom
        self._timed_out = False
        return RESULT_ACCEPTED

    def _px4_stream_ok(self, now: float) -> bool:
        fresh = now - self.last_setpoint_s <= self.s.timeout_s
        return fresh and now - self.first_setpoint_s >= self.s.px4_prestream_s

    def _on_setpoint(self, msg, now: float) -> None:
        mask = msg.type_mask
        if not mask & MASK_POS == MASK_POS or mask & MASK_VXY:
            self.counters["rejected_unsupported_setpoint"] += 1  # only velocity (+ yaw rate) targets
            return
        vals = (msg.vx, msg.vy, msg.yaw_rate)
        if not all(math.isfinite(x) for x in vals):
            self.counters["rejected_nonfinite_setpoint"] += 1
            return
        yaw_rate = 0.0 if mask & MASK_YAW_RATE_IGNORE else msg.yaw_rate
        if msg.coordinate_frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
            v = msg.vx
        elif msg.coordinate_frame in (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED):
            theta = self.physics.pose[self.index, 2]
            v = msg.vx * math.sin(theta) + msg.vy * math.cos(theta)  # (north, east) . heading
        else:
            self.counters["rejected_setpoint_frame"] += 1
            return
        if now - self.last_setpoint_s > self.s.timeout_s:
            self.first_setpoint_s = now
        self.last_setpoint_s = now
        if self.px4 or self.in_control_mode:  # Rover ignores targets outside GUIDED
            s = self.s
            v = min(max(v, -s.max_speed_mps), s.max_speed_mps)
            w = min(max(-yaw_rate, -s.max_yaw_rate_radps), s.max_yaw_rate_radps)  # NED clockwise -> CCW
            self.setpoint = (v, w)
            self._timed_out = False

    def _watchdog(self, now: float) -> None:
        if self._timed_out or not (self.armed and self.in_control_mode):
            return
        if now - self.last_setpoint_s > self.s.timeout_s:
            self._timed_out = True
            self.timeout_stops += 1
            self.stop_events.append((self.last_setpoint_s, now))
            self.setpoint = (0.0, 0.0)
            if self.px4:  # offboard loss failsafe
                self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_LOITER)

    # -- send -----------------------------------------------------------

    def _peers_add(self, addr) -> None:
        peers = self._peers
        if addr in peers:
            peers.remove(addr)
        peers.append(addr)
        del peers[: max(0, len(peers) - self.s.max_peers)]

    def _sendto_peers(self, data: bytes) -> None:
        for peer in self._peers:
            try:
                self.sock.sendto(data, peer)
            except OSError:
                self.counters["tx_failed"] += 1

    def _send(self, msg, now: float) -> None:
        frame = bytes(msg.pack(self._tx))
        self._tx.seq = (self._tx.seq + 1) % 256
        for data in self.faults.outgoing(frame, msg.get_type() == "HEARTBEAT", now):
            self._sendto_peers(data)

    def _ack(self, command: int, result: int, req, now: float) -> None:
        self._send(self._tx.command_ack_encode(command, result, 0, 0, req.get_srcSystem(), req.get_srcComponent()), now)

    def _due(self, name: str, hz: float, now: float) -> bool:
        t = self._next.get(name, now)
        if now < t:
            return False
        self._next[name] = max(t + 1.0 / hz, now)  # fixed rate, no burst after a stall
        return True

    def _telemetry(self, now: float) -> None:
        if not self._peers:
            return  # like SITL: nobody has spoken to us yet
        s, ms = self.s, int((now - self._t0) * 1000.0) & 0xFFFFFFFF
        x, y, theta = (float(c) for c in self.physics.pose[self.index])
        v, w = float(self.physics.v[self.index]), float(self.physics.w[self.index])
        if self._due("hb", s.heartbeat_hz, now):
            base = FLAG_CUSTOM | (FLAG_GUIDED if self.in_control_mode else 0) | (FLAG_ARMED if self.armed else 0)
            ap = MAV_AUTOPILOT_PX4 if self.px4 else MAV_AUTOPILOT_ARDUPILOTMEGA
            state = MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY
            self._send(self._tx.heartbeat_encode(MAV_TYPE_GROUND_ROVER, ap, base, self.custom_mode, state), now)
        if self._due("pos", s.local_position_hz, now):
            # fleet ENU (x east, y north) -> NED (x north, y east)
            self._send(self._tx.local_position_ned_encode(ms, y, x, 0.0, v * math.sin(theta), v * math.cos(theta), 0.0), now)
        if self._due("att", s.attitude_hz, now):
            yaw = (math.pi / 2.0 - theta + math.pi) % (2.0 * math.pi) - math.pi  # from north, clockwise
            self._send(self._tx.attitude_encode(ms, 0.0, 0.0, yaw, 0.0, 0.0, -w), now)
        if self._due("sys", s.sys_status_hz, now):
            self._send(self._tx.sys_status_encode(0, 0, 0, 100, 12600, 150, 90, 0, 0, 0, 0, 0, 0), now)
        self._range_telemetry(now, ms)

    def _range_telemetry(self, now: float, ms: int) -> None:
        if self.scan_provider is None:
            return
        want_ob = self._due("obstacle", self.s.obstacle_distance_hz, now)
        want_ds = self._due("distance", self.s.distance_sensor_hz, now)
        if not (want_ob or want_ds):
            return
        try:
            scan = self.scan_provider()
        except Exception:
            self.counters["scan_provider_errors"] += 1
            return
        if scan is None:
            return
        if want_ob and (f := mavlink_sensors.obstacle_fields(scan)) is not None:
            msg = self._tx.obstacle_distance_encode(
                int(now * 1e6), mavlink_sensors.MAV_DISTANCE_SENSOR_LASER, f.distances, 0, f.min_distance,
                f.max_distance, f.increment_f, f.angle_offset, mavlink_sensors.MAV_FRAME_BODY_FRD,
            )
            self._send(msg, now)
        if want_ds and (d := mavlink_sensors.forward_distance_cm(scan)) is not None:
            cur, lo, hi = d
            self._send(self._tx.distance_sensor_encode(ms, lo, hi, cur, mavlink_sensors.MAV_DISTANCE_SENSOR_LASER, 0, mavlink_sensors.MAV_SENSOR_ROTATION_NONE, 0), now)
