"""``fleetctl launch``: one scenario as separate processes on this machine.

A Zenoh router (``fleetctl router``), the emulated vehicles (``fleetctl sitl``)
and one ``fleetctl vehicle`` per vehicle, each with a VEHICLE.toml generated
into the output directory: the same programs and configs a field deployment
runs, on loopback.  The launcher writes ``launch.json`` (endpoints, every
process with its pid) as it starts them, judges the run on the simulator's
true poses and the vehicles' run logs (:mod:`fleetctl.launch_result`),
injects the ``--fault``s by route time (:mod:`fleetctl.launch_faults`; a
vehicle whose link a fault may cut reaches the router through a
:class:`~fleetctl.link_relay.LinkRelay`), stops when the mission is complete
or at ``sim.duration_s``, tears everything down and writes metrics.json.

Teardown: every child runs in its own session (process group) and gets
SIGTERM, then SIGKILL after a grace period; each also has the kernel's
parent-death signal set, so a launcher killed with SIGKILL takes them along.
A child that exits by itself before the end fails the launch.

CAN across processes: python-can's ``virtual`` bus is in-process only and
there is no SocketCAN here, so CAN vehicles use ``udp_multicast``, which
must not leave the machine: with a CAN driver the launcher first moves
itself into a new network namespace (``unshare(CLONE_NEWNET)``, needs
CAP_SYS_ADMIN) with only ``lo`` up and a multicast route on it.  Its
endpoints are then reachable only from inside that namespace.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from fleetctl.conventions import can_node_ids, last_port, mavlink_port, scan_port
from fleetctl.faults import Fault
from fleetctl.launch_faults import ProcessFaults, relayed_vehicles
from fleetctl.launch_result import RunJudge
from fleetctl.link_relay import LinkRelay
from fleetctl.metrics import compute_metrics
from fleetctl.recording.fleet_live import FleetLive
from fleetctl.transport.security import FleetConfigs, generate

DRIVER_MODES = ("mavlink", "odrive-can", "mixed")
FLEET = "launch"
CAN_GROUP = "239.74.163.7"
ROUTER_WAIT_S = 10.0
SITL_WAIT_S = 15.0
ROUTE_START_WAIT_S = 30.0  # from the last vehicle started to the decision-maker's first route tick
GRACE_S = 5.0  # SIGTERM -> SIGKILL
POLL_S = 0.2
FAULT_POLL_S = 0.02  # how close to its time a fault is injected
CLONE_NEWNET = 0x40000000
PR_SET_PDEATHSIG = 1


class LaunchError(RuntimeError):
    """The launch could not run to its end (a process died, nothing started)."""


@dataclass(frozen=True)
class LaunchPlan:
    """Where everything of one launch is: the single source of every generated config."""

    scenario: str  # what the vehicles' ``mission`` names: a built-in name or an absolute path
    driver: str
    out: Path
    router_port: int
    base_port: int
    can_port: int
    vehicles: int
    namespace: bool
    faults: tuple[Fault, ...] = ()

    @property
    def router_endpoint(self) -> str:
        return tls_endpoint(self.router_port)  # mutual TLS + usrpwd + deny-by-default ACL (docs/security.md)

    def run_log(self, i: int) -> Path:
        return self.out / f"run-{i}.jsonl"

    @property
    def zenoh_dir(self) -> Path:
        return self.out / "zenoh"

    @property
    def signing_dir(self) -> Path:
        return self.out / "mavlink"

    def driver_of(self, i: int) -> str:
        """mixed: even vehicles (the decision-maker among them) on MAVLink, odd ones on CAN."""
        if self.driver == "mixed":
            return "odrive-can" if i % 2 else "mavlink"
        return self.driver

    @property
    def can_vehicles(self) -> list[int]:
        return [i for i in range(self.vehicles) if self.driver_of(i) == "odrive-can"]


def tls_endpoint(port: int) -> str:
    """A launch's Zenoh endpoint on this machine: the router's, or a relay in front of it."""
    return f"tls/127.0.0.1:{port}"


def zenoh_table(plan: LaunchPlan, process: str) -> dict:
    """The Zenoh settings of one process (``router`` or ``vehicle-I``): the
    config :func:`secure_zenoh` generated for it."""
    return {"config_file": str(plan.zenoh_dir / f"{process}.json5")}


def secure_zenoh(plan: LaunchPlan, links: dict[int, int] | None = None) -> FleetConfigs:
    """Fresh per-launch credentials, certificates and configs (mode 0600) in
    ``DIR/zenoh``: only this launch's vehicles may read or write the fleet's
    keys; every vehicle may lead (a successor takes over when the leader dies).
    ``links``: vehicle -> port of the relay it reaches the router through."""
    endpoints = {i: tls_endpoint(port) for i, port in (links or {}).items()}
    made = generate(plan.zenoh_dir, FLEET, range(plan.vehicles), plan.router_endpoint, leaders=range(plan.vehicles),
                    vehicle_endpoints=endpoints)
    assert made.router == plan.zenoh_dir / "router.json5" and all(made.vehicles[i] == plan.zenoh_dir / f"vehicle-{i}.json5" for i in made.vehicles)
    return made


def router_argv(plan: LaunchPlan) -> list[str]:
    return ["router", "--zenoh-config", zenoh_table(plan, "router")["config_file"]]


def vehicle_table(plan: LaunchPlan, scenario, i: int) -> dict:
    """VEHICLE.toml of vehicle ``i`` as a table."""
    kind = plan.driver_of(i)
    if kind == "mavlink":
        driver = {"type": "mavlink", "url": f"udpout:127.0.0.1:{mavlink_port(plan.base_port, i)}",
                  "target_system": min(i + 1, 255), "heartbeat_period_s": 0.2, "ack_timeout_s": 0.3,
                  "signing_key_file": str(plan.signing_dir / f"vehicle-{i}.key")}
    else:
        left, right = can_node_ids(i)
        driver = {"type": "odrive-can", "left_node_id": left, "right_node_id": right,
                  "start_pose": [float(c) for c in scenario.initial_poses()[i]],
                  "bus": {"interface": "udp_multicast", "channel": CAN_GROUP, "port": plan.can_port + i}}
        if scenario.sensor is not None:
            driver["scanner"] = {"udp_port": scan_port(plan.base_port, i)}
    return {
        "vehicle_id": i, "fleet": FLEET, "mission": plan.scenario, "role": "leader" if i == 0 else "follower",
        "decision_maker": 0, "rate_hz": 1.0 / scenario.sim.control_period_s, "clock": "monotonic",
        "zenoh": zenoh_table(plan, f"vehicle-{i}"), "driver": driver,
    }


def signing_keys(plan: LaunchPlan) -> None:
    """A fresh MAVLink 2 signing key per vehicle (64 hex digits, mode 0600), shared by
    its driver and its emulated autopilot: an unsigned or wrongly signed frame moves nothing."""
    plan.signing_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    for i in range(plan.vehicles):
        path = plan.signing_dir / f"vehicle-{i}.key"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
        try:
            os.write(fd, os.urandom(32).hex().encode())
        finally:
            os.close(fd)


def sitl_argv(plan: LaunchPlan) -> list[str]:
    argv = ["sitl", plan.scenario, "--base-port", str(plan.base_port), "--truth-log", str(plan.out / "truth.jsonl"),
            "--status-period", "10", "--signing-keys", str(plan.signing_dir)]
    if plan.can_vehicles:
        argv += ["--can-interface", "udp_multicast", "--can-channel", CAN_GROUP, "--can-port", str(plan.can_port),
                 "--can-vehicles", ",".join(map(str, plan.can_vehicles))]  # the commissioned boards' 0.25 s watchdog
    return argv


# --- TOML for the generated configs (str, bool, int, float, lists and sub-tables only)

def to_toml(table: dict, prefix: str = "") -> str:
    plain = [(k, v) for k, v in table.items() if not isinstance(v, dict)]
    subs = [(k, v) for k, v in table.items() if isinstance(v, dict)]
    lines = [f"{k} = {_toml_value(v)}" for k, v in plain]
    for k, v in subs:
        name = f"{prefix}{k}"
        lines += ["", f"[{name}]", to_toml(v, name + ".")]
    return "\n".join(lines).strip("\n") + "\n"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):  # inside a list: an inline table
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML for {type(v).__name__}")


# --- ports and the namespace

def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_base_port(vehicles: int, first: int = 20000) -> int:
    """A base port whose every vehicle port (autopilot, scan stream) is free on UDP now."""
    for base in range(first, 60000 - last_port(0, vehicles), 1000):
        socks = []
        try:
            for i in range(vehicles):
                for port in (mavlink_port(base, i), scan_port(base, i)):
                    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    socks.append(s)
                    s.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise LaunchError(f"no free UDP port range for {vehicles} vehicles")


def enter_network_namespace() -> None:
    """Move this process into a new network namespace with only ``lo`` up and
    multicast routed on it (children inherit it)."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise LaunchError(f"a CAN launch runs in its own network namespace, and unshare(CLONE_NEWNET) failed: {os.strerror(err)}"
                          " (needs CAP_SYS_ADMIN; use --driver mavlink)")
    for cmd in (["ip", "link", "set", "lo", "up"], ["ip", "route", "add", "224.0.0.0/4", "dev", "lo"]):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise LaunchError(f"{' '.join(cmd)} failed in the launch namespace: {proc.stderr.strip()}")


