"""``fleetctl launch``: the scenario as separate processes, judged on ground truth.

The slow tests start real processes (router, sitl, five vehicle programs) on
loopback: one run of a shortened formation-keeping compared with the
lockstep run of the same file, one with a vehicle killed mid-run, one
stopped by SIGINT.  Each checks that no process of the launch outlives it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from importlib import resources

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from websockets.sync.client import connect

from fleetctl.launch import LaunchPlan, free_base_port, secure_zenoh, signing_keys, sitl_argv, to_toml, vehicle_table
from drivers.mavlink.config import read_signing_key
from fleetctl.launch_result import RunJudge
from test_recording import check_foxglove_channels
from zenoh_sessions import wait_until
from fleetctl.runner import run_once
from fleetctl.scenario import load_scenario
from fleetctl.settings import load_toml
from fleetctl.transport.zenoh_bus import config_from_file
from fleetctl.vehicle_config import load_vehicle_config

ROUTE_S = 12.0


def _short_formation_keeping(path, route_s: float = ROUTE_S, followers: int = 4):
    """formation-keeping with followers 1.5 m behind / 0.5 m beside their
    slots and a route of ``route_s`` seconds (straight, then a gentle turn);
    the first ``followers`` of its four followers."""
    with resources.as_file(resources.files("fleetctl.scenarios") / "formation-keeping.toml") as p:
        table = load_toml(p)
    table["sim"]["duration_s"] = route_s
    table["sim"]["control_period_s"] = 0.04  # 25 Hz: five processes at 50 Hz crowd two shared cores
    del table["fleet"]["follower_starts"]
    for key in ("slots_x", "slots_y"):
        table["fleet"][key] = table["fleet"][key][:followers]
    table["fleet"]["start_offset_m"] = [-1.5, 0.5]
    table["route"]["segments"] = [{"duration_s": 0.4 * route_s, "v_mps": 1.0},
                                  {"duration_s": 0.6 * route_s, "v_mps": 0.8, "w_radps": 0.04}]
    path.write_text(to_toml(table))
    return load_scenario(str(path))


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _pids(out) -> list[int]:
    manifest = json.loads((out / "launch.json").read_text())
    return [p["pid"] for p in manifest["processes"]]


def _route_time(out) -> float:
    """Route time of the first decision-maker's newest logged plan (-1 before the route starts)."""
    try:
        lines = (out / "run-0.jsonl").read_text().splitlines()
    except FileNotFoundError:
        return -1.0
    for line in reversed(lines):
        try:
            t = json.loads(line)["t"]
        except (ValueError, KeyError):
            continue
        return -1.0 if t is None else float(t)
    return -1.0


