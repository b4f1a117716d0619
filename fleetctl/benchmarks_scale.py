"""``scale_50`` (``fleetctl bench --scale``): 1 leader + 49 follower processes
through one Zenoh router at 20 Hz for 30 s.

Every process is a real :class:`~fleetctl.node.vehicle.VehicleNode` in its
own Python interpreter on a standalone ``sim`` driver, a Zenoh client of one
router (``fleetctl router``): the leader runs the scripted brain of
formation-keeping widened to 50 vehicles and publishes its state and the 49
formation commands, each follower runs the control law against the leader's
state.  Once every follower has heard the leader, the bench sends SIGUSR1
(start measuring) and after the window SIGTERM; each follower then prints
its *command ages* (at a tick that commanded its driver: now minus the
stamp of the leader state the control law used; a tick that had to stop for
a stale state counts with the age of the state it did have).  Followers run
as ``fleetctl vehicle`` runs them: each new leader state wakes the loop.  ``cpu_cores``
is the CPU time of all 51 processes (router included) over the window,
divided by its length, read from /proc.

Reported: {processes, worst_cmd_age_ms, cpu_cores}, the ages' p50/p99 and
how many were over 50 ms, the window, the followers that reported, and
their stale stops.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from importlib import resources
from pathlib import Path

VEHICLES = 50
RATE_HZ = 20.0
WINDOW_S = 30.0
READY_WAIT_S = 180.0  # 51 interpreters importing numpy and zenoh on a small machine


def _mission(path: Path) -> None:
    from fleetctl.launch import to_toml
    from fleetctl.settings import load_toml

    with resources.as_file(resources.files("fleetctl.scenarios") / "formation-keeping.toml") as p:
        table = load_toml(p)
    fleet = table["fleet"]
    for key in ("slots_x", "slots_y", "follower_starts"):
        fleet.pop(key, None)
    fleet["vehicles"] = VEHICLES
    table["sim"]["control_period_s"] = 1.0 / RATE_HZ
    table["sim"]["physics_dt_s"] = 0.01
    table["sim"]["duration_s"] = 600.0
    path.write_text(to_toml(table))


def _cpu_s(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def bench_scale(args) -> dict:
    if not getattr(args, "scale", False):
        return {}
    from fleetctl.launch import free_tcp_port

    window = 10.0 if getattr(args, "quick", False) else WINDOW_S
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    with tempfile.TemporaryDirectory(prefix="fleetctl-scale-") as tmp:
        mission = Path(tmp) / "scale.toml"
        _mission(mission)
        procs: list[subprocess.Popen] = []
        try:
            procs.append(subprocess.Popen([sys.executable, "-m", "fleetctl.cli", "router", "--listen", ep],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
            time.sleep(1.0)
            for i in [*range(1, VEHICLES), 0]:
                procs.append(subprocess.Popen([sys.executable, "-m", "fleetctl.benchmarks_scale", str(mission), str(i), ep],
                                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                              start_new_session=True))
            followers = procs[1:VEHICLES]
            ready = _wait_ready(followers, READY_WAIT_S)
            cpu0, t0 = sum(_cpu_s(p.pid) for p in procs), time.monotonic()
            for p in followers:
                p.send_signal(signal.SIGUSR1)
            time.sleep(window)
            cpu1, t1 = sum(_cpu_s(p.pid) for p in procs), time.monotonic()
            alive = sum(p.poll() is None for p in procs)  # a process that died took its CPU time out of the sum
        finally:
            for p in reversed(procs):
                if p.poll() is None:
                    os.killpg(p.pid, signal.SIGTERM)
            reports = []
            for p in procs:
                try:
                    out, _ = p.communicate(timeout=10)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    out, _ = p.communicate()
                for line in (out or "").splitlines():
                    if line.startswith("{"):
                        reports.append(json.loads(line))
    ages = sorted(a for r in reports for a in r.get("cmd_ages_ms", ()))
    return {"scale_50": {
        "processes": len(procs), "processes_alive_at_end": alive, "worst_cmd_age_ms": round(ages[-1], 1) if ages else None,
        "cmd_age_ms": {"p50": _quantile(ages, 0.5), "p99": _quantile(ages, 0.99), "over_50": sum(a > 50.0 for a in ages),
                       "ticks": len(ages)},
        "cpu_cores": round((cpu1 - cpu0) / (t1 - t0), 2), "window_s": round(t1 - t0, 1),
        "followers_ready": ready, "followers_reported": sum("cmd_ages_ms" in r for r in reports),
        "stale_stops_in_window": sum(r.get("stale_stops", 0) for r in reports),
    }}


def _quantile(ordered: list[float], q: float) -> float | None:
    return round(ordered[min(len(ordered) - 1, int(q * len(ordered)))], 1) if ordered else None


def _wait_ready(followers: list[subprocess.Popen], timeout_s: float) -> int:
    """Wait until every follower printed "ready" (it heard the leader); returns how many did."""
    ready = [0]
    lock = threading.Lock()

    def watch(p: subprocess.Popen) -> None:
        line = p.stdout.readline()
        if line.strip() == "ready":
            with lock:
                ready[0] += 1

    threads = [threading.Thread(target=watch, args=(p,), daemon=True) for p in followers]
    for t in threads:
        t.start()
    end = time.monotonic() + timeout_s
    for t in threads:
        t.join(max(0.0, end - time.monotonic()))
    return ready[0]


def vehicle_main(mission: str, vehicle: int, endpoint: str) -> int:
    """One vehicle of the bench (``python -m fleetctl.benchmarks_scale MISSION ID ENDPOINT``)."""
    from fleetctl import registry
    from fleetctl.brains import build_brain
    from fleetctl.core.follower import FollowerController
    from fleetctl.node.loop import RateLoop
    from fleetctl.node.vehicle import VehicleNode
    from fleetctl.scenario import load_scenario
    from fleetctl.transport.keys import FleetKeys
    from fleetctl.transport.zenoh_bus import ZenohBus

    sc = load_scenario(mission)
    limits = sc.vehicle.limits
    driver = registry.build("sim", {"start_pose": [float(c) for c in sc.initial_poses()[vehicle]], "physics_dt_s": 0.05})
    bus = ZenohBus.open("client", connect=[endpoint])
    controller = FollowerController(sc.controller, limits, leader_timeout_s=0.3)
    node = VehicleNode(vehicle, sc.vehicle_count, driver, driver, bus, FleetKeys("scale"), controller, limits,
                       brain=build_brain(sc) if vehicle == 0 else None).start()
    measuring, stop = threading.Event(), threading.Event()
    signal.signal(signal.SIGUSR1, lambda *_: measuring.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    ages_ms: list[float] = []
    stale = [0]
    said_ready = [False]

    def tick() -> None:
        now = time.monotonic()
        before = node.counters["stops_stale"]
        node.publish_state(now)
        node.act(now)
        lead = controller.leader
        if vehicle == 0 or lead is None:
            return
        if not said_ready[0]:
            said_ready[0] = True
            print("ready", flush=True)
        if measuring.is_set():
            ages_ms.append((now - lead.stamp_s) * 1000.0)
            stale[0] += node.counters["stops_stale"] - before

    loop = RateLoop(tick, RATE_HZ, on_error=node.stop_motion, on_exit=node.stop_motion, name=f"scale-{vehicle}")
    node.on_new_leader_state = loop.wake  # as `fleetctl vehicle` runs a follower
    loop.start()
    try:
        while not stop.wait(0.5):
            pass
    finally:
        loop.stop()
        node.close()
        driver.close()
        bus.close()
    if vehicle != 0:
        print(json.dumps({"vehicle": vehicle, "cmd_ages_ms": [round(a, 2) for a in ages_ms], "stale_stops": stale[0]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(vehicle_main(sys.argv[1], int(sys.argv[2]), sys.argv[3]))
