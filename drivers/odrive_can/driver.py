"""ODrive CANSimple differential-drive driver: a MotionDriver and a PoseSource.

Two ODrive axes (one per wheel) on one python-can bus.  On the control
loop's first ``command`` or ``stop`` (and on :meth:`OdriveCanDriver.arm`) each
axis gets Clear_Errors, Set_Controller_Mode (velocity control) and
Set_Axis_State(CLOSED_LOOP_CONTROL), repeated every 0.5 s for an axis that is
heard idle and error-free but has never reached closed loop (a board that
booted after us).  Not at construction: closed loop starts the axis watchdog,
and a vehicle program still opening its Zenoh session and building its brain
when it expired (0.25 s) found both axes latched in WATCHDOG_TIMER_EXPIRED,
a FAULT nothing re-arms, so a launched leader never started its route.  Until
then the axes are heard IDLE and health is CONNECTING.  ``command`` turns
body (v, w) into two Set_Input_Vel frames; it is the only sender of those,
so the ODrive's watchdog (fed by Set_Input_Vel) expires when the control loop
stops, never kept alive by telemetry.  Firmware 0.5.x CANSimple has no message
that sets the watchdog (the published DBC has none), so the driver cannot
shorten it: ``axis.config.enable_watchdog = True`` and
``axis.config.watchdog_timeout = 0.25`` are set with odrivetool when a vehicle
is commissioned (the emulator's default is that commissioned board), which
stops the wheels of a dead driver process within 0.5 s.

Re-arming after the watchdog: a control loop that stalls past the watchdog
(a process frozen, a machine overloaded) finds its axes latched in
WATCHDOG_TIMER_EXPIRED.  The watchdog has done its job then, and the loop
commanding again is proof it is back, so ``command``/``stop`` clear such an
axis and return it to closed loop (``rearm_after_watchdog``, on by default;
at most every ``ARM_RETRY_S``; counted as ``watchdog_rearms``).  Any other
axis error (motor, encoder, controller) stays latched: :meth:`health` says
FAULT until someone calls :meth:`arm`.

Receiving runs in :meth:`poll`, either on the driver's own thread
(``threaded=True``) or called by the owner (lockstep SITL, tests).  Every
frame goes through one ``try``: bad frames are counted by reason and logged
(first of each kind, then every 1000th), and nothing raised while handling a
frame leaves the loop.  Health is derived on demand from the latest
heartbeats, error frames and send results, using the injected clock, so a
fake clock gives deterministic timeouts.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable

import can

from drivers.odrive_can import protocol as p
from drivers.odrive_can.bus import open_bus
from drivers.odrive_can.config import OdriveCanConfig
from drivers.odrive_can.kinematics import WheelOdometry, body_to_motor, limit_motor_speeds, motor_to_body
from drivers.odrive_can.scanner import UdpScanSource
from fleetctl.core.interfaces import Health, HealthState, PoseEstimate, RangeScan
from fleetctl.settings import from_table

log = logging.getLogger(__name__)

# Linux can/error.h error classes, carried in an error frame's arbitration id.
CAN_ERR_BUSOFF = 0x40
CAN_ERR_RESTARTED = 0x100
SEND_FAILURES_FOR_FAULT = 3
ARM_RETRY_S = 0.5  # how often an idle, never-armed axis is asked again
_INPUT_MODES = {"passthrough": p.INPUT_MODE_PASSTHROUGH, "vel_ramp": p.INPUT_MODE_VEL_RAMP}


@dataclass
class _AxisStatus:
    side: int  # 0 left, 1 right
    node: int
    last_heartbeat_s: float | None = None
    axis_error: int = 0
    axis_state: int = p.AXIS_STATE_UNDEFINED
    error_flags: str = ""
    seen_closed_loop: bool = False
    vel_turns_s: float = 0.0
    armed_s: float = -math.inf

    @property
    def label(self) -> str:
        return f"{'left' if self.side == 0 else 'right'} axis (node {self.node})"


class OdriveCanDriver:
    name = "odrive-can"
    config_class = OdriveCanConfig

    def __init__(
        self,
        config: OdriveCanConfig,
        *,
        bus: can.BusABC | None = None,
        clock: Callable[[], float] = time.monotonic,
        threaded: bool = True,
    ):
        self.config = config
        self._clock = clock
        self._own_bus = bus is None
        self._bus = open_bus(config.bus) if bus is None else bus
        try:
            self._scanner = UdpScanSource(config.scanner, clock) if config.scanner is not None else None
        except OSError:
            if self._own_bus:
                self._bus.shutdown()
            raise
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._counts: Counter[str] = Counter()
        self._axes = {
            config.left_node_id: _AxisStatus(0, config.left_node_id),
            config.right_node_id: _AxisStatus(1, config.right_node_id),
        }
        self._odo = WheelOdometry(config.wheels, config.start_pose, config.max_odometry_step_turns)
        self._pose: PoseEstimate | None = None
        self._bus_off_s: float | None = None
        self._last_reject_s = -math.inf
        self._send_failures = 0
        self._next_rtr_s = -math.inf
        self._closed = False
        self._stop = threading.Event()
        self._started_s = clock()
        self._armed = False  # closed loop is asked for when the control loop first speaks
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._rx_loop, name=f"odrive-can-{config.bus.channel}", daemon=True)
            self._thread.start()

    @classmethod
    def from_table(cls, table: Any, *, source: str = "", **kwargs: Any) -> "OdriveCanDriver":
        return cls(from_table(OdriveCanConfig, table, source=source), **kwargs)

    # --- control side (the node's control loop)

    def arm(self) -> None:
        """Clear errors and (re)enter closed-loop velocity control on both axes.

        Not called automatically after a fault: a latched watchdog or axis
        error is for the node to see in :meth:`health` and decide on."""
        with self._lock:
            self._armed = True
            self._started_s = self._clock()
            for a in self._axes.values():
                a.seen_closed_loop = False
        for node in self._axes:
            self._arm_axis(node)

    def _arm_axis(self, node: int) -> None:
        with self._lock:
            self._axes[node].armed_s = self._clock()
            self._counts["arm_requests"] += 1
        self._send(*p.clear_errors(node))
        self._send(*p.set_controller_mode(node, p.CONTROL_MODE_VELOCITY_CONTROL, _INPUT_MODES[self.config.input_mode]))
        self._send(*p.set_axis_state(node, p.AXIS_STATE_CLOSED_LOOP_CONTROL))

    def command(self, v: float, w: float, stamp_s: float) -> None:
        if not (math.isfinite(v) and math.isfinite(w)):
            self._count("rejected_commands", f"non-finite command v={v} w={w}: sending zero")
            v = w = 0.0
        self._arm_once()
        left, right = body_to_motor(v, w, self.config.wheels)
        left, right, clipped = limit_motor_speeds(left, right, self.config.max_motor_turns_s)
        if clipped:
            with self._lock:
                self._counts["commands_limited"] += 1
        self._send_wheels(left, right)
        with self._lock:
            self._counts["commands"] += 1

    def stop(self) -> None:
        """Hold still (in closed loop: a waiting node's stops are what arm the axes and feed their watchdog)."""
        try:
            self._arm_once()
            self._send_wheels(0.0, 0.0)
        except Exception:  # never raises, by contract
            log.exception("odrive-can: stop failed")

    def _arm_once(self) -> None:
        """On the control loop's calls: arm at the first, re-arm axes the watchdog latched after a silence."""
        if self._closed:
            return
        if not self._armed:
            self.arm()
            return
        if not self.config.rearm_after_watchdog:
            return
        now = self._clock()
        with self._lock:
            expired = [a.node for a in self._axes.values()
                       if a.axis_error == p.AXIS_ERROR_WATCHDOG_TIMER_EXPIRED and not a.error_flags and now - a.armed_s >= ARM_RETRY_S]
            self._counts["watchdog_rearms"] += len(expired)
        for node in expired:
            log.warning("odrive-can: axis %d latched WATCHDOG_TIMER_EXPIRED (the control loop was silent); re-arming", node)
            self._arm_axis(node)

    def close(self) -> None:
        if self._closed:
            return
        try:
            self._send_wheels(0.0, 0.0)  # not stop(): closing must not arm axes that never were
        except Exception:
            log.exception("odrive-can: stop failed")
        for node in self._axes:  # leave the motors unpowered, not holding speed
            self._send(*p.set_axis_state(node, p.AXIS_STATE_IDLE))
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._own_bus:
            self._bus.shutdown()
        if self._scanner is not None:
            self._scanner.close()

    # --- receive side

    def poll(self, timeout: float = 0.0, max_frames: int = 10_000) -> int:
        """Handle frames waiting on the bus (blocking up to ``timeout`` for the first); returns how many."""
        self._request_estimates()
        n = 0
        while n < max_frames:
            try:
                msg = self._bus.recv(timeout if n == 0 else 0.0)
            except (can.CanError, OSError, ValueError) as exc:
                self._count("recv_errors", f"recv failed: {exc}")
                break
            if msg is None:
                break
            n += 1
            self.handle_frame(msg)
        return n

    def handle_frame(self, msg: can.Message) -> None:
        """Account for one received frame. Never raises."""
        now = self._clock()
        try:
            self._handle(msg, now)
        except p.FrameError as exc:
            self._count(exc.reason, str(exc), now)
        except Exception as exc:  # a bug here must not stop the loop; it is counted and logged
            self._count("internal_errors", f"{type(exc).__name__}: {exc}", now)

    def _handle(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame:
            self._on_error_frame(int(msg.arbitration_id), now)
            return
        arb = int(msg.arbitration_id)
        if msg.is_extended_id or not 0 <= arb <= 0x7FF:
            raise p.FrameError("bad_id", f"id 0x{arb:x} (extended={msg.is_extended_id}) is not CANSimple")
        node, _cmd = p.split_id(arb)
        axis = self._axes.get(node)
        if axis is None:
            with self._lock:  # another vehicle's axes on a shared bus: normal
                self._counts["foreign_frames"] += 1
            return
        data = bytes(msg.data)
        if not msg.is_remote_frame and msg.dlc != len(data):
            raise p.FrameError("bad_dlc", f"DLC {msg.dlc} but {len(data)} data bytes")
        out = p.decode(arb, data, is_remote=msg.is_remote_frame)
        if isinstance(out, p.Heartbeat):
            self._on_heartbeat(axis, out, now)
        elif isinstance(out, p.EncoderEstimates):
            self._on_estimates(axis, out, now)
        else:
            with self._lock:  # our own commands echoed back, or requests
                self._counts["ignored_frames"] += 1

    def _on_heartbeat(self, axis: _AxisStatus, hb: p.Heartbeat, now: float) -> None:
        flags = [n for n, f in (("motor", hb.motor_error_flag), ("encoder", hb.encoder_error_flag),
                                ("controller", hb.controller_error_flag)) if f]
        with self._lock:
            self._counts["heartbeats"] += 1
            axis.last_heartbeat_s = now
            axis.axis_error = hb.axis_error
            axis.axis_state = hb.axis_state
            axis.error_flags = ",".join(flags)
            axis.seen_closed_loop |= hb.axis_state == p.AXIS_STATE_CLOSED_LOOP_CONTROL
            # the bus is back once both axes are heard again after a bus-off
            if self._bus_off_s is not None and all(
                a.last_heartbeat_s is not None and a.last_heartbeat_s > self._bus_off_s for a in self._axes.values()
            ):
                self._bus_off_s = None
            # An axis that boots after us missed arm(): repeat the request while it
            # has never reached closed loop and reports no error.  Once it has been
            # in closed loop, leaving it is a fault for the node to handle.
            rearm = (self._armed and not axis.seen_closed_loop and hb.axis_error == 0 and hb.axis_state == p.AXIS_STATE_IDLE
                     and now - axis.armed_s >= ARM_RETRY_S)
        if rearm and not self._closed:
            self._arm_axis(axis.node)

    def _on_estimates(self, axis: _AxisStatus, est: p.EncoderEstimates, now: float) -> None:
        with self._lock:
            self._counts["encoder_estimates"] += 1
            axis.vel_turns_s = est.vel_turns_s
            jumps = self._odo.jumps
            self._odo.update(axis.side, est.pos_turns)
            if self._odo.jumps != jumps:
                self._counts["odometry_jumps"] += 1
            if self._odo.steps or self._pose is None:
                left, right = (self._axes[self.config.left_node_id].vel_turns_s,
                               self._axes[self.config.right_node_id].vel_turns_s)
                v, w = motor_to_body(left, right, self.config.wheels)
                x, y, th = (float(c) for c in self._odo.pose)
                self._pose = PoseEstimate(now, x, y, th, v, w)

    def _on_error_frame(self, err_class: int, now: float) -> None:
        if err_class & CAN_ERR_BUSOFF:
            with self._lock:
                self._bus_off_s = now
            self._count("bus_off_events", "error frame reports bus-off", now)
        elif err_class & CAN_ERR_RESTARTED:
            with self._lock:
                self._bus_off_s = None
                self._counts["controller_restarts"] += 1
        else:
            self._count("error_frames", f"error frame class 0x{err_class:x}", now)

    def _request_estimates(self) -> None:
        if self.config.encoder_mode != "rtr" or self._closed:
            return
        now = self._clock()
        if now < self._next_rtr_s:
            return
        self._next_rtr_s = now + self.config.encoder_period_s
        for node in self._axes:
            self._send(p.arbitration_id(node, p.GET_ENCODER_ESTIMATES), b"", remote=True)

    def _rx_loop(self) -> None:
        period = self.config.encoder_period_s if self.config.encoder_mode == "rtr" else 0.05
        while not self._stop.is_set():
            try:
                if self.poll(timeout=period) == 0 and self._counts["recv_errors"]:
                    self._stop.wait(period)  # a failing bus: do not spin
            except Exception as exc:  # poll already catches; this is the last line of defence
                self._count("internal_errors", f"rx loop: {exc}")
                self._stop.wait(period)

    # --- state

    def pose(self) -> PoseEstimate | None:
        with self._lock:
            return self._pose

    def scan(self) -> RangeScan | None:
        """The configured scanner's newest fresh scan (RangeSource); None without a scanner."""
        return self._scanner.scan() if self._scanner is not None else None

    @property
    def counters(self) -> dict[str, int]:
        with self._lock:
            out = dict(self._counts)
        if self._scanner is not None:
            out |= {f"scanner_{k}": v for k, v in self._scanner.counters.items()}
        return out

    def health(self) -> Health:
        now = self._clock()
        with self._lock:
            counters = dict(self._counts)
            if self._closed:
                return Health(HealthState.STOPPED, "closed", counters)
            faults, waiting, degraded = self._problems(now)
        if faults:
            return Health(HealthState.FAULT, "; ".join(faults), counters)
        if waiting:
            return Health(HealthState.CONNECTING, "; ".join(waiting), counters)
        if degraded:
            return Health(HealthState.DEGRADED, "; ".join(degraded), counters)
        return Health(HealthState.OK, "both axes in closed loop", counters)

    def _problems(self, now: float) -> tuple[list[str], list[str], list[str]]:
        faults: list[str] = []
        waiting: list[str] = []
        degraded: list[str] = []
        if self._bus_off_s is not None:
            faults.append("bus-off reported by the CAN controller")
        try:
            if self._bus.state is can.BusState.ERROR:
                faults.append("CAN bus in ERROR state")
        except (NotImplementedError, can.CanError, OSError):
            pass  # interface cannot tell; heartbeats still can
        if self._send_failures >= SEND_FAILURES_FOR_FAULT:
            faults.append(f"cannot transmit ({self._send_failures} sends failed in a row)")
        timeout = self.config.heartbeat_period_s * self.config.heartbeat_timeout_periods
        for a in self._axes.values():
            if a.last_heartbeat_s is None:
                (faults if now - self._started_s > timeout else waiting).append(f"{a.label}: no heartbeat yet")
            elif now - a.last_heartbeat_s > timeout:
                faults.append(f"{a.label}: heartbeat lost for {now - a.last_heartbeat_s:.2f} s")
            elif a.axis_error:
                faults.append(f"{a.label}: axis error {p.axis_error_text(a.axis_error)}")
            elif a.error_flags:
                faults.append(f"{a.label}: {a.error_flags} error flag set")
            elif a.axis_state != p.AXIS_STATE_CLOSED_LOOP_CONTROL:
                state = p.AXIS_STATE_NAMES.get(a.axis_state, str(a.axis_state))
                (degraded if a.seen_closed_loop else waiting).append(f"{a.label}: state {state}, not closed loop")
        if now - self._last_reject_s < self.config.degraded_window_s:
            degraded.append("rejected frames in the last %.1f s" % self.config.degraded_window_s)
        return faults, waiting, degraded

    # --- helpers

    def _send_wheels(self, left: float, right: float) -> None:
        self._send(*p.set_input_vel(self.config.left_node_id, left))
        self._send(*p.set_input_vel(self.config.right_node_id, right))

    def _send(self, arb: int, data: bytes, remote: bool = False) -> bool:
        msg = can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_remote_frame=remote,
                          dlc=8 if remote else len(data))
        try:
            with self._send_lock:
                self._bus.send(msg, timeout=0.05)
        except (can.CanError, OSError, ValueError) as exc:
            with self._lock:
                self._send_failures += 1
            self._count("send_errors", f"send 0x{arb:03x} failed: {exc}")
            return False
        with self._lock:
            self._send_failures = 0
        return True

    def _count(self, reason: str, detail: str, now: float | None = None) -> None:
        with self._lock:
            self._counts[reason] += 1
            n = self._counts[reason]
            self._last_reject_s = self._clock() if now is None else now
        if n == 1 or n % 1000 == 0:
            log.warning("odrive-can: %s (%d so far)", detail, n)