# --- processes

def _die_with_parent() -> None:  # runs in the child between fork and exec
    ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class Child:
    name: str
    role: str
    argv: list[str]
    out: Path
    config: Path | None = None
    proc: subprocess.Popen | None = None
    stopping: bool = False

    def start(self) -> None:
        logs = self.out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        with open(logs / f"{self.name}.out", "wb") as so, open(logs / f"{self.name}.err", "wb") as se:
            self.proc = subprocess.Popen([sys.executable, "-m", "fleetctl.cli", *self.argv], stdout=so, stderr=se,
                                         stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=_die_with_parent)

    def describe(self) -> dict:
        d = {"name": self.name, "role": self.role, "pid": self.proc.pid if self.proc else None,
             "argv": ["fleetctl", *self.argv], "stdout": f"logs/{self.name}.out", "stderr": f"logs/{self.name}.err"}
        if self.config is not None:
            d["config"] = self.config.name
        return d

    def died(self) -> int | None:
        """Its exit code if it ended without being asked to."""
        if self.proc is None or self.stopping:
            return None
        return self.proc.poll()

    def signal(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)  # its own session: the group is its pid
            except ProcessLookupError:
                pass

    def last_json(self) -> dict | None:
        """The last JSON object line of its stdout (a vehicle's final counters)."""
        try:
            lines = (self.out / "logs" / f"{self.name}.out").read_text(errors="replace").splitlines()
        except OSError:
            return None
        for line in reversed(lines):
            try:
                obj = json.loads(line)
            except ValueError:
                continue
            if isinstance(obj, dict):
                return obj
        return None