def _launch(*argv: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "fleetctl.cli", "launch", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


# --- fast: the generated configs and the judge


@pytest.mark.parametrize("mode", ["mavlink", "odrive-can", "mixed"])
def test_generated_vehicle_configs_load_through_the_real_loader(tmp_path, mode):
    sc = load_scenario("narrowing")
    plan = LaunchPlan("narrowing", mode, tmp_path, 7447, 20000, 43200, sc.vehicle_count, mode != "mavlink")
    kinds = []
    for i in range(sc.vehicle_count):
        path = tmp_path / f"vehicle-{i}.toml"
        path.write_text(to_toml(vehicle_table(plan, sc, i)))
        cfg = load_vehicle_config(path)
        assert cfg.vehicle_id == i and cfg.role == ("leader" if i == 0 else "follower")
        assert cfg.zenoh.config_file == str(tmp_path / "zenoh" / f"vehicle-{i}.json5") and cfg.rate_hz == pytest.approx(1 / sc.sim.control_period_s)
        kinds.append(cfg.driver_type)
        if cfg.driver_type == "mavlink":
            assert cfg.driver["url"] == f"udpout:127.0.0.1:{20000 + 10 * i}"
        else:
            assert (cfg.driver["left_node_id"], cfg.driver["right_node_id"]) == (2 * i, 2 * i + 1)
            assert cfg.driver["scanner"] == {"udp_port": 20000 + 10 * i + 5}  # narrowing has a [sensor]
            assert cfg.driver["start_pose"] == pytest.approx(list(sc.initial_poses()[i]))
    secure_zenoh(plan)  # the vehicles' Zenoh configs: this launch's credentials, refused by no check
    signing_keys(plan)
    for i, kind in enumerate(kinds):
        if kind == "mavlink":  # each MAVLink driver signs with its own key, the one sitl gives its autopilot
            assert read_signing_key(load_vehicle_config(tmp_path / f"vehicle-{i}.toml").driver["signing_key_file"]) != read_signing_key(plan.signing_dir / f"vehicle-{(i + 1) % sc.vehicle_count}.key")
    for i in range(sc.vehicle_count):
        assert config_from_file(load_vehicle_config(tmp_path / f"vehicle-{i}.toml").zenoh.config_file)
    assert plan.router_endpoint.startswith("tls/")
    expected = {"mavlink": ["mavlink"] * 5, "odrive-can": ["odrive-can"] * 5,
                "mixed": ["mavlink", "odrive-can", "mavlink", "odrive-can", "mavlink"]}[mode]
    assert kinds == expected
    argv = sitl_argv(plan)
    if mode == "mavlink":
        assert "--can-interface" not in argv
    else:
        assert argv[argv.index("--can-vehicles") + 1] == ",".join(str(i) for i, k in enumerate(kinds) if k == "odrive-can")


def test_the_launched_sitl_gives_its_odrive_axes_the_commissioned_watchdog(tmp_path):
    """A launch's emulated boards run the commissioned 0.25 s watchdog (a program that stalls past it
    finds its axes latched and its driver re-arms them); sitl's --can-watchdog sets another."""
    from fleetctl.cli import build_parser
    from fleetctl.commands.sitl import build
    from sim_backend.odrive_emulator import CanVehicleEmulator

    sc = load_scenario("narrowing")
    plan = LaunchPlan("narrowing", "odrive-can", tmp_path, 7447, free_base_port(sc.vehicle_count), 43200, sc.vehicle_count, True)
    signing_keys(plan)  # sitl_argv names the launch's per-vehicle signing keys
    argv = sitl_argv(plan)
    argv[argv.index("--can-interface") + 1] = "virtual"  # in-process here: no namespace needed
    for extra, want in (([], 0.25), (["--can-watchdog", "1.5"], 1.5)):
        runner = build(sc, build_parser().parse_args(argv + extra))
        try:
            emus = [hw for hws in runner.hardware for hw in hws if isinstance(hw, CanVehicleEmulator)]
            assert len(emus) == sc.vehicle_count
            assert {a.cfg.watchdog_timeout_s for e in emus for a in (e.left, e.right)} == {want}
        finally:
            runner.close()


def test_the_judge_samples_the_newest_plan_and_the_nearest_true_pose_and_counts_bad_lines(tmp_path):
    sc = _short_formation_keeping(tmp_path / "fk.toml")
    n = sc.vehicle_count
    truth, plans = tmp_path / "truth.jsonl", tmp_path / "plan.jsonl"
    lines = []
    for k in range(100):  # physics at 50 Hz from now = 100.0; vehicle 0 drives along x at 1 m/s
        t = 100.0 + 0.02 * k
        pose = np.array(sc.initial_poses())
        pose[:, 0] += t - 100.0
        lines.append(json.dumps({"t": t, "pose": pose.tolist(), "v": [1.0] * n, "w": [0.0] * n}))
    lines.insert(10, "{not json")
    lines.insert(20, json.dumps({"t": 1.0, "pose": [[0, 0, 0]]}))  # wrong shape
    truth.write_text("\n".join(lines) + "\n")
    slots = [[0.0, 0.0], *[[float(x), float(y)] for x, y in sc.fleet.slots()]]
    plan_lines = [{"now": 100.5, "t": None}]  # before the route: ignored
    for k in range(30):  # plans at 25 Hz, route started at now = 100.6
        plan_lines.append({"now": 100.6 + 0.04 * k + 0.003, "t": 0.04 * k + 0.003, "vehicle": 0, "epoch": 0, "leader_of": [-1] + [0] * (n - 1),
                           "slots": slots, "target_slots": slots, "in_transition": False, "formation": f"f{k}",
                           "changes": [{"t": 0.2, "kind": "scale", "formation": "f", "reason": "r", "factors": {}}] if k == 4 else [],
                           "telemetry": {"x": float(k)}})
    plans.write_text("\n".join(json.dumps(p) for p in plan_lines) + "\n" + '{"now": 200, "t"')  # half a line: waits
    judge = RunJudge(sc, truth, [plans])
    judge.update()
    assert judge.bad_lines == 2
    assert judge.route_start_now == pytest.approx(100.6)
    ticks = judge.ticks
    # grid ticks at route t = 0, 0.04, ... while the truth has passed them and the plans (to 101.763) by MERGE_LAG_S
    assert [round(tk.t, 3) for tk in ticks[:3]] == [0.0, 0.04, 0.08] and len(ticks) == 17
    # route t = 0.04 is now = 100.64: the newest plan then is the one made at 100.603 (k=0), not 100.643
    assert ticks[1].plan["formation"] == "f0" and ticks[2].plan["formation"] == "f1"
    assert judge.truth.t[ticks[1].truth] == pytest.approx(100.64)
    assert judge.truth.t[ticks[3].truth] == pytest.approx(100.72)  # 100.72 is a step; 100.71 would round either way
    res = judge.result(stale_commands=3)
    assert res.pose.shape == (17, n, 3) and res.stale_commands == 3
    assert [c.kind for c in res.changes] == ["scale"]
    assert res.telemetry["x"][1] == 0.0


@pytest.mark.parametrize("spec", ["kill:7@3", "freeze:1@3", "boom@3"])
def test_a_bad_launch_fault_exits_2_naming_the_flag_before_anything_starts(tmp_path, spec):
    out = tmp_path / "o"
    proc = subprocess.run([sys.executable, "-m", "fleetctl.cli", "launch", "formation-keeping", "--out", str(out), "--fault", spec],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--fault" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def _plan(now, vehicle, epoch, formation, n, changes=()):
    leader_of = [vehicle if i != vehicle else -1 for i in range(n)]
    slots = [[0.0, 0.0]] * n
    return {"now": now, "t": now - 100.0, "vehicle": vehicle, "epoch": epoch, "leader_of": leader_of, "slots": slots,
            "target_slots": slots, "in_transition": False, "formation": formation, "telemetry": {},
            "changes": [{"t": now - 100.0, "kind": kind, "formation": formation, "reason": "r", "factors": {}} for kind in changes]}


def test_the_judge_follows_the_highest_epoch_across_run_logs_and_ignores_a_deposed_leader(tmp_path):
    """A failover as the run logs of a launch show it: vehicle 0 decides (epoch 0) and is frozen at
    route t = 1.0; vehicle 1 takes over at 1.6 (epoch 1); vehicle 0 wakes at 2.0 and decides on at
    epoch 0 for a while.  The fleet follows vehicle 1 from 1.6 on, so must the judge."""
    sc = _short_formation_keeping(tmp_path / "fk.toml")
    n = sc.vehicle_count
    pose = np.array(sc.initial_poses()).tolist()
    (tmp_path / "truth.jsonl").write_text("".join(json.dumps({"t": 100.0 + 0.02 * k, "pose": pose, "v": [0.0] * n, "w": [0.0] * n}) + "\n"
                                                  for k in range(250)))
    log0 = [_plan(100.0 + 0.04 * k, 0, 0, "a", n) for k in range(25)]
    log0 += [_plan(102.0 + 0.04 * k, 0, 0, "deposed", n, changes=("reshape",) if k == 2 else ()) for k in range(6)]
    log0 += [_plan(102.25, 0, 1, "deposed", n, changes=("split",))]  # it heard epoch 1 while deciding: not its epoch
    log1 = [{"now": 101.6, "event": {"kind": "leader-lost", "vehicle": 0, "detail": "vehicle 0 silent for 0.60 s"}},
            {"now": 101.6, "event": {"kind": "leader-elected", "vehicle": 1, "detail": "epoch 1"}},
            {"now": 101.6, "event": {"kind": "bogus", "vehicle": 99, "detail": "not a vehicle"}}]
    log1 += [_plan(101.6 + 0.04 * k, 1, 1, "b", n, changes=("restore",) if k == 3 else ()) for k in range(60)]
    logs = [tmp_path / "run-0.jsonl", tmp_path / "run-1.jsonl", tmp_path / "run-2.jsonl"]
    for path, lines in zip(logs, (log0, log1, [])):
        path.write_text("".join(json.dumps(x) + "\n" for x in lines))
    judge = RunJudge(sc, tmp_path / "truth.jsonl", logs)
    judge.mark_lost(0, 1.0)
    judge.update()
    with open(logs[2], "a") as f:  # a line from before the judged ticks, read after them
        f.write(json.dumps(_plan(100.5, 2, 0, "late", n)) + "\n")
    judge.update()
    assert judge.late_lines == 1 and judge.bad_lines == 1  # the event of vehicle 99
    assert judge.decision_maker == 1
    by_t = {round(tk.t, 2): tk.plan["formation"] for tk in judge.ticks}
    assert by_t[0.52] == "a" and by_t[1.32] == "a"  # silence between the loss and the election: the last word holds
    assert by_t[1.6] == "b" and by_t[2.12] == "b" and by_t[2.8] == "b"  # the deposed leader's plans are not obeyed
    res = judge.result(extra_events=[{"t": 1.0, "kind": "fault", "vehicle": 0, "detail": "freeze:leader@1+1"}])
    assert [c.kind for c in res.changes] == ["restore"]
    assert [(e["kind"], e["vehicle"], e["t"]) for e in res.events] == [("fault", 0, 1.0), ("leader-lost", 0, 1.6), ("leader-elected", 1, 1.6)]
    assert not res.lost[res.t < 1.0 - 1e-9].any() and res.lost[res.t >= 1.0 - 1e-9, 0].all() and not res.lost[:, 1:].any()


# --- slow: real processes


@pytest.mark.slow
def test_launch_runs_the_lockstep_mission_and_leaves_no_process(tmp_path):
    path = tmp_path / "fk-short.toml"
    sc = _short_formation_keeping(path)
    lockstep = run_once(sc, sc.seed, None, plots=False)
    out = tmp_path / "launch"
    proc = _launch(str(path), "--out", str(out), "--driver", "mavlink", "--live", "--live-port", "0")
    live_port = int(proc.stdout.readline().rsplit(":", 1)[1])  # "fleetctl launch: Foxglove WebSocket on ws://127.0.0.1:PORT"
    wait_until(lambda: _route_time(out) >= 0.0 or proc.poll() is not None, "the route to start", 60.0, poll_s=0.1)
    live_topics = _live_topics(live_port, ("/tf", "/world", "/vehicle/0/pose"))
    status = subprocess.Popen([sys.executable, "-m", "fleetctl.cli", "status", "--once", "--json", "--fleet", "launch", "--wait", "4",
                               "--zenoh-config", str(out / "zenoh" / "vehicle-1.json5")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    refused = _outsider_is_refused(json.loads((out / "launch.json").read_text())["router"]["endpoints"][0])
    status.stdout_text, status.stderr_text = status.communicate(timeout=60)
    stdout, stderr = proc.communicate(timeout=90)
    assert refused
    assert {"/tf", "/world", "/vehicle/0/pose"} <= live_topics  # the fleet on the Foxglove WebSocket while it drove
    assert status.returncode == 0, status.stderr_text
    roles = {v["id"]: v["role"] for v in json.loads(status.stdout_text)["vehicles"]}
    assert roles == {0: "decision-maker", **{i: "follower" for i in range(1, sc.vehicle_count)}}, roles
    assert proc.returncode == 0, stderr[-3000:]
    assert not any(_alive(pid) for pid in _pids(out))
    manifest = json.loads((out / "launch.json").read_text())
    assert [p["name"] for p in manifest["processes"]] == ["router", "sitl", "vehicle-1", "vehicle-2", "vehicle-3", "vehicle-4", "vehicle-0"]
    assert manifest["end"]["reason"] == "mission_complete" and manifest["end"]["sigkilled"] == []
    assert all(code == 0 for code in manifest["end"]["exit_codes"].values()), manifest["end"]
    real = json.loads((out / "metrics.json").read_text())
    print(f"\nlockstep: rms {lockstep['formation_rms_error_m']} max {lockstep['formation_max_error_m']} settle {lockstep['settling_time_s']}"
          f"\nlaunch:   rms {real['formation_rms_error_m']} max {real['formation_max_error_m']} settle {real['settling_time_s']}")
    assert real["passed"] and real["mission_completed"] and real["collisions"] == 0
    assert [c["kind"] for c in real["formation_changes"]] == [c["kind"] for c in lockstep["formation_changes"]]
    # real time (10 Hz MAVLink telemetry, unsynchronised loops) against lockstep: within a few centimetres
    assert abs(real["formation_rms_error_m"] - lockstep["formation_rms_error_m"]) <= 0.05
    assert real["formation_max_error_m"] <= lockstep["formation_max_error_m"] + 0.2
    assert real["settling_time_s"] is not None and real["settling_time_s"] <= lockstep["settling_time_s"] + 3.0
    assert abs(real["time_to_complete_s"] - lockstep["time_to_complete_s"]) <= 1.0
    # every vehicle process left its recording, every channel with a schema
    for i in range(sc.vehicle_count):
        with open(out / f"vehicle-{i}.mcap", "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary.channels and all(c.schema_id in summary.schemas for c in summary.channels.values())
    assert check_foxglove_channels(out / "vehicle-0.mcap") >= {"foxglove.FrameTransform", "foxglove.PoseInFrame", "foxglove.SceneUpdate"}


def _live_topics(port: int, wanted: tuple[str, ...]) -> set[str]:
    """Topics the launch's Foxglove WebSocket server advertises (until ``wanted`` are, or 20 s)."""
    topics: set[str] = set()
    with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=10, close_timeout=1) as ws:
        end = time.monotonic() + 20.0
        while not set(wanted) <= topics and time.monotonic() < end:
            msg = ws.recv(timeout=20)
            if isinstance(msg, str) and json.loads(msg).get("op") == "advertise":
                topics |= {c["topic"] for c in json.loads(msg)["channels"]}
    return topics


def _outsider_is_refused(endpoint: str) -> bool:
    """An unauthenticated session on the router endpoint of launch.json, by TLS
    without this launch's certificates and by plain TCP: neither opens."""
    for ep in (endpoint, endpoint.replace("tls/", "tcp/")):
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"client"')
        cfg.insert_json5("connect/endpoints", json.dumps([ep]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("connect/timeout_ms", "2000")
        try:
            session = zenoh.open(cfg)
        except zenoh.ZError:
            continue
        session.close()
        return False
    return True


@pytest.mark.slow
@pytest.mark.parametrize("how", ["crash", "sigint"])
def test_a_crashed_vehicle_or_ctrl_c_stops_every_process(tmp_path, how):
    path = tmp_path / "fk-long.toml"
    _short_formation_keeping(path, route_s=60.0, followers=1)  # 4 processes: a quicker start
    out = tmp_path / "launch"
    proc = _launch(str(path), "--out", str(out))
    try:
        wait_until(lambda: _route_time(out) >= 1.0, "the route to run a second", 40.0, poll_s=0.1)
        pids = _pids(out)
        if how == "crash":
            victim = json.loads((out / "launch.json").read_text())["processes"][2]
            assert victim["name"] == "vehicle-1"
            os.kill(victim["pid"], signal.SIGKILL)
        else:
            proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    if how == "crash":
        assert proc.returncode == 1
        assert "vehicle-1" in stderr and "exited with code -9" in stderr, stderr[-2000:]
        assert json.loads((out / "launch.json").read_text())["end"]["reason"] == "error"
    else:
        assert proc.returncode == 130, stderr[-2000:]
        m = json.loads((out / "metrics.json").read_text())
        assert not m["mission_completed"] and not m["passed"]  # the part that ran, reported as unfinished
    wait_until(lambda: not any(_alive(pid) for pid in pids), "every launched process to be gone", 5.0, poll_s=0.1)


@pytest.mark.slow
def test_launch_faults_freeze_drop_link_and_kill_each_leader_in_turn(tmp_path):
    """Issue 8's faults on real processes, one after the other: the decision-maker
    SIGSTOPped for 2 s, then its successor's Zenoh link cut for 2 s (its process
    running on), then the next one SIGKILLed.  Each time every follower stops within
    300 ms, a survivor leads within 1 s, the deposed ones step down, and the fleet
    ends the mission in formation."""
    path = tmp_path / "fk30.toml"
    sc = _short_formation_keeping(path, route_s=30.0)
    out = tmp_path / "launch"
    faults = {"freeze:0@6+2": 6.0, "drop-link-leader@12+2": 12.0, "kill-leader@20": 20.0}
    proc = _launch(str(path), "--out", str(out), *(a for f in faults for a in ("--fault", f)))
    try:
        stdout, stderr = proc.communicate(timeout=150)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["passed"] and m["mission_completed"] and m["collisions"] == 0 and m["final_max_slot_error_m"] <= 0.5
    events = m["events"]
    hits = [e for e in events if e["kind"] == "fault"]
    assert [round(e["t"]) for e in hits] == [6, 12, 20] and [e["vehicle"] for e in hits[:1]] == [0]
    elected = [e for e in events if e["kind"] == "leader-elected"]
    assert [e["detail"].split(",")[0] for e in elected] == ["epoch 1", "epoch 2", "epoch 3"]
    for hit, new in zip(hits, elected):
        leader = hit["vehicle"]  # the decision-maker at the fault, as the launcher resolved "-leader"
        assert hit["t"] < new["t"] <= hit["t"] + 1.0 and new["vehicle"] != leader
        # the watchdog fires on a leader state 0.3 s old, and the last one was made before the fault: the stop
        # comes by hit + 0.3 s, give or take the follower's tick (one control period) on a loaded machine
        stops = {e["vehicle"]: e["t"] for e in events if e["kind"] == "watchdog-stop" and hit["t"] <= e["t"] <= hit["t"] + 0.3 + sc.sim.control_period_s}
        followers = set(range(sc.vehicle_count)) - {leader} - {h["vehicle"] for h in hits if h["detail"].startswith("kill")}
        assert followers <= set(stops), (hit, stops)
    assert [e["vehicle"] for e in events if e["kind"] == "stepped-down"] == [hits[0]["vehicle"], hits[1]["vehicle"]]
    manifest = json.loads((out / "launch.json").read_text())
    killed = hits[2]["vehicle"]
    assert manifest["end"]["exit_codes"] == {**{p["name"]: 0 for p in manifest["processes"]}, f"vehicle-{killed}": -9}
    assert not any(_alive(pid) for pid in _pids(out))
    # from its resume on, every follower of the lost leader is within 1 m of its new slot (the judge's record,
    # re-read from the logs); the deposed leader itself joins its new slot later, at a bounded catch-up speed
    judge = RunJudge(sc, out / "truth.jsonl", [out / name for name in manifest["run_logs"].values()])
    judge.mark_lost(killed, hits[2]["t"])
    judge.update()
    res = judge.result()
    err = np.hypot(res.target_slots[..., 0] - res.lx, res.target_slots[..., 1] - res.ly)
    err[res.lost | (res.leader_of < 0)] = np.nan
    for hit, new in zip(hits, elected):
        for f in set(range(sc.vehicle_count)) - {hit["vehicle"], new["vehicle"], killed}:
            resumed = next(e["t"] for e in events if e["kind"] == "watchdog-resume" and e["vehicle"] == f and e["t"] >= new["t"])
            window = (res.t >= resumed) & (res.t < new["t"] + 5.0)
            assert np.nanmax(err[window, f]) <= 1.0, (hit, f, resumed, [e for e in events if hit["t"] <= e["t"] <= hit["t"] + 2])


def test_a_leader_whose_speed_is_unknown_at_first_ramps_from_rest():
    """Real time: the decision-maker's first ticks can come before its own pose
    (speeds NaN). The command smoother must not keep that NaN (the leader sat
    at its start with w = NaN commands in the first narrowing launch)."""
    from fleetctl.core.steering import CommandSmoother, SteeringSettings

    sm = CommandSmoother(SteeringSettings())
    v, w = sm(2.0, 0.1, 0.0, float("nan"), float("nan"))
    assert (v, w) == (0.0, 0.0)
    for _ in range(20):
        v, w = sm(2.0, 0.1, 0.05, v, w)
    assert 0.0 < v <= 2.0 and 0.0 < w <= 0.1 and np.isfinite([v, w]).all()
