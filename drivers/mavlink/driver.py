"""MavlinkDriver: MotionDriver + PoseSource + RangeSource over MAVLink 2.

One I/O thread per driver receives, decodes and runs the link state machine
(:mod:`drivers.mavlink.link`); ``command`` packs and sends from the caller's
thread under the same lock, so a setpoint never waits for the receive loop.
Nothing that arrives from the wire can raise out of that loop: the
:class:`~drivers.mavlink.codec.Framer` counts malformed frames, the handlers
below count out-of-range or non-finite fields, and anything else unexpected
is counted as ``rejected_handler_error`` and logged.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from typing import Callable

from drivers.mavlink import frames
from drivers.mavlink.codec import Framer, SignatureVerifier, encode_velocity_yaw_rate, load_dialect, new_packer, pack
from drivers.mavlink.config import MavlinkSettings, read_signing_key
from drivers.mavlink.link import Link, LinkState
from drivers.mavlink.transport import open_transport, parse_url
from fleetctl.core.interfaces import Health, HealthState, PoseEstimate, RangeScan
from fleetctl.settings import from_table

log = logging.getLogger(__name__)

MAX_COORD_M = 1.0e6
MAX_RATE = 100.0
SCAN_FRESH_S = 1.0  # prefer OBSTACLE_DISTANCE; fall back to DISTANCE_SENSOR when it stops
_HEALTH = {
    LinkState.CONNECTING: HealthState.CONNECTING,
    LinkState.HANDSHAKE: HealthState.CONNECTING,
    LinkState.ACTIVE: HealthState.OK,
    LinkState.FAULT: HealthState.FAULT,
    LinkState.CLOSED: HealthState.STOPPED,
}


class MavlinkDriver:
    name = "mavlink"

    def __init__(
        self,
        url: str | None = None,
        *,
        settings: MavlinkSettings | None = None,
        signing_key: bytes | None = None,
        clock: Callable[[], float] = time.monotonic,
        start: bool = True,
    ):
        s = settings or MavlinkSettings()
        if url is not None:
            s = MavlinkSettings(**{**s.__dict__, "url": url})
        self.settings = s
        self._clock = clock
        self._t0 = clock()
        if signing_key is None and s.signing_key_file:
            signing_key = read_signing_key(s.signing_key_file)
        self._key = signing_key
        self._dialect = load_dialect(s.dialect)
        self._tx = new_packer(self._dialect, s.system_id, s.component_id, signing_key, s.signing_link_id)
        verifier = SignatureVerifier(signing_key) if signing_key is not None else None
        self._framer = Framer(self._dialect, verifier, accept_unsigned=s.accept_unsigned)
        self._link = Link(s, self._tx)
        self._endpoint = parse_url(s.url)
        self._transport = open_transport(self._endpoint)
        self._lock = threading.RLock()
        self.counters: Counter[str] = Counter()
        self._last_reject_s = -math.inf
        self._pos: tuple[float, float, float, float, float] | None = None  # stamp, n, e, vn, ve
        self._att: tuple[float, float, float] | None = None  # stamp, yaw, yawspeed
        self._obstacle: RangeScan | None = None
        self._dist: dict[int, tuple[float, float, float]] = {}
        self._dist_stamp = -math.inf
        self.battery_mv: int | None = None  # from SYS_STATUS, for operators' displays
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"mavlink-{s.url}", daemon=True)
        if start:
            self._thread.start()

    @classmethod
    def from_table(cls, table: dict, *, source: str = "", **kw) -> "MavlinkDriver":
        return cls(settings=from_table(MavlinkSettings, table, source=source), **kw)

    # -- MotionDriver ---------------------------------------------------

    def command(self, v: float, w: float, stamp_s: float) -> None:
        s = self.settings
        with self._lock:
            state = self._link.state
            if state is LinkState.HANDSHAKE:
                self._send_setpoint(0.0, 0.0)  # keeps PX4's offboard stream alive, moves nothing
                self.counters["commands_held_handshake"] += 1
                return
            if state is not LinkState.ACTIVE:
                self.counters["commands_dropped_inactive"] += 1
                return
            if not (math.isfinite(v) and math.isfinite(w)) or abs(v) > s.max_speed_mps or abs(w) > s.max_yaw_rate_radps:
                self.counters["commands_refused_out_of_range"] += 1
                v, w = 0.0, 0.0
            vx, yaw_rate = frames.command_to_mavlink(v, w)
            self._send_setpoint(vx, yaw_rate)
            self.counters["commands_sent"] += 1

    def stop(self) -> None:
        try:
            with self._lock:
                if self._link.autopilot is not None:
                    self._send_setpoint(0.0, 0.0)
        except Exception:  # best effort by contract
            log.exception("mavlink: stop failed")

    def health(self) -> Health:
        now = self._clock()
        with self._lock:
            state = _HEALTH[self._link.state]
            detail = self._link.detail
            if state is HealthState.OK and now - self._last_reject_s < self.settings.degraded_window_s:
                state, detail = HealthState.DEGRADED, f"{detail}; rejecting input"
            counters = dict(self.counters)
            counters.update(self._framer.counters)
        return Health(state, detail, counters)

    def close(self) -> None:
        if self._link.state is LinkState.CLOSED:
            return
        self.stop()
        with self._lock:
            if self.settings.disarm_on_close:
                msg = self._link.disarm_message()
                if msg is not None:
                    self._transport.send(pack(self._tx, msg))
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        with self._lock:
            self._link.close(self._clock())
            self._transport.close()

    def __enter__(self) -> "MavlinkDriver":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- PoseSource / RangeSource ---------------------------------------

    def pose(self) -> PoseEstimate | None:
        """Latest pose in the fleet's world frame.

        LOCAL_POSITION_NED gives (north, east) and the NED velocity; ATTITUDE
        gives yaw (from north, clockwise) and its rate.  Converted as
        x = east, y = north, theta = pi/2 - yaw, w = -yawspeed, and v is the
        ground velocity projected on the heading (see :mod:`frames`).
        """
        with self._lock:
            pos, att = self._pos, self._att
        if pos is None or att is None:
            return None
        x, y, theta = frames.ned_to_enu(pos[1], pos[2], att[1])
        v = frames.body_speed_from_ned(pos[3], pos[4], att[1])
        return PoseEstimate(max(pos[0], att[0]), x, y, theta, v, -att[2])

    def scan(self) -> RangeScan | None:
        now = self._clock()
        with self._lock:
            ob = self._obstacle
            if ob is not None and now - ob.stamp_s <= SCAN_FRESH_S:
                return ob
            if self._dist and now - self._dist_stamp <= SCAN_FRESH_S:
                return frames.distance_sensors_to_scan(self._dist_stamp, dict(self._dist))
            return ob

    # -- state for callers and tests ------------------------------------

    @property
    def link_state(self) -> LinkState:
        return self._link.state

    @property
    def autopilot(self):
        return self._link.autopilot

    @property
    def transitions(self) -> list:
        with self._lock:
            return list(self._link.transitions)

    # -- receive loop ---------------------------------------------------

    def feed(self, data: bytes, now: float | None = None, *, datagram: bool = True) -> int:
        """Decode and handle one chunk of received bytes; returns messages handled.

        This is the body of the receive loop (public so the decoder can be
        fuzzed with exactly the code path the socket feeds).  Never raises.
        """
        now = self._clock() if now is None else now
        handled = 0
        with self._lock:
            before = sum(v for k, v in self._framer.counters.items() if k.startswith("rejected"))
            try:
                msgs = self._framer.feed(data, datagram=datagram)
            except Exception:  # a framer bug must not kill the link either
                log.exception("mavlink: framer error")
                self._framer.counters["rejected_framer_error"] += 1
                msgs = []
            for msg in msgs:
                try:
                    self._handle(msg, now)
                    handled += 1
                except Exception:
                    self.counters["rejected_handler_error"] += 1
                    log.exception("mavlink: error handling %s", getattr(msg, "get_type", lambda: "?")())
            after = sum(v for k, v in self._framer.counters.items() if k.startswith("rejected"))
            if after > before:
                self._last_reject_s = now
        return handled

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                chunks = self._transport.recv(0.02)
                for chunk in chunks:
                    self.feed(chunk, datagram=self._transport.datagram)
                self._tick(self._clock())
            except Exception:  # keep the loop alive whatever happens
                self.counters["loop_errors"] += 1
                log.exception("mavlink: receive loop error")
                self._stop.wait(0.05)

    def _tick(self, now: float) -> None:
        with self._lock:
            out, zero = self._link.step(now)
            for msg in out:
                self._send(pack(self._tx, msg))
            if zero:
                self._send_setpoint(0.0, 0.0)
            if self._link.needs_reopen:
                self._link.needs_reopen = False
                self._reopen_stream_transport()

    def _reopen_stream_transport(self) -> None:
        # UDP has no connection to lose; TCP and serial are reopened after a fault
        if self._transport.datagram:
            return
        try:
            self._transport.close()
            self._transport = open_transport(self._endpoint)
            self.counters["reconnects"] += 1
        except OSError as exc:
            self.counters["reconnect_failures"] += 1
            log.warning("mavlink: reconnect to %s failed: %s", self.settings.url, exc)
            self._link.needs_reopen = True

    def _send(self, frame: bytes) -> None:
        if self._transport.send(frame):
            self.counters["tx_frames"] += 1
        else:
            self.counters["tx_failed"] += 1

    def _send_setpoint(self, vx: float, yaw_rate: float) -> None:
        ap = self._link.autopilot
        if ap is None:
            return
        ms = int((self._clock() - self._t0) * 1000.0)
        self._send(encode_velocity_yaw_rate(self._tx, ap.system_id, ap.component_id, ms, vx, yaw_rate))

    def _note_reject(self, now: float, name: str) -> None:
        self._last_reject_s = now
        self.counters[name] += 1
        if self.counters[name] == 1:  # log the first of each kind; the counters tell the rest
            log.warning("mavlink: first %s from %s", name, self.settings.url)

    # -- message handlers (validate every field before it is believed) ----

    def _handle(self, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            reason = self._link.on_heartbeat(msg, now)
            if reason is not None:
                if reason.startswith("rejected"):
                    self._note_reject(now, reason)
                else:
                    self.counters[reason] += 1
            elif self._endpoint.kind == "udpin":
                self._transport.accept_peer()
            return
        if not self._link.is_from_autopilot(msg):
            self.counters["ignored_other_system"] += 1
            return
        handler = self._HANDLERS.get(kind)
        if handler is None:
            self.counters["ignored_" + kind.lower()] += 1
            return
        if not handler(self, msg, now):
            self._note_reject(now, f"rejected_bad_{kind.lower()}")

    def _on_command_ack(self, msg, now: float) -> bool:
        self._link.on_command_ack(msg, now)
        return True

    def _on_param_value(self, msg, now: float) -> bool:
        if not math.isfinite(msg.param_value):
            return False
        self._link.on_param_value(msg, now)
        return True

    def _on_local_position(self, msg, now: float) -> bool:
        vals = (msg.x, msg.y, msg.vx, msg.vy)
        if not all(math.isfinite(v) for v in vals) or max(abs(msg.x), abs(msg.y)) > MAX_COORD_M or max(abs(msg.vx), abs(msg.vy)) > MAX_RATE:
            return False
        self._pos = (now, msg.x, msg.y, msg.vx, msg.vy)
        return True

    def _on_attitude(self, msg, now: float) -> bool:
        if not (math.isfinite(msg.yaw) and math.isfinite(msg.yawspeed)) or abs(msg.yaw) > 2 * math.pi or abs(msg.yawspeed) > MAX_RATE:
            return False
        self._att = (now, msg.yaw, msg.yawspeed)
        return True

    def _on_obstacle_distance(self, msg, now: float) -> bool:
        inc = msg.increment_f if msg.increment_f != 0.0 else float(msg.increment)
        yaw = self._att[1] if self._att is not None else None
        scan = frames.obstacle_distance_to_scan(now, msg.distances, inc, msg.angle_offset, msg.min_distance, msg.max_distance, msg.frame, yaw)
        if scan is None:
            return False
        self._obstacle = scan
        return True

    def _on_distance_sensor(self, msg, now: float) -> bool:
        if msg.orientation > 7:
            self.counters["ignored_distance_sensor_orientation"] += 1  # up/down/custom: not a planar sector
            return True
        if msg.max_distance <= 0 or msg.min_distance > msg.max_distance:
            return False
        d = msg.current_distance
        r = d / 100.0 if msg.min_distance <= d <= msg.max_distance else math.nan
        self._dist[msg.orientation] = (r, msg.min_distance / 100.0, msg.max_distance / 100.0)
        self._dist_stamp = now
        return True

    def _on_sys_status(self, msg, now: float) -> bool:
        self.battery_mv = msg.voltage_battery
        return True

    _HANDLERS = {
        "COMMAND_ACK": _on_command_ack,
        "PARAM_VALUE": _on_param_value,
        "LOCAL_POSITION_NED": _on_local_position,
        "ATTITUDE": _on_attitude,
        "OBSTACLE_DISTANCE": _on_obstacle_distance,
        "DISTANCE_SENSOR": _on_distance_sensor,
        "SYS_STATUS": _on_sys_status,
    }
