"""The ``fleetctl`` command line.  Each sub-command lives in its own module
under :mod:`fleetctl.commands` with ``register(subparsers)``; this file only
dispatches.  Exit codes: 0 ok, 1 the run failed its checks, 2 bad input."""

from __future__ import annotations

import argparse
import importlib
import sys

from fleetctl import __version__
from fleetctl.settings import SettingsError

COMMAND_MODULES = (
    "fleetctl.commands.sim",
    "fleetctl.commands.bench",
    "fleetctl.commands.sitl",
    "fleetctl.commands.vehicle",
    "fleetctl.commands.router",
    "fleetctl.commands.replay",
    "fleetctl.commands.status",
    "fleetctl.commands.sweep",
    "fleetctl.commands.launch",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fleetctl", description=__doc__.split("\n")[0])
    parser.add_argument("--version", action="version", version=f"fleetctl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except SettingsError as exc:
        print(f"fleetctl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
