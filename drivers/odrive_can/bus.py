"""Opening the python-can bus, with errors that name what was asked for.

python-can's own errors for a missing interface are terse ("[Errno 97]
Address family not supported by protocol" when the kernel has no SocketCAN,
"[Errno 19] No such device" for a missing can0); a field operator needs the
interface and channel in the message and a hint of what to check.
"""

from __future__ import annotations

import errno

import can

from drivers.odrive_can.config import BusConfig


class BusOpenError(RuntimeError):
    def __init__(self, cfg: BusConfig, cause: BaseException, hint: str):
        self.interface = cfg.interface
        self.channel = cfg.channel
        super().__init__(
            f"cannot open CAN bus interface={cfg.interface!r} channel={cfg.channel!r}: {cause}"
            + (f" ({hint})" if hint else "")
        )


def _hint(cfg: BusConfig, exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    if cfg.interface == "socketcan":
        if code == errno.EAFNOSUPPORT:
            return "this kernel has no SocketCAN (AF_CAN): load the can/can-raw modules or use another interface"
        if code == errno.ENODEV:
            return f"no network interface {cfg.channel!r}: check `ip link show {cfg.channel}`"
        return f"is {cfg.channel!r} up? `ip link set {cfg.channel} up type can bitrate ...`"
    if cfg.interface == "udp_multicast" and isinstance(exc, ImportError):
        return "udp_multicast needs the msgpack package"
    return ""


def open_bus(cfg: BusConfig) -> can.BusABC:
    try:
        return can.Bus(**cfg.kwargs())
    except (OSError, ImportError, can.CanError, ValueError) as exc:
        raise BusOpenError(cfg, exc, _hint(cfg, exc)) from exc
