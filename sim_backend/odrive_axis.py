"""One emulated ODrive axis (firmware 0.5.x behaviour that a driver can observe).

States IDLE and CLOSED_LOOP_CONTROL; velocity control with a first-order lag
(and the VEL_RAMP input mode's rate limit); Heartbeat every 100 ms and
Get_Encoder_Estimates every 10 ms by default (the firmware's defaults); the
watchdog, fed only by Set_Input_Vel, which on expiry sets axis error
WATCHDOG_TIMER_EXPIRED (0x800) and drops the axis to IDLE, stopping the wheel.
A closed-loop request while an error is latched is refused, as on the
firmware: the master has to send Clear_Errors first.

Time comes in as ``now_s`` arguments; the axis owns no clock and no bus.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

from fleetctl.settings import field
from sim_backend import odrive_frames as f


@dataclass(frozen=True)
class AxisConfig:
    tau_s: float = field(0.05, ge=0.0, le=5.0, doc="velocity loop first-order lag; 0 = instant")
    # A commissioned board, not the firmware's default (watchdog disabled): firmware
    # 0.5.x CANSimple has no message to set axis.config.watchdog_timeout, so it is
    # set with odrivetool when the vehicle is built.  0.25 s = 5 periods of the
    # fleet's 20 Hz control loop: the wheels of a driver process that died are
    # down to 2 % of their speed 0.5 s after its last Set_Input_Vel (0.25 s of
    # watchdog, then the velocity loop's lag).
    watchdog_timeout_s: float = field(0.25, ge=0.0, le=60.0, doc="0 disables the watchdog")
    heartbeat_period_s: float = field(0.1, gt=0.0, le=10.0)
    encoder_period_s: float = field(0.01, ge=0.0, le=10.0, doc="0 = estimates only on RTR request")
    vel_limit_turns_s: float = field(100.0, gt=0.0)
    vel_ramp_rate_turns_s2: float = field(200.0, gt=0.0, doc="VEL_RAMP input mode slope")


@dataclass
class AxisFaults:
    """Faults a test switches on and off at run time."""

    drop_heartbeats: bool = False
    mute: bool = False  # sends nothing at all (a dead board)
    motor_error_flag: bool = False


class EmulatedAxis:
    def __init__(self, node: int, config: AxisConfig, now_s: float):
        self.node = node
        self.cfg = config
        self.faults = AxisFaults()
        self.state = f.STATE_IDLE
        self.control_mode = f.CONTROL_POSITION  # firmware default until Set_Controller_Mode
        self.input_mode = f.INPUT_PASSTHROUGH
        self.axis_error = 0
        self.input_vel = 0.0
        self.setpoint = 0.0  # after the input-mode ramp
        self.vel = 0.0  # actual motor speed, turns/s
        self.pos = 0.0  # motor turns
        self.counts: Counter[str] = Counter()
        self._last_s = now_s
        self._fed_s = now_s
        self._next_hb_s = now_s
        self._next_enc_s = now_s

    # --- frames from the master

    def receive(self, cmd: int, data: bytes, is_remote: bool, now_s: float) -> list[tuple[int, bytes]]:
        """Act on one frame addressed to this node; returns immediate replies."""
        if is_remote:
            if cmd == f.CMD_ENCODER_ESTIMATES:  # an RTR request: telemetry, does not feed the watchdog
                return [(cmd, f.encoder_estimates(self.pos, self.vel))]
            if cmd == f.CMD_HEARTBEAT:
                return [(cmd, self._heartbeat())]
            self.counts["rx_ignored"] += 1
            return []
        if cmd == f.CMD_SET_INPUT_VEL:
            self._set_input_vel(data, now_s)
        elif cmd == f.CMD_SET_AXIS_STATE:
            self._request_state(data, now_s)
        elif cmd == f.CMD_SET_CONTROLLER_MODE:
            if len(data) != 8:
                self.counts["rx_bad"] += 1
                return []
            self.control_mode, self.input_mode = f.read_u32(data, 0), f.read_u32(data, 4)
        elif cmd == f.CMD_CLEAR_ERRORS:
            self.axis_error = 0
            self.counts["clear_errors"] += 1
        elif cmd == f.CMD_ESTOP:
            self._trip(f.ERR_ESTOP_REQUESTED)
        elif cmd in f.AXIS_TO_MASTER:
            self.counts["rx_ignored"] += 1  # our own cyclic frames echoed back
        else:
            self.counts["rx_unhandled"] += 1
        return []

    def _set_input_vel(self, data: bytes, now_s: float) -> None:
        if len(data) != 8:
            self.counts["rx_bad"] += 1
            return
        vel = f.read_finite_f32(data, 0)
        if vel is None:
            self.counts["rx_bad"] += 1
            return
        self.input_vel = max(-self.cfg.vel_limit_turns_s, min(self.cfg.vel_limit_turns_s, vel))
        self._fed_s = now_s
        self.counts["input_vel"] += 1

    def _request_state(self, data: bytes, now_s: float) -> None:
        if len(data) < 4:
            self.counts["rx_bad"] += 1
            return
        want = f.read_u32(data)
        if want == f.STATE_IDLE:
            self.state = f.STATE_IDLE
        elif want == f.STATE_CLOSED_LOOP:
            if self.axis_error:
                self.counts["closed_loop_refused"] += 1
                return
            self.state = f.STATE_CLOSED_LOOP
            self._fed_s = now_s  # entering closed loop starts the watchdog afresh
            self.input_vel = 0.0
        else:
            self._trip(f.ERR_INVALID_STATE)  # calibration etc. are not emulated

    def inject_error(self, bits: int) -> None:
        """Raise axis error bits (a fault on the board): the axis leaves closed loop."""
        self._trip(bits)

    def _trip(self, bits: int) -> None:
        self.axis_error |= bits
        self.state = f.STATE_IDLE
        self.input_vel = 0.0

    # --- time

    def advance(self, now_s: float) -> list[tuple[int, bytes]]:
        """Move the wheel to ``now_s``; returns the cyclic frames now due."""
        dt = max(0.0, now_s - self._last_s)
        self._last_s = now_s
        wd = self.cfg.watchdog_timeout_s
        if self.state == f.STATE_CLOSED_LOOP and wd > 0.0 and now_s - self._fed_s > wd:
            self._trip(f.ERR_WATCHDOG_TIMER_EXPIRED)
            self.counts["watchdog_expired"] += 1
        self._integrate(dt)
        out: list[tuple[int, bytes]] = []
        if now_s >= self._next_hb_s:
            self._next_hb_s = _next(self._next_hb_s, self.cfg.heartbeat_period_s, now_s)
            if not self.faults.drop_heartbeats:
                out.append((f.CMD_HEARTBEAT, self._heartbeat()))
        if self.cfg.encoder_period_s > 0.0 and now_s >= self._next_enc_s:
            self._next_enc_s = _next(self._next_enc_s, self.cfg.encoder_period_s, now_s)
            out.append((f.CMD_ENCODER_ESTIMATES, f.encoder_estimates(self.pos, self.vel)))
        return [] if self.faults.mute else out

    def _integrate(self, dt: float) -> None:
        running = self.state == f.STATE_CLOSED_LOOP and self.control_mode == f.CONTROL_VELOCITY
        target = self.input_vel if running else 0.0
        if self.input_mode == f.INPUT_VEL_RAMP and running:
            step = self.cfg.vel_ramp_rate_turns_s2 * dt
            self.setpoint += max(-step, min(step, target - self.setpoint))
        else:
            self.setpoint = target
        v0 = self.vel
        if self.cfg.tau_s > 0.0:
            self.vel += (self.setpoint - self.vel) * (1.0 - math.exp(-dt / self.cfg.tau_s))
        else:
            self.vel = self.setpoint
        self.pos += 0.5 * (v0 + self.vel) * dt

    def _heartbeat(self) -> bytes:
        return f.heartbeat(self.axis_error, self.state, motor_flag=self.faults.motor_error_flag)


def _next(due: float, period: float, now: float) -> float:
    # no burst of catch-up frames after a long step: real firmware skips them too
    nxt = due + period
    return nxt if nxt > now else now + period
