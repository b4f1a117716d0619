"""Recording and status on real vehicle processes: a leader and a follower on
standalone `sim` drivers over a `fleetctl router` (random free ports), each
writing its MCAP file; `fleetctl status --once --json` lists both with their
roles; the follower killed with SIGKILL leaves a recording that still reads."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader

from fleetctl.cli import main
from fleetctl.recording.mcap_file import read_messages
from test_vehicle_cli import _free_port, _wait_for_listener

ROOT = Path(__file__).resolve().parents[1]


def _wait_for_file(path: Path, min_bytes: int, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if path.exists() and path.stat().st_size >= min_bytes:
            return
        time.sleep(0.2)
    raise AssertionError(f"{path} not written")


def test_vehicle_recordings_status_and_a_sigkill(tmp_path, capsys):
    port = _free_port()
    fleet = f"r{os.getpid()}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cli = [sys.executable, "-m", "fleetctl.cli"]
    cfgs = []
    for src in ("leader-sim.toml", "follower-sim.toml"):
        text = (ROOT / "deploy" / "vehicles" / src).read_text().replace("7447", str(port)).replace('"demo"', f'"{fleet}"')
        cfgs.append(tmp_path / src)
        cfgs[-1].write_text(text)
    router = subprocess.Popen([*cli, "router", "--listen", f"tcp/127.0.0.1:{port}", "--duration", "40"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=tmp_path)
    procs = []
    try:
        _wait_for_listener(port)
        leader = subprocess.Popen([*cli, "vehicle", "--config", str(cfgs[0]), "--duration", "30", "--record", "leader.mcap"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
        follower = subprocess.Popen([*cli, "vehicle", "--config", str(cfgs[1]), "--duration", "30"],  # the default file name
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
        procs = [leader, follower]
        _wait_for_file(tmp_path / "leader.mcap", 20_000)
        time.sleep(1.0)
        rc = main(["status", "--connect", f"tcp/127.0.0.1:{port}", "--fleet", fleet, "--mission", "formation-keeping", "--once", "--json", "--wait", "1.5"])
        snap = json.loads(capsys.readouterr().out.splitlines()[-1])
        follower.send_signal(signal.SIGKILL)
        follower.wait(10)
        leader.send_signal(signal.SIGTERM)
        out, err = leader.communicate(timeout=20)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        router.terminate()
        router.wait(10)
    assert rc == 0
    heard = {v["id"]: v for v in snap["vehicles"] if v["health"] is not None}
    assert set(heard) == {0, 1}, snap
    assert heard[0]["role"] == "decision-maker" and heard[1]["role"] == "follower" and heard[1]["leader"] == 0
    assert heard[0]["health"] == heard[1]["health"] == "ok"
    assert heard[1]["slot_error_m"] is not None and heard[1]["slot_error_m"] < 0.5
    assert snap["formation"] and snap["epoch"] == 0 and not snap["faults"]
    assert all(v["state_age_s"] < 1.0 for v in heard.values())

    assert leader.returncode == 0, err
    assert json.loads(out.splitlines()[-1])["recording"] == "leader.mcap"
    with open(tmp_path / "leader.mcap", "rb") as fh:  # stopped by a signal: a complete file with its summary
        summary = make_reader(fh).get_summary()
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert topics["/decision"] == "fleetctl.Decision" and topics["/tf"] == "foxglove.FrameTransform"
    assert topics[f"fleet/{fleet}/vehicle/1/state"] == "fleetctl.BusMessage" and topics["/world"] == "foxglove.SceneUpdate"

    killed = list((tmp_path / "recordings").glob("vehicle-1-*.mcap"))
    assert len(killed) == 1
    messages, info = read_messages(killed[0])
    by_topic: dict[str, int] = {}
    for m in messages:
        by_topic[m.topic] = by_topic.get(m.topic, 0) + 1
    assert info["truncated"]  # no footer: it was killed
    assert by_topic.get(f"fleet/{fleet}/vehicle/1/state", 0) > 20 and by_topic.get("/tf", 0) > 20, by_topic
    assert by_topic.get("/vehicle/1/health", 0) >= 2 and by_topic.get(f"fleet/{fleet}/vehicle/1/formation", 0) >= 2
