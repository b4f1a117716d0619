"""``fleetctl status --connect EP --fleet NAME``: the fleet in the terminal.

Subscribes over Zenoh (a client session on the explicit endpoints) to every
key of the fleet and shows vehicles, roles, epoch, formation, slot errors,
link ages, driver health and faults (:class:`~fleetctl.recording.fleet_view.FleetView`),
refreshed with ``rich`` until SIGINT/SIGTERM or ``--duration``.  ``--once``
listens ``--wait`` seconds and prints one snapshot (``--json``: one JSON
object, for scripts); exit 1 if no vehicle was heard.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time

from fleetctl.commands.options import zenoh_bus
from fleetctl.recording.fleet_view import FleetView
from fleetctl.settings import SettingsError
from fleetctl.transport.keys import FleetKeys


def register(sub) -> None:
    p = sub.add_parser("status", help="show a running fleet (over Zenoh) in the terminal")
    p.add_argument("--connect", action="append", default=[], help="endpoint of a router or peer, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--zenoh-config", default=None, help="client JSON5 config instead of --connect")
    p.add_argument("--fleet", required=True, help="fleet name (the vehicles' `fleet`)")
    p.add_argument("--mission", default=None, help="the fleet's mission (scenario): its guide offset gives the slot errors")
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    p.add_argument("--json", action="store_true", help="with --once: one JSON object")
    p.add_argument("--wait", type=float, default=2.0, help="with --once: listen this many seconds first")
    p.add_argument("--duration", type=float, default=None, help="stop the live view after this many seconds")
    p.set_defaults(func=run)


def _positive(name: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0.0):
        raise SettingsError("fleetctl status", name, "must be a positive number of seconds")


def run(args) -> int:
    _positive("--wait", args.wait)
    _positive("--duration", args.duration)
    try:
        keys = FleetKeys(args.fleet)
    except ValueError as exc:
        raise SettingsError("fleetctl status", "--fleet", str(exc)) from None
    if not args.connect and not args.zenoh_config:
        raise SettingsError("fleetctl status", "--connect", "name the endpoint of a router or peer (or --zenoh-config)")
    guide = None
    if args.mission:
        from fleetctl.scenario import load_scenario

        guide = load_scenario(args.mission).vehicle.guide_offset_m
    view = FleetView(args.fleet, guide)
    bus = zenoh_bus(args.zenoh_config, "client", args.connect, (), where="fleetctl status")
    try:
        bus.subscribe(keys.all, view.on_payload)
        if args.once:
            time.sleep(args.wait)
            snap = view.snapshot()
            print(json.dumps(snap) if args.json else _text(snap), flush=True)
            return 0 if snap["vehicles"] else 1
        _live(view, args.duration)
        return 0
    finally:
        bus.close()


def _table(snap: dict):
    from rich.table import Table

    title = (f"fleet {snap['fleet']}  epoch {snap['epoch']}  formation {snap['formation'] or '?'}"
             + ("  (changing)" if snap["in_transition"] else ""))
    table = Table(title=title)
    for col in ("vehicle", "role", "leader", "health", "x", "y", "v", "slot error (m)", "state age (s)", "command age (s)"):
        table.add_column(col, justify="right" if col not in ("role", "health") else "left")
    for v in snap["vehicles"]:
        pose = v["pose"] or [None, None, None]
        style = "bold red" if v["health"] in ("fault", "stopped") else None
        table.add_row(str(v["id"]), v["role"], _f(v["leader"]), v["health"] or "?", _f(pose[0], 2), _f(pose[1], 2), _f(v["v"], 2),
                      _f(v["slot_error_m"], 3), _f(v["state_age_s"], 2), _f(v["formation_age_s"], 2), style=style)
    if snap["faults"]:
        table.caption = "faults: " + ", ".join(f"vehicle {f['vehicle']} {f['health']}" for f in snap["faults"])
    return table


def _f(x, digits: int | None = None) -> str:
    if x is None:
        return "-"
    return f"{x:.{digits}f}" if digits is not None else str(x)


def _text(snap: dict) -> str:
    from rich.console import Console

    console = Console(width=140, record=True)
    with console.capture() as cap:
        console.print(_table(snap))
    return cap.get().rstrip("\n")


def _live(view: FleetView, duration_s: float | None) -> None:
    from rich.live import Live

    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    end = math.inf if duration_s is None else time.monotonic() + duration_s
    try:
        with Live(_table(view.snapshot()), refresh_per_second=4) as live:
            while not stop.wait(0.25) and time.monotonic() < end:
                live.update(_table(view.snapshot()))
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
