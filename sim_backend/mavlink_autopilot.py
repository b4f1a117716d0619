"""An emulated autopilot for one simulated vehicle, speaking MAVLink 2 over UDP
(and, like ArduPilot SITL, optionally over TCP).

It behaves like ArduPilot Rover SITL as far as a companion computer can see
(or like PX4 with ``flavour = "px4"``):

* LISTENS on a UDP port (and a TCP port if given); telemetry goes to every
  fixed peer (``fixed_peers``, e.g. a ground station), to every TCP client and
  to every UDP address that sent an accepted frame recently (see
  :class:`sim_backend.mavlink_channels.PeerTable`);
* believes only frames from ``command_system_ids`` (the fleet's companion
  computers and ground stations), like ArduPilot with SYSID_ENFORCE: frames
  from any other system id are dropped and counted, never answered, and
  their sender gets no telemetry.  With a signing key, only authentic frames
  are believed (signature checked before its timestamp is recorded);
* HEARTBEAT at 1 Hz: MAV_TYPE_GROUND_ROVER, autopilot ARDUPILOTMEGA (or PX4),
  custom mode, MAV_MODE_FLAG_SAFETY_ARMED in base_mode when armed;
* every COMMAND_LONG addressed to it is answered with a COMMAND_ACK:
  MAV_CMD_DO_SET_MODE and MAV_CMD_COMPONENT_ARM_DISARM are acted on (DENIED
  for non-finite or out-of-range parameters), anything else is UNSUPPORTED.
  SET_MODE is acknowledged with ``command = MAVLINK_MSG_ID_SET_MODE`` as
  ArduPilot does;
* SET_POSITION_TARGET_LOCAL_NED velocity + yaw rate in MAV_FRAME_BODY_NED
  (vx forward) or MAV_FRAME_LOCAL_NED (vx north, vy east; the forward speed
  is the projection on the heading), acted on only in GUIDED (Rover mode 15) /
  OFFBOARD (PX4 main mode 6) while armed;
* a setpoint timeout held in a parameter, readable and settable with
  PARAM_REQUEST_READ / PARAM_SET (answered with PARAM_VALUE; a value out of
  the parameter's range is refused and the old value sent back).  ArduPilot's
  name is GUID_TIMEOUT ("Guided mode timeout", s, range 0.1..5, default 3 in
  Copter/Plane; Rover 4.x hard-codes the same 3 s in mode_guided.cpp, the
  emulator exposes the Copter parameter on its Rover).  PX4's is
  COM_OF_LOSS_T (s, 0..60, default 1); PX4 leaves OFFBOARD (to AUTO.LOITER)
  when it expires and refuses OFFBOARD unless setpoints are streaming;
* LOCAL_POSITION_NED, ATTITUDE, SYS_STATUS and, given a ``scan_provider``,
  OBSTACLE_DISTANCE and DISTANCE_SENSOR at configurable rates.

Decoding uses pymavlink's own parser (``robust_parsing``, no key: signatures
are checked by :class:`~sim_backend.mavlink_channels.SignatureGate`); the
driver uses its own framer: the two sides share no code.  Vehicle state comes
from, and commands go to, a :class:`sim_backend.vehicle.FleetPhysics` at one
vehicle index; the runner calls :meth:`step` every physics tick.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass
from typing import Callable

from fleetctl.core.interfaces import RangeScan
from fleetctl.settings import field
from sim_backend import mavlink_sensors
from sim_backend.mavlink_channels import PeerTable, SignatureGate, TcpServer, signing_timestamp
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
MAV_PARAM_TYPE_REAL32 = 9

ROVER_MANUAL, ROVER_GUIDED = 0, 15
ROVER_MODE_NAMES = {0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER", 6: "FOLLOW", 7: "SIMPLE",
                    10: "AUTO", 11: "RTL", 12: "SMART_RTL", 15: "GUIDED", 16: "INITIALISING"}
PX4_MANUAL, PX4_AUTO, PX4_OFFBOARD = 1, 4, 6
PX4_AUTO_LOITER = 3
PX4_MAIN_MODE_NAMES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                       8: "RATTITUDE"}
# flavour -> (setpoint-timeout parameter, min, max, default) as the real autopilots define it
TIMEOUT_PARAMS = {"ardupilot": ("GUID_TIMEOUT", 0.1, 5.0, 3.0), "px4": ("COM_OF_LOSS_T", 0.0, 60.0, 1.0)}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 packs main mode in bits 16-23 and sub mode in bits 24-31 (px4_custom_mode.h)."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def _whole(x: float, lo: int, hi: int) -> int | None:
    """``x`` as an int if it is a finite whole number in [lo, hi], else None."""
    if not math.isfinite(x) or x != math.floor(x) or not lo <= x <= hi:
        return None
    return int(x)


@dataclass(frozen=True)
class AutopilotSettings:
    flavour: str = field("ardupilot", choices=("ardupilot", "px4"), doc="which autopilot to behave like")
    system_id: int = field(1, ge=1, le=255, doc="MAVLink system id")
    component_id: int = field(1, ge=1, le=255, doc="MAVLink component id")
    command_system_ids: tuple[int, ...] = field((245, 255), ge=1, le=255, min_len=1,
                                                doc="system ids whose frames are believed (companion computers, GCS); others are dropped and counted")
    setpoint_timeout_s: float | None = field(None, ge=0.0, le=60.0, doc="initial GUID_TIMEOUT / COM_OF_LOSS_T; absent = 3 s (ArduPilot) / 1 s (PX4)")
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
    max_peers: int = field(8, ge=1, le=64, doc="UDP addresses that get telemetry at once; when full, new ones are refused (never evicted)")
    peer_timeout_s: float = field(5.0, gt=0.0, le=600.0, doc="a UDP peer silent this long stops getting telemetry")
    max_tcp_clients: int = field(4, ge=1, le=64, doc="TCP clients served at once")

    def __post_init__(self):
        if not self.command_system_ids or any(not 1 <= s <= 255 for s in self.command_system_ids):
            raise ValueError("command_system_ids needs at least one system id in 1..255")
        name, lo, hi, _ = TIMEOUT_PARAMS[self.flavour]
        if self.setpoint_timeout_s is not None and not lo <= self.setpoint_timeout_s <= hi:
            raise ValueError(f"setpoint_timeout_s must be within {name}'s range {lo:g}..{hi:g}")


class MavlinkAutopilot:
    def __init__(
        self,
        physics: FleetPhysics,
        index: int,
        *,
        port: int = 0,
        host: str = "127.0.0.1",
        tcp_port: int | None = None,
        fixed_peers: tuple[tuple[str, int], ...] = (),
        settings: AutopilotSettings | None = None,
        scan_provider: Callable[[], RangeScan | None] | None = None,
        signing_key: bytes | None = None,
        faults: FaultSettings | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        if not 0 <= index < physics.n:
            raise ValueError(f"vehicle index {index} out of range 0..{physics.n - 1}")
        self.s = settings or AutopilotSettings()
        self.gate = SignatureGate(signing_key, self.s.accept_unsigned) if signing_key is not None else None
        self.physics, self.index = physics, index
        self.scan_provider = scan_provider
        self.faults = FaultInjector(faults)
        self._clock = clock
        self._t0 = clock()
        self._lock = threading.Lock()  # step() runs on the runner's thread, status() on any
        self.counters: Counter[str] = Counter()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
            self.tcp = TcpServer(host, tcp_port, self.s.max_tcp_clients, self.counters) if tcp_port is not None else None
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self._tx = mavlink2.MAVLink(None, srcSystem=self.s.system_id, srcComponent=self.s.component_id)
        if signing_key is not None:
            self._tx.signing.secret_key = bytes(signing_key)
            self._tx.signing.sign_outgoing = True
            self._tx.signing.link_id = 0
        self._parsers: OrderedDict[tuple, object] = OrderedDict()  # channel -> its own parser
        self.peers = PeerTable(tuple(fixed_peers), self.s.max_peers, self.s.peer_timeout_s)
        self.px4 = self.s.flavour == "px4"
        name, lo, hi, default = TIMEOUT_PARAMS[self.s.flavour]
        self.timeout_param = name
        self._param_range = (lo, hi)
        self.params = {name: default if self.s.setpoint_timeout_s is None else self.s.setpoint_timeout_s}
        self.custom_mode = px4_custom_mode(PX4_MANUAL) if self.px4 else ROVER_MANUAL
        self.armed = False
        self.setpoint = (0.0, 0.0)  # (v forward, w CCW) in fleet convention
        self.last_setpoint_s = -math.inf
        self.first_setpoint_s = -math.inf  # start of the current unbroken setpoint stream
        self.timeout_stops = 0
        self.stop_events: list[tuple[float, float]] = []  # (last setpoint time, stop time)
        self._timed_out = False
        self._have_target = False  # Rover's have_attitude_target: a setpoint arrived in this mode
        self._next: dict[str, float] = {}

    # -- public ---------------------------------------------------------

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    @property
    def timeout_s(self) -> float:
        return self.params[self.timeout_param]

    @property
    def in_control_mode(self) -> bool:
        if self.px4:
            return (self.custom_mode >> 16) & 0xFF == PX4_OFFBOARD
        return self.custom_mode == ROVER_GUIDED

    @property
    def mode_name(self) -> str:
        if self.px4:
            main = (self.custom_mode >> 16) & 0xFF
            return PX4_MAIN_MODE_NAMES.get(main, str(main))
        return ROVER_MODE_NAMES.get(self.custom_mode, str(self.custom_mode))

    def configure_faults(self, faults: FaultSettings) -> None:
        self.faults.configure(faults)

    def step(self, now: float | None = None) -> None:
        now = self._clock() if now is None else now
        with self._lock:
            self._receive(now)
            self._watchdog(now)
            v, w = self.setpoint if (self.armed and self.in_control_mode and not self._timed_out) else (0.0, 0.0)
            self.physics.command(self.index, v, w)
            self._telemetry(now)
            for data in self.faults.due(now):
                self._broadcast(data, now)

    def status(self, now: float | None = None) -> dict:
        """What an operator wants on one line: pose, mode, armed, who is listening, counters."""
        now = self._clock() if now is None else now
        with self._lock:
            x, y, theta = (round(float(c), 3) for c in self.physics.pose[self.index])
            return {
                "vehicle": self.index, "system_id": self.s.system_id, "pose": [x, y, theta],
                "v": round(float(self.physics.v[self.index]), 3), "mode": self.mode_name, "armed": self.armed,
                self.timeout_param: self.timeout_s,
                "peers": [f"udp:{h}:{p}" for h, p in self.peers.addresses(now)],
                "tcp_clients": self.tcp.client_count if self.tcp is not None else 0,
                "counters": dict(self.counters),
            }

    def close(self) -> None:
        self.sock.close()
        if self.tcp is not None:
            self.tcp.close()

    # -- receive --------------------------------------------------------

    def _parser_for(self, channel: tuple):
        p = self._parsers.get(channel)
        if p is None:
            p = mavlink2.MAVLink(None)
            p.robust_parsing = True  # bad data comes back as MAVLink_bad_data, not as exceptions
            self._parsers[channel] = p
            while len(self._parsers) > 4 * (self.s.max_peers + self.s.max_tcp_clients):
                self._parsers.popitem(last=False)  # UDP frames are whole datagrams: losing a parser loses nothing
        return p

    def _incoming(self):
        for _ in range(256):  # bounded: a flood cannot starve the physics tick
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            yield ("udp", addr), data
        if self.tcp is not None:
            for cid, data in self.tcp.poll():
                yield ("tcp", cid), data

    def _receive(self, now: float) -> None:
        for channel, data in self._incoming():
            try:
                msgs = self._parser_for(channel).parse_buffer(data) or []
            except Exception:  # pymavlink may still raise on odd input
                self.counters["rejected_parse_error"] += 1
                continue
            for msg in msgs:
                reason = self._verdict(msg)
                if reason is not None:
                    self.counters[reason] += 1
                    continue
                if channel[0] == "udp" and not self.peers.heard(channel[1], now):
                    self.counters["rejected_peer_table_full"] += 1
                try:
                    self._handle(msg, now)
                except Exception:
                    self.counters["rejected_handler_error"] += 1

    def _verdict(self, msg) -> str | None:
        """None if ``msg`` may be believed, else the counter it goes to."""
        if msg.get_type() == "BAD_DATA":
            return "rejected_bad_data"
        if self.gate is not None:
            reason = self.gate.check(bytes(msg.get_msgbuf()))
            if reason is not None:
                return reason
        if msg.get_srcSystem() not in self.s.command_system_ids:
            return "rejected_foreign_system"
        return None

    def _for_me(self, msg) -> bool:
        return getattr(msg, "target_system", 0) in (0, self.s.system_id)

    def _handle(self, msg, now: float) -> None:
        kind = msg.get_type()
        self.counters["rx_" + kind.lower()] += 1
        if not self._for_me(msg):
            return
        if kind == "COMMAND_LONG":
            self._on_command(msg, now)
        elif kind == "SET_MODE":
            ok = bool(msg.base_mode & FLAG_CUSTOM) and self._set_mode_result(msg.custom_mode, now) == RESULT_ACCEPTED
            self._ack(MSG_ID_SET_MODE, RESULT_ACCEPTED if ok else RESULT_FAILED, msg, now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_setpoint(msg, now)
        elif kind == "PARAM_SET":
            self._on_param_set(msg, now)
        elif kind == "PARAM_REQUEST_READ":
            if msg.param_id == self.timeout_param or msg.param_index == 0:
                self._send_param(now)
        elif kind == "PARAM_REQUEST_LIST":
            self._send_param(now)

    def _on_command(self, msg, now: float) -> None:
        try:
            result = self._command_result(msg, now)
        except Exception:  # whatever went wrong, the sender still hears an answer
            self.counters["rejected_handler_error"] += 1
            result = RESULT_FAILED
        if result == RESULT_DENIED:
            self.counters["commands_denied"] += 1
        self._ack(msg.command, result, msg, now)

    def _command_result(self, msg, now: float) -> int:
        if msg.command == CMD_DO_SET_MODE:
            base = _whole(msg.param1, 0, 255)
            if base is None or not base & FLAG_CUSTOM:
                return RESULT_DENIED
            if self.px4:
                main, sub = _whole(msg.param2, 0, 255), _whole(msg.param3, 0, 255)
                if main is None or sub is None:
                    return RESULT_DENIED
                return self._set_mode_result(px4_custom_mode(main, sub), now)
            custom = _whole(msg.param2, 0, 0xFFFFFFFF)
            return RESULT_DENIED if custom is None else self._set_mode_result(custom, now)
        if msg.command == CMD_ARM_DISARM:
            if msg.param1 == 1.0:
                self.armed = True
            elif msg.param1 == 0.0:
                self.armed, self.setpoint = False, (0.0, 0.0)
            else:
                return RESULT_DENIED  # NaN, 0.5, 7...: neither arm nor disarm
            return RESULT_ACCEPTED
        return RESULT_UNSUPPORTED

    def _set_mode_result(self, custom: int, now: float) -> int:
        if self.px4:
            main = (custom >> 16) & 0xFF
            if main not in range(1, 9):
                return RESULT_FAILED
            if main == PX4_OFFBOARD and not self._px4_stream_ok(now):
                return RESULT_TEMP_REJECTED  # "no offboard signal": stream setpoints first
        elif custom not in ROVER_MODE_NAMES:
            return RESULT_FAILED
        if custom != self.custom_mode:
            self.setpoint = (0.0, 0.0)  # entering a mode starts from "stopped", like Rover's start_stop()
            self._have_target = False
        self.custom_mode = custom
        self._timed_out = False
        return RESULT_ACCEPTED

    def _px4_stream_ok(self, now: float) -> bool:
        fresh = now - self.last_setpoint_s <= self.timeout_s
        return fresh and now - self.first_setpoint_s >= self.s.px4_prestream_s

    def _on_param_set(self, msg, now: float) -> None:
        if msg.param_id != self.timeout_param:
            self.counters["rejected_param_unknown"] += 1  # like ArduPilot: no answer for a name it lacks
            return
        lo, hi = self._param_range
        value = float(msg.param_value)
        if math.isfinite(value) and lo <= value <= hi:
            self.params[self.timeout_param] = value
            self.counters["params_set"] += 1
        else:
            self.counters["rejected_param_value"] += 1  # the PARAM_VALUE below shows the value kept
        self._send_param(now)

    def _send_param(self, now: float) -> None:
        name = self.timeout_param
        self._send(self._tx.param_value_encode(name.encode(), self.params[name], MAV_PARAM_TYPE_REAL32, 1, 0), now)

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
        if now - self.last_setpoint_s > self.timeout_s:
            self.first_setpoint_s = now
        self.last_setpoint_s = now
        if self.px4 or self.in_control_mode:  # Rover ignores targets outside GUIDED
            s = self.s
            v = min(max(v, -s.max_speed_mps), s.max_speed_mps)
            w = min(max(-yaw_rate, -s.max_yaw_rate_radps), s.max_yaw_rate_radps)  # NED clockwise -> CCW
            self.setpoint = (v, w)
            self._timed_out = False
            self._have_target = True

    def _watchdog(self, now: float) -> None:
        if self._timed_out or not (self.armed and self.in_control_mode):
            return
        if not (self.px4 or self._have_target):
            return  # Rover times out a target it was given, not the lack of one
        if now - self.last_setpoint_s > self.timeout_s:
            self._timed_out = True
            self.timeout_stops += 1
            self.stop_events.append((self.last_setpoint_s, now))
            self.setpoint = (0.0, 0.0)
            if self.px4:  # offboard loss failsafe
                self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_LOITER)

    # -- send -----------------------------------------------------------

    def _broadcast(self, data: bytes, now: float) -> None:
        for peer in self.peers.addresses(now):
            try:
                self.sock.sendto(data, peer)
            except OSError:
                self.counters["tx_failed"] += 1
        if self.tcp is not None:
            self.tcp.send(data)

    def _send(self, msg, now: float) -> None:
        if self._tx.signing.sign_outgoing:
            # pymavlink only adds 1 per frame; keep up with the wall clock, or a
            # driver that starts a minute later sees a stale stream
            self._tx.signing.timestamp = max(self._tx.signing.timestamp, signing_timestamp())
        frame = bytes(msg.pack(self._tx))
        self._tx.seq = (self._tx.seq + 1) % 256
        for data in self.faults.outgoing(frame, msg.get_type() == "HEARTBEAT", now):
            self._broadcast(data, now)

    def _ack(self, command: int, result: int, req, now: float) -> None:
        self._send(self._tx.command_ack_encode(command, result, 0, 0, req.get_srcSystem(), req.get_srcComponent()), now)

    def _due(self, name: str, hz: float, now: float) -> bool:
        t = self._next.get(name, now)
        if now < t:
            return False
        self._next[name] = max(t + 1.0 / hz, now)  # fixed rate, no burst after a stall
        return True

    def _telemetry(self, now: float) -> None:
        if not self.peers.addresses(now) and not (self.tcp is not None and self.tcp.client_count):
            return  # like SITL: nobody to talk to yet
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
