"""The connection state machine: who the autopilot is, which mode it must be
in, and whether we may command it.

    CONNECTING --autopilot HEARTBEAT--> HANDSHAKE --mode+armed confirmed--> ACTIVE
        ^                                   |  \\ retries exhausted / DENIED      |
        |                                   v   `-----------------> FAULT <-------'
        `---- (stream transports reopen) -- FAULT --heartbeat again, after backoff--> HANDSHAKE

ACTIVE -> FAULT when the autopilot's HEARTBEAT is missing for
``heartbeat_timeout_s`` (3 missed at 1 Hz), or when it leaves the mode / disarms
under us.  The latter is sticky unless ``reacquire_after_mode_loss``: a human
with a transmitter may have taken over and must not be fought.

Handshake.  First the autopilot's setpoint timeout is set to
``setpoint_timeout_s`` with PARAM_SET (GUID_TIMEOUT on ArduPilot,
COM_OF_LOSS_T on PX4) and confirmed by the PARAM_VALUE it answers with, so
that a vehicle whose companion process dies stops within that time instead of
the firmware default (3 s / 1 s); a value the autopilot does not keep is a
FAULT, and so is a PARAM_VALUE showing it changed later.  Then, ArduPilot
(heartbeat.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA):
MAV_CMD_DO_SET_MODE(param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = 15,
Rover GUIDED), then MAV_CMD_COMPONENT_ARM_DISARM(1).  PX4
(MAV_AUTOPILOT_PX4): OFFBOARD can only be entered while setpoints are already
streaming, so zero setpoints stream for ``px4_prestream_s`` first and keep
streaming throughout; the mode is main mode 6 (PX4_CUSTOM_MAIN_MODE_OFFBOARD),
carried in bits 16-23 of HEARTBEAT.custom_mode and sent as param2 of
DO_SET_MODE.  Every command waits for its COMMAND_ACK *and* for a HEARTBEAT
showing the result (the next step starts on the ACK; ACTIVE waits for the
HEARTBEAT), retried ``command_retries`` times.

The class does no I/O: ``step`` and the ``on_*`` handlers return message
objects for the driver to pack and send, so its decisions are testable and
its clock is whatever the driver passes in.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from drivers.mavlink.config import MavlinkSettings

ROVER_MODE_GUIDED = 15
PX4_MAIN_MODE_OFFBOARD = 6
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_STATE_ACTIVE = 4
MAV_PARAM_TYPE_REAL32 = 9
PARAM_SET_STEP = -1  # the handshake's PARAM_SET, tracked like a command
TIMEOUT_PARAM_TOLERANCE = 1e-4  # PARAM_VALUE carries a float32
# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED, IN_PROGRESS = 0, 1, 2, 3, 4, 5
RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}


class LinkState(enum.Enum):
    CONNECTING = "connecting"
    HANDSHAKE = "handshake"
    ACTIVE = "active"
    FAULT = "fault"
    CLOSED = "closed"


class Flavour(enum.Enum):
    ARDUPILOT = "ardupilot"
    PX4 = "px4"


def timeout_param(flavour: "Flavour") -> str:
    """The autopilot's guided / offboard setpoint timeout parameter (seconds)."""
    return "GUID_TIMEOUT" if flavour is Flavour.ARDUPILOT else "COM_OF_LOSS_T"


def px4_main_mode(custom_mode: int) -> int:
    return (custom_mode >> 16) & 0xFF


@dataclass
class Autopilot:
    system_id: int
    component_id: int
    flavour: Flavour
    custom_mode: int = 0
    armed: bool = False
    last_heartbeat_s: float = 0.0

    @property
    def in_control_mode(self) -> bool:
        if self.flavour is Flavour.ARDUPILOT:
            return self.custom_mode == ROVER_MODE_GUIDED
        return px4_main_mode(self.custom_mode) == PX4_MAIN_MODE_OFFBOARD


@dataclass
class _Pending:
    command: int
    sent_s: float
    attempts: int


