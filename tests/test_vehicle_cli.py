"""``fleetctl vehicle`` and ``fleetctl router``: config validation (exit 2
naming the file and the key), the shipped example configs, and a leader and a
follower as separate processes on `sim` drivers over a real Zenoh router."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fleetctl import registry
from fleetctl.cli import main
from fleetctl.vehicle_config import load_vehicle_config

ROOT = Path(__file__).resolve().parents[1]
DEPLOY_VEHICLES = sorted((ROOT / "deploy" / "vehicles").glob("*.toml"))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_listener(port: int, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    pytest.fail(f"nothing listens on 127.0.0.1:{port}")


def test_router_runs_for_its_duration_and_reports(capsys):
    assert main(["router", "--listen", f"tcp/127.0.0.1:{_free_port()}", "--duration", "0.2"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["role"] == "router"


@pytest.mark.parametrize("argv", [["router"], ["router", "--listen", "tcp/0.0.0.0:7447"], ["router", "--listen", "tcp/127.0.0.1:1", "--duration", "-1"]])
def test_bad_router_arguments_exit_2(argv, capsys):
    assert main(argv) == 2
    assert capsys.readouterr().err.count("\n") == 1


@pytest.mark.parametrize("path", DEPLOY_VEHICLES, ids=lambda p: p.name)
def test_shipped_vehicle_configs_load(path):
    cfg = load_vehicle_config(path)
    assert cfg.driver_type in registry.available()
    if cfg.zenoh.config_file:
        assert cfg.path(cfg.zenoh.config_file).is_file()


BASE = """vehicle_id = 1
fleet = "t"
mission = "formation-keeping"
[zenoh]
connect = ["tcp/127.0.0.1:1"]
[driver]
type = "sim"
"""


@pytest.mark.parametrize(
    "text, key",
    [
        (BASE + "speed = 3\n", "driver.speed"),
        (BASE.replace("vehicle_id = 1", "vehicle_id = 1\nrole = \"leader\""), "role"),
        (BASE.replace('type = "sim"', 'type = "warp-drive"'), "driver.type"),
        (BASE.replace("vehicle_id = 1", "vehicle_id = 9"), "vehicle_id"),
        (BASE.replace('fleet = "t"', 'fleet = "a/b"'), "fleet"),
        (BASE.replace("[zenoh]", "colour = 1\n[zenoh]"), "colour"),
        (BASE, "zenoh"),  # nobody listens on port 1
        (BASE.replace('connect = ["tcp/127.0.0.1:1"]', 'connect = ["tcp/0.0.0.0:1"]\nmode = "peer"\nlisten = ["tcp/0.0.0.0:0"]'), "zenoh"),
    ],
)
def test_bad_vehicle_configs_exit_2_naming_file_and_key(tmp_path, capsys, text, key):
    path = tmp_path / "v.toml"
    path.write_text(text)
    assert main(["vehicle", "--config", str(path), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and key.split(".")[0] in err, err


def test_leader_and_follower_processes_on_sim_drivers_over_a_zenoh_router(tmp_path):
    port = _free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    fleet = f"t{os.getpid()}"
    cfgs = []
    for src in ("leader-sim.toml", "follower-sim.toml"):
        text = (ROOT / "deploy" / "vehicles" / src).read_text().replace("7447", str(port)).replace('"demo"', f'"{fleet}"')
        cfgs.append(tmp_path / src)
        cfgs[-1].write_text(text)
    cli = [sys.executable, "-m", "fleetctl.cli"]
    router = subprocess.Popen([*cli, "router", "--listen", f"tcp/127.0.0.1:{port}", "--duration", "20"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=tmp_path)
    try:
        _wait_for_listener(port)
        procs = [subprocess.Popen([*cli, "vehicle", "--config", str(c), "--duration", "6"], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path) for c in cfgs]  # recordings/ there
        outs = [p.communicate(timeout=40) for p in procs]
    finally:
        router.terminate()
        router.wait(10)
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
    leader, follower = (json.loads(out.splitlines()[-1]) for out, _ in outs)
    assert leader["node"]["commands"] > 40 and leader["node"]["formations_published"] >= 2
    f = follower["node"]
    assert f["leader_accepted"] > 20 and f["formation_accepted"] >= 1 and f["commands"] > 20, f
    assert not any(k.startswith(("leader_bad", "formation_bad")) for k in f), f
