"""``fleetctl node``: argument checks, and a router that starts and stops cleanly."""

from __future__ import annotations

import argparse
import json
import socket

import pytest

from fleetctl.commands import node
from fleetctl.settings import SettingsError


def _args(*argv: str):
    p = argparse.ArgumentParser()
    node.register(p.add_subparsers(dest="command"))
    return p.parse_args(["node", *argv])


def test_router_runs_for_its_duration_and_reports(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert node.run(_args("router", "--listen", f"tcp/127.0.0.1:{port}", "--duration", "0.2")) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["role"] == "router"


@pytest.mark.parametrize(
    "argv",
    [
        ("follower", "--id", "0", "--connect", "tcp/127.0.0.1:7447"),
        ("follower", "--id", "5", "--connect", "tcp/127.0.0.1:7447"),
        ("leader", "--id", "2", "--connect", "tcp/127.0.0.1:7447"),
        ("leader", "--connect", "tcp/127.0.0.1:7447", "--duration", "-1"),
        ("router", "--listen", "0.0.0.0:7447"),
        ("follower", "--id", "1", "--mode", "peer", "--connect", "tcp/127.0.0.1:7447"),  # a peer must listen
        ("follower", "--id", "1", "--fleet", "a/b", "--connect", "tcp/127.0.0.1:7447"),
        ("follower", "--id", "1", "--connect", "tcp/127.0.0.1:1"),  # nobody there
    ],
)
def test_bad_arguments_are_settings_errors(argv):
    with pytest.raises(SettingsError):
        node.run(_args(*argv))
