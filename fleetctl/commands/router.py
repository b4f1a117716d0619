"""``fleetctl router --listen EP``: a Zenoh router for a bench without zenohd.

Listens on the explicit endpoints given (never on every interface), routes
until SIGINT/SIGTERM or ``--duration``, then prints one JSON line of counters.
"""

from __future__ import annotations

import json
import math

from fleetctl.commands.options import run_until_signalled, zenoh_bus
from fleetctl.settings import SettingsError


def register(sub) -> None:
    p = sub.add_parser("router", help="run a Zenoh router (stands in for zenohd)")
    p.add_argument("--listen", action="append", default=[], help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--zenoh-config", default=None, help="router JSON5 config instead of --listen")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0.0):
        raise SettingsError("fleetctl router", "--duration", "must be a positive number of seconds")
    if not args.listen and not args.zenoh_config:
        raise SettingsError("fleetctl router", "--listen", "name at least one endpoint (or --zenoh-config)")
    bus = zenoh_bus(args.zenoh_config, "router", (), args.listen, where="fleetctl router")
    try:
        run_until_signalled(args.duration)
    finally:
        bus.close()
    print(json.dumps({"role": "router", "bus": dict(bus.counters)}), flush=True)
    return 0