@dataclass
class Launch:
    plan: LaunchPlan
    scenario: object
    children: list[Child] = field(default_factory=list)
    relays: dict[int, LinkRelay] = field(default_factory=dict)  # vehicle -> the cuttable link to its router
    started_s: float = field(default_factory=time.monotonic)

    def vehicle_children(self) -> dict[int, Child]:
        return {int(c.name.rsplit("-", 1)[1]): c for c in self.children if c.role in ("leader", "follower")}

    def write_manifest(self) -> None:
        p = self.plan
        manifest = {
            "scenario": p.scenario, "driver": p.driver, "fleet": FLEET, "launcher_pid": os.getpid(),
            "network_namespace": p.namespace,
            "router": {"endpoints": [p.router_endpoint]},
            "sitl": {"base_port": p.base_port, "mavlink": {str(i): f"udp:127.0.0.1:{mavlink_port(p.base_port, i)}"
                                                             for i in range(p.vehicles) if p.driver_of(i) == "mavlink"},
                     **({"can": {"interface": "udp_multicast", "channel": CAN_GROUP,
                                 "ports": {str(i): p.can_port + i for i in p.can_vehicles}}} if p.can_vehicles else {})},
            "truth_log": "truth.jsonl", "run_logs": {str(i): p.run_log(i).name for i in range(p.vehicles)},
            "faults": [f.label for f in p.faults],
            "link_relays": {str(i): tls_endpoint(r.port) for i, r in self.relays.items()},
            "processes": [c.describe() for c in self.children],
        }
        tmp = p.out / "launch.json.tmp"
        tmp.write_text(json.dumps(manifest, indent=2) + "\n")
        tmp.replace(p.out / "launch.json")  # readers never see half a file

    def spawn(self, child: Child) -> Child:
        child.start()
        self.children.append(child)
        self.write_manifest()
        return child

    def start(self, stop_requested) -> None:
        p, sc = self.plan, self.scenario
        self.relays = {i: LinkRelay(p.router_port).start() for i in relayed_vehicles(p.faults, p.vehicles)}
        secure_zenoh(p, {i: r.port for i, r in self.relays.items()})
        signing_keys(p)
        self.spawn(Child("router", "router", router_argv(p), p.out))
        self._wait(lambda: _port_open(p.router_port), ROUTER_WAIT_S, "the router to listen", stop_requested)
        self.spawn(Child("sitl", "sitl", sitl_argv(p), p.out))
        self._wait(lambda: (p.out / "truth.jsonl").exists() and (p.out / "truth.jsonl").stat().st_size > 0,
                   SITL_WAIT_S, "fleetctl sitl to run", stop_requested)
        for i in [*range(1, p.vehicles), 0]:  # followers first: their stop commands feed the ODrive watchdogs
            cfg = p.out / f"vehicle-{i}.toml"
            cfg.write_text(to_toml(vehicle_table(p, sc, i)))
            argv = ["vehicle", "--config", str(cfg), "--record", str(p.out / f"vehicle-{i}.mcap"),  # every bus message, per vehicle
                    "--run-log", str(p.run_log(i))]  # every vehicle: any of them may come to decide
            self.spawn(Child(f"vehicle-{i}", "leader" if i == 0 else "follower", argv, p.out, config=cfg))

    def _wait(self, ready, timeout_s: float, what: str, stop_requested) -> None:
        end = time.monotonic() + timeout_s
        while not ready():
            self.check_children()
            if stop_requested():
                return
            if time.monotonic() > end:
                raise LaunchError(f"timed out after {timeout_s:g} s waiting for {what}")
            time.sleep(0.05)

    def check_children(self) -> None:
        for c in self.children:
            code = c.died()
            if code is not None:
                raise LaunchError(f"{c.name} (pid {c.proc.pid}) exited with code {code} before the end of the run; "
                                  f"see {self.plan.out / 'logs' / (c.name + '.err')}")

    def stop(self) -> list[str]:
        """SIGTERM to the vehicles, then sitl, then the router (each after the
        previous are gone or the grace is up), SIGKILL to what is left; returns
        the names of the children that needed SIGKILL."""
        order = [c for c in self.children if c.role in ("follower", "leader")]
        order = [[c for c in order if c.role == "leader"], [c for c in order if c.role == "follower"],
                 [c for c in self.children if c.role == "sitl"], [c for c in self.children if c.role == "router"]]
        killed = []
        for group in order:
            for c in group:
                c.stopping = True
                c.signal(signal.SIGTERM)
            end = time.monotonic() + GRACE_S
            for c in group:
                if c.proc is None:
                    continue
                try:
                    c.proc.wait(max(0.0, end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    killed.append(c.name)
                    c.signal(signal.SIGKILL)
                    c.proc.wait()
        for relay in self.relays.values():
            relay.close()
        return killed


def _port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def supervise(plan: LaunchPlan, scenario, stop_requested, live_server=None) -> tuple[dict | None, dict]:
    """Start everything, run to the mission's end (or ``sim.duration_s`` of
    route time, or a stop request), tear down.  Returns (metrics or None if
    no tick of the route was recorded, the end report added to launch.json).
    With ``live_server`` (a Foxglove WebSocket server) the fleet is shown on it
    while it drives.  Raises :class:`LaunchError` after teardown if a process
    died or nothing started."""
    launch = Launch(plan, scenario)
    judge = RunJudge(scenario, plan.out / "truth.jsonl", [plan.run_log(i) for i in range(plan.vehicles)])
    end = {"reason": "stopped"}
    live = faults = None
    try:
        launch.start(stop_requested)
        faults = ProcessFaults(plan.faults, launch.vehicle_children(), launch.relays, judge)
        if live_server is not None:  # the router is up: a session of the fleet's own, with vehicle 0's right to read
            live = FleetLive(live_server, plan.zenoh_dir / "vehicle-0.json5", FLEET, scenario.world)
        route_deadline = time.monotonic() + ROUTE_START_WAIT_S
        while not stop_requested():
            launch.check_children()
            if live is not None:
                live.poll()
            if judge.update():
                end["reason"] = "mission_complete"
                break
            if judge.route_t is not None and judge.route_t >= scenario.sim.duration_s - 1e-9:
                end["reason"] = "time_limit"
                break
            if judge.route_start_now is None and time.monotonic() > route_deadline:
                raise LaunchError(f"the decision-maker did not start its route within {ROUTE_START_WAIT_S:g} s of its start "
                                  f"(its driver never became healthy?); see {plan.out / 'logs' / 'vehicle-0.err'}")
            route_t = judge.route_time(time.monotonic())
            if route_t is not None:
                faults.apply(route_t)
            time.sleep(_poll_s(faults, route_t))
    except LaunchError as exc:
        end = {"reason": "error", "error": str(exc)}
        raise
    finally:
        if live is not None:
            live.close()
        if faults is not None:
            faults.release()
        end["sigkilled"] = launch.stop()
        end["exit_codes"] = {c.name: c.proc.returncode for c in launch.children if c.proc is not None}
        end["bad_log_lines"] = judge.bad_lines
        _append_end(plan.out, end)
    stale = 0
    for c in launch.children:
        report = c.last_json() if c.role in ("leader", "follower") else None
        if report and isinstance(report.get("node"), dict):
            stale += int(report["node"].get("stops_stale", 0))
    if not judge.ticks:
        return None, end
    return compute_metrics(judge.result(stale_commands=stale, extra_events=faults.events if faults else ())), end


def _poll_s(faults: ProcessFaults, route_t: float | None) -> float:
    """Sleep of the supervision loop: POLL_S, shorter when a fault is due sooner."""
    due = faults.next_due_s()
    if due is None or route_t is None:
        return POLL_S
    return min(POLL_S, max(FAULT_POLL_S, due - route_t))


def _append_end(out: Path, end: dict) -> None:
    path = out / "launch.json"
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError):
        manifest = {}
    manifest["end"] = end
    path.write_text(json.dumps(manifest, indent=2) + "\n")
