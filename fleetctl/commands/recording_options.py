"""The recording and live-view options every running command shares
(``sim``, ``vehicle``, and ``launch``): parse, check before anything is
written, and build the recorder (docs/recording.md).  mcap and foxglove-sdk
are imported only when a recorder is built."""

from __future__ import annotations

import math
from pathlib import Path

from fleetctl.settings import SettingsError


def add_record_arguments(p, default: str) -> None:
    p.add_argument("--record", type=Path, default=None, help=f"MCAP recording (default: {default})")
    p.add_argument("--no-record", action="store_true", help="write no recording")


def add_live_arguments(p, *, paced: bool) -> None:
    p.add_argument("--live", action="store_true", help="serve the channels over the Foxglove WebSocket protocol" + (", paced to real time" if paced else ""))
    p.add_argument("--live-port", type=int, default=8765, help="port of the Foxglove WebSocket server on 127.0.0.1 (0: any free one)")
    if paced:
        p.add_argument("--speed", type=float, default=1.0, help="with --live: simulated seconds per wall-clock second")


def check(args, where: str) -> None:
    """Refuse bad recording options (exit 2) before the command writes anything."""
    speed = getattr(args, "speed", 1.0)
    if not (math.isfinite(speed) and speed > 0.0):
        raise SettingsError(where, "--speed", "must be a positive number")
    if not 0 <= getattr(args, "live_port", 0) <= 65535:
        raise SettingsError(where, "--live-port", "must be a port number (0-65535)")
    if args.no_record and args.record is not None:
        raise SettingsError(where, "--no-record", "contradicts --record")


def record_path(args, default: Path) -> Path | None:
    return None if args.no_record else (args.record or default)


def live_server(args, where: str):
    """The Foxglove WebSocket server ``--live`` asks for, or None."""
    if not getattr(args, "live", False):
        return None
    from fleetctl.recording.live import LiveServer

    try:
        live = LiveServer(port=args.live_port)
    except Exception as exc:  # the port is taken
        raise SettingsError(where, "--live-port", f"cannot serve on 127.0.0.1:{args.live_port}: {exc}") from None
    print(f"{where}: Foxglove WebSocket on ws://127.0.0.1:{live.port}", flush=True)
    return live


def sim_recorder(args, out: Path, where: str = "fleetctl sim"):
    """The lockstep run's recorder (DIR/run.mcap and/or the live server), or None."""
    path = record_path(args, out / "run.mcap")
    if path is None and not args.live:
        return None
    from fleetctl.recording.live import Pacer
    from fleetctl.recording.sim_recorder import SimRecorder

    live = live_server(args, where)
    return SimRecorder.to_file(path, baseline=args.baseline, live=live, pacer=Pacer(args.speed) if live is not None else None)