class Link:
    def __init__(self, settings: MavlinkSettings, mav):
        self.s = settings
        self.mav = mav  # used to build message objects only
        self.state = LinkState.CONNECTING
        self.detail = "waiting for autopilot heartbeat"
        self.autopilot: Autopilot | None = None
        self.needs_reopen = False  # set on FAULT; the driver reopens stream transports
        self._pending: _Pending | None = None
        self._acked: set[int] = set()  # commands ACCEPTED in this handshake
        self._timeout_confirmed = False
        self._acked_at = 0.0
        self._handshake_start = 0.0
        self._last_hb_sent = -1e9
        self._last_prestream = -1e9
        self._retry_at = 0.0
        self._backoff = settings.reconnect_backoff_s
        self._sticky = False
        self.transitions: list[tuple[float, LinkState, str]] = []

    # -- inputs ---------------------------------------------------------

    def on_heartbeat(self, msg, now: float) -> str | None:
        """Returns a rejection counter name if this heartbeat is not our autopilot's."""
        if msg.autopilot == MAV_AUTOPILOT_INVALID:
            return "ignored_non_autopilot"  # a GCS or another companion computer
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if self.autopilot is None:
            if self.s.target_system and src_sys != self.s.target_system:
                return "ignored_other_system"
            if self.s.target_component and src_comp != self.s.target_component:
                return "ignored_other_system"
            if msg.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
                flavour = Flavour.ARDUPILOT
            elif msg.autopilot == MAV_AUTOPILOT_PX4:
                flavour = Flavour.PX4
            else:
                return "rejected_unsupported_autopilot"
            self.autopilot = Autopilot(src_sys, src_comp, flavour)
        ap = self.autopilot
        if (src_sys, src_comp) != (ap.system_id, ap.component_id):
            return "ignored_other_system"
        ap.custom_mode = int(msg.custom_mode)
        ap.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        ap.last_heartbeat_s = now
        if self.state is LinkState.CONNECTING:
            self._start_handshake(now)
        elif self.state is LinkState.FAULT and not self._sticky and now >= self._retry_at:
            self._start_handshake(now)
        elif self.state is LinkState.ACTIVE and not (ap.in_control_mode and ap.armed):
            what = "disarmed" if not ap.armed else f"left the control mode (custom_mode {ap.custom_mode})"
            self._fault(now, f"autopilot {what} while active", sticky=not self.s.reacquire_after_mode_loss)
        return None

    def on_command_ack(self, msg, now: float) -> None:
        p = self._pending
        if self.state is not LinkState.HANDSHAKE or p is None or msg.command != p.command:
            return
        if msg.result == ACCEPTED:
            # go on to the next step now; ACTIVE still waits for a HEARTBEAT showing it all
            self._acked.add(p.command)
            self._acked_at = now
            self._pending = None
        elif msg.result in (TEMPORARILY_REJECTED, IN_PROGRESS):
            pass  # the retry timer will resend
        else:
            self._fault(now, f"{self._step_name(p.command)} refused: {RESULT_NAMES.get(msg.result, msg.result)}")

    def on_param_value(self, msg, now: float) -> None:
        ap = self.autopilot
        if ap is None or self.s.setpoint_timeout_s == 0.0 or msg.param_id != timeout_param(ap.flavour):
            return
        want, got = self.s.setpoint_timeout_s, float(msg.param_value)
        ok = abs(got - want) <= TIMEOUT_PARAM_TOLERANCE
        p = self._pending
        if self.state is LinkState.HANDSHAKE and p is not None and p.command == PARAM_SET_STEP:
            if ok:
                self._timeout_confirmed = True
                self._pending = None
            else:
                self._fault(now, f"{msg.param_id} refused: autopilot kept {got:g} s, we asked {want:g} s")
        elif self.state is LinkState.ACTIVE and not ok:
            self._fault(now, f"{msg.param_id} changed to {got:g} s under us (we set {want:g} s)")

    def is_from_autopilot(self, msg) -> bool:
        ap = self.autopilot
        return ap is not None and msg.get_srcSystem() == ap.system_id and msg.get_srcComponent() == ap.component_id

    # -- clock ----------------------------------------------------------

    def step(self, now: float) -> tuple[list, bool]:
        """(messages to send, whether to send a zero setpoint now)."""
        out = []
        if now - self._last_hb_sent >= self.s.heartbeat_period_s:
            self._last_hb_sent = now
            out.append(self.mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE))
        ap = self.autopilot
        if self.state in (LinkState.HANDSHAKE, LinkState.ACTIVE) and ap is not None:
            if now - ap.last_heartbeat_s > self.s.heartbeat_timeout_s:
                self._fault(now, f"autopilot heartbeat lost ({self.s.heartbeat_timeout_s:g} s)")
        zero = False
        if self.state is LinkState.HANDSHAKE:
            out += self._handshake(now)
            if self.autopilot.flavour is Flavour.PX4 and now - self._last_prestream >= 1.0 / self.s.prestream_rate_hz:
                self._last_prestream = now
                zero = True
        return out, zero

    def close(self, now: float) -> None:
        self._set(now, LinkState.CLOSED, "closed")

    # -- internals ------------------------------------------------------

    def _set(self, now: float, state: LinkState, detail: str) -> None:
        if state is not self.state or detail != self.detail:
            self.transitions.append((now, state, detail))
        self.state, self.detail = state, detail

    def _start_handshake(self, now: float) -> None:
        self._pending = None
        self._acked.clear()
        self._timeout_confirmed = self.s.setpoint_timeout_s == 0.0
        self._handshake_start = now
        self._set(now, LinkState.HANDSHAKE, f"handshake with {self.autopilot.flavour.value} system {self.autopilot.system_id}")

    def _fault(self, now: float, detail: str, sticky: bool = False) -> None:
        self._sticky = sticky
        self._retry_at = now + self._backoff
        self._backoff = min(self._backoff * 2.0, self.s.reconnect_backoff_max_s)
        self._pending = None
        self.needs_reopen = True
        self._set(now, LinkState.FAULT, detail)

    def _handshake(self, now: float) -> list:
        ap = self.autopilot
        if not self._timeout_confirmed:
            name = timeout_param(ap.flavour)
            return self._request(now, PARAM_SET_STEP, lambda _attempt: self.mav.param_set_encode(
                ap.system_id, ap.component_id, name.encode(), self.s.setpoint_timeout_s, MAV_PARAM_TYPE_REAL32))
        if ap.flavour is Flavour.PX4 and now - self._handshake_start < self.s.px4_prestream_s:
            return []
        if not (ap.in_control_mode or MAV_CMD_DO_SET_MODE in self._acked):
            if ap.flavour is Flavour.ARDUPILOT:
                params = (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ROVER_MODE_GUIDED, 0)
            else:
                params = (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODE_OFFBOARD, 0)
            return self._command(now, MAV_CMD_DO_SET_MODE, params)
        if not (ap.armed or MAV_CMD_COMPONENT_ARM_DISARM in self._acked):
            return self._command(now, MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0, 0.0))
        if not (ap.in_control_mode and ap.armed):
            # both ACKed; heartbeats come at 1 Hz.  If they still disagree after a
            # heartbeat timeout, the ACKs were not the whole story: ask again.
            if now - self._acked_at > self.s.heartbeat_timeout_s:
                self._acked.clear()
            return []
        self._pending = None
        self._backoff = self.s.reconnect_backoff_s
        self._set(now, LinkState.ACTIVE, f"{ap.flavour.value} system {ap.system_id} armed in control mode")
        return []

    def _command(self, now: float, command: int, params: tuple[float, float, float]) -> list:
        ap = self.autopilot
        return self._request(now, command, lambda attempt: self.mav.command_long_encode(
            ap.system_id, ap.component_id, command, attempt, *params, 0, 0, 0, 0))

    def _request(self, now: float, step: int, build) -> list:
        """Send (or resend after ``ack_timeout_s``) handshake step ``step``;
        ``build(attempt)`` makes its message.  FAULT when the retries are spent."""
        p = self._pending
        if p is not None and p.command == step and now - p.sent_s < self.s.ack_timeout_s:
            return []  # waiting for the answer (and the heartbeat that confirms it)
        attempts = p.attempts + 1 if p is not None and p.command == step else 1
        if attempts > self.s.command_retries + 1:
            self._fault(now, f"{self._step_name(step)} not confirmed after {attempts - 1} attempts")
            return []
        self._pending = _Pending(step, now, attempts)
        return [build(attempts - 1)]

    def _step_name(self, step: int) -> str:
        if step == PARAM_SET_STEP:
            return timeout_param(self.autopilot.flavour)
        return "DO_SET_MODE" if step == MAV_CMD_DO_SET_MODE else "ARM"

    def disarm_message(self):
        ap = self.autopilot
        if ap is None:
            return None
        return self.mav.command_long_encode(ap.system_id, ap.component_id, MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
