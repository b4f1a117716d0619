"""Authenticated Zenoh with real sessions on 127.0.0.1: a router session (the
stand-in for zenohd) from generated or shipped configs, vehicles as clients,
and attackers without credentials, with a wrong password, or authenticated but
misbehaving."""

from __future__ import annotations

import json
import stat
import time
from pathlib import Path

import pytest
import zenoh

from fleetctl.core.messages import FormationCommand, VehicleState, encode_formation, encode_vehicle_state
from fleetctl.transport.keys import FleetKeys
from fleetctl.transport.security import RECONNECT, ROUTER_RATE_HZ, access_control, flood_limits, generate
from fleetctl.transport.zenoh_bus import (MAX_PAYLOAD_BYTES, ZenohBus, ZenohConfigError, check_config,
                                          config_from_file, session_config)
from zenoh_sessions import Flood, free_endpoint, wait_until

DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
FLEET = "sec"
KEYS = FleetKeys(FLEET)
# What took a follower over before (issue 8): the leader's next state, an hour in the future
# and 50 m away, and a formation without slots (every follower holds still).
FORGED_STATE = encode_vehicle_state(VehicleState(sender=0, seq=10**6, stamp_s=time.monotonic() + 3600.0,
                                                 x=50.0, y=0.0, theta=0.0, v=2.0, w=0.0))
FORGED_FORMATION = encode_formation(FormationCommand(sender=0, seq=10**6, stamp_s=time.monotonic() + 3600.0,
                                                     vehicle=1, leader=1, lx=0.0, ly=0.0, formation="none"))


def _raw(mode: str, endpoint: str, **settings) -> zenoh.Config:
    """A config as an attacker would write it: Zenoh's own, none of our checks."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"] if mode == "peer" else []))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    for key, value in settings.items():
        cfg.insert_json5(key, json.dumps(value))
    return cfg


def _password(path: Path) -> str:
    return json.loads(zenoh.Config.from_file(str(path)).get_json("transport/auth/usrpwd/password"))


def _generate(where: Path, tls: bool = True, **kw):
    return generate(where, FLEET, [0, 1, 2], free_endpoint("tls" if tls else "tcp"), tls=tls, **kw)


@pytest.fixture(params=[True], ids=["mtls"])
def fleet(request, tmp_path):
    """Generated configs for vehicles 0 (leader), 1, 2; the router and vehicles 0 and 1 open."""
    made = _generate(tmp_path / "zenoh", tls=request.param)
    router = ZenohBus(config_from_file(made.router))
    buses = {i: ZenohBus(config_from_file(made.vehicles[i])) for i in (0, 1)}
    try:
        yield made, router, buses
    finally:
        for bus in (*buses.values(), router):
            bus.close()


both_kinds = pytest.mark.parametrize("fleet", [True, False], ids=["mtls", "usrpwd"], indirect=True)


def _leader_reaches(leader: ZenohBus, got: list, payload: bytes = b"legit") -> None:
    wait_until(lambda: (leader.publish(KEYS.state(0), payload) or True) and payload in got, "the leader's stream")


@pytest.mark.parametrize("tls", [True, False], ids=["mtls", "usrpwd"])
def test_generated_files_are_private_fresh_per_launch_and_load(tmp_path, tls):
    made = _generate(tmp_path / "a", tls)
    assert stat.S_IMODE((tmp_path / "a").stat().st_mode) == 0o700
    written = sorted((tmp_path / "a").iterdir())
    assert written == sorted({p for paths in made.machine_files.values() for p in paths})  # no CA key, no leftovers
    assert all(stat.S_IMODE(path.stat().st_mode) == 0o600 for path in written)
    lines = made.dictionary.read_text().splitlines()
    assert [line.split(":")[0] for line in lines] == [made.usernames[i] for i in (0, 1, 2)]
    router = config_from_file(made.router)
    ep = json.loads(router.get_json("listen/endpoints"))[0]
    assert json.loads(router.get_json("access_control/default_permission")) == "deny"
    assert json.loads(router.get_json("transport/auth/usrpwd/dictionary_file")) == str(made.dictionary.resolve())
    for i, path in made.vehicles.items():
        cfg = config_from_file(path)
        assert json.loads(cfg.get_json("mode")) == "client"
        assert json.loads(cfg.get_json("connect/endpoints")) == [ep]
        assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
        assert json.loads(cfg.get_json("scouting/gossip/enabled")) is True
        assert f"{made.usernames[i]}:{_password(path)}" == lines[i]
        assert json.loads(cfg.get_json("transport/link/tls/enable_mtls")) is (True if tls else None)
    again = _generate(tmp_path / "b", tls)
    assert all(_password(again.vehicles[i]) != _password(made.vehicles[i]) for i in (0, 1, 2))
    made.dictionary.chmod(0o644)  # someone copied it carelessly: the router refuses to start on it
    with pytest.raises(ZenohConfigError, match="readable by others"):
        config_from_file(made.router)


def test_generated_paths_follow_install_dir(tmp_path):
    made = _generate(tmp_path / "a", install_dir="/etc/fleetctl/zenoh")
    router = zenoh.Config.from_file(str(made.router))
    assert json.loads(router.get_json("transport/auth/usrpwd/dictionary_file")) == "/etc/fleetctl/zenoh/credentials.txt"
    assert json.loads(router.get_json("transport/link/tls/listen_private_key")) == f"/etc/fleetctl/zenoh/{FLEET}-router.key"
    vehicle = zenoh.Config.from_file(str(made.vehicles[2]))
    assert json.loads(vehicle.get_json("transport/link/tls/connect_certificate")) == f"/etc/fleetctl/zenoh/{FLEET}-vehicle-2.pem"


@pytest.mark.parametrize("ids, kw", [
    ([], {}), ([1, 1], {}), ([0, -1], {}), ([0, True], {}), ([1, 2], {}),  # default leader 0 is not in the fleet
    ([0, 1], {"leaders": [5]}),
])
def test_generate_refuses_bad_fleets(tmp_path, ids, kw):
    with pytest.raises(ValueError):
        generate(tmp_path, FLEET, ids, "tls/127.0.0.1:7447", **kw)
    with pytest.raises(ValueError):
        generate(tmp_path, "a/b", [0], "tls/127.0.0.1:7447")
    with pytest.raises(ZenohConfigError):
        generate(tmp_path, FLEET, [0], "127.0.0.1:7447")
    with pytest.raises(ValueError, match="tls"):  # a tcp endpoint for a TLS fleet, or the reverse
        generate(tmp_path, FLEET, [0], "tcp/127.0.0.1:7447")
    with pytest.raises(ValueError, match="tls"):
        generate(tmp_path, FLEET, [0], "tls/127.0.0.1:7447", tls=False)


def _file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "cfg.json5"
    path.write_text(text)
    return path


_BASE = 'scouting: {multicast: {enabled: false}}, connect: {endpoints: ["tcp/127.0.0.1:7447"]}'
_ROUTER = 'mode: "router", scouting: {multicast: {enabled: false}}, listen: {endpoints: ["tcp/127.0.0.1:7447"]}'
_ACL = 'access_control: {enabled: true, default_permission: "deny"}'


@pytest.mark.parametrize("text, match", [
    (f'{{mode: "client", {_BASE}}}', "user and password required"),  # the old vehicle.json5
    (f'{{mode: "client", {_BASE}, transport: {{auth: {{usrpwd: {{user: "v"}}}}}}}}', "(?i)invalid"),  # zenoh's own check
    (f'{{mode: "client", {_BASE}, transport: {{auth: {{usrpwd: {{user: "v", password: "short"}}}}}}}}', "16 characters"),
    (f'{{mode: "client", {_BASE}, transport: {{auth: {{usrpwd: {{user: "v", password: "CHANGE-ME-0123456789"}}}}}}}}', "placeholder"),
    (f'{{{_ROUTER}}}', "dictionary_file required"),  # the old router.json5
    (f'{{{_ROUTER}, transport: {{auth: {{usrpwd: {{dictionary_file: "/nonexistent"}}}}}}}}', "access_control.enabled"),
    (f'{{{_ROUTER}, transport: {{auth: {{usrpwd: {{dictionary_file: "/x"}}}}}}, '
     'access_control: {enabled: true, default_permission: "allow"}}', "deny"),
])
def test_config_files_must_authenticate(tmp_path, text, match):
    with pytest.raises(ZenohConfigError, match=match):
        config_from_file(_file(tmp_path, text))


@pytest.mark.parametrize("which, field, value, match", [
    ("vehicle", "root_ca_certificate", None, "root_ca_certificate required"),  # else any public CA passes
    ("vehicle", "verify_name_on_connect", False, "verify_name_on_connect"),
    ("vehicle", "enable_mtls", False, "enable_mtls"),
    ("vehicle", "connect_certificate", None, "connect_certificate required"),
    ("router", "listen_private_key", None, "listen_private_key required"),
    ("router", "enable_mtls", None, "enable_mtls"),
])
def test_tls_configs_must_be_mutual_against_our_own_ca(tmp_path, which, field, value, match):
    made = _generate(tmp_path)
    cfg = zenoh.Config.from_file(str(made.router if which == "router" else made.vehicles[1]))
    cfg.insert_json5(f"transport/link/tls/{field}", json.dumps(value))
    with pytest.raises(ZenohConfigError, match=match):
        check_config(cfg, which, require_auth=True)
    (tmp_path / f"{FLEET}-vehicle-1.key").chmod(0o640)
    with pytest.raises(ZenohConfigError, match="readable by others"):
        config_from_file(made.vehicles[1])


def test_unauthenticated_sessions_only_in_code_on_loopback(tmp_path):
    assert check_config(session_config("client", connect=["tcp/127.0.0.1:7447"])) is not None  # tests, one-machine bench
    for cfg in (session_config("client", connect=["tcp/10.1.2.3:7447"]),
                session_config("router", listen=["tcp/192.168.1.5:7447"]),
                session_config("peer", connect=["tcp/127.0.0.1:7447"], listen=["tcp/10.1.2.3:0"])):
        with pytest.raises(ZenohConfigError, match="required"):
            ZenohBus(cfg)
    ok = f'{{{_ROUTER}, transport: {{auth: {{usrpwd: {{dictionary_file: "/x"}}}}}}, {_ACL}}}'
    assert config_from_file(_file(tmp_path, ok)) is not None


def _tls_of(path: Path) -> dict:
    return json.loads(zenoh.Config.from_file(str(path)).get_json("transport/link/tls"))


def _attacks(made, tls: bool, rogue) -> dict[str, tuple[str, dict]]:
    """name: (endpoint, zenoh settings) of sessions that must not get in."""
    ep = json.loads(zenoh.Config.from_file(str(made.router)).get_json("listen/endpoints"))[0]
    tcp = ep.replace("tls/", "tcp/")
    user, password = made.usernames[2], _password(made.vehicles[2])
    wrong = {"transport/auth/usrpwd": {"user": user, "password": password[::-1]}}
    right = {"transport/auth/usrpwd": {"user": user, "password": password}}
    attacks = {"anonymous": (ep, {}), "anonymous over tcp": (tcp, {}), "wrong password": (ep, wrong)}
    if tls:
        own = {"transport/link/tls": _tls_of(made.vehicles[2])}
        ca_only = {"transport/link/tls": {"root_ca_certificate": own["transport/link/tls"]["root_ca_certificate"]}}
        other_ca = {"transport/link/tls": {**_tls_of(rogue.vehicles[2]), **ca_only["transport/link/tls"]}}
        attacks |= {"wrong password, own certificate": (ep, {**wrong, **own}),
                    "password, no certificate": (ep, {**right, **ca_only}),
                    "password, certificate of another launch": (ep, {**right, **other_ca}),
                    "password over tcp": (tcp, right)}
    return attacks


@both_kinds
def test_unauthenticated_or_wrong_password_sessions_neither_read_nor_write(fleet, tmp_path):
    made, _router, buses = fleet
    tls = made.router.with_name("ca.pem").exists()
    attacks = _attacks(made, tls, _generate(tmp_path / "rogue") if tls else None)
    got = []
    buses[1].subscribe(KEYS.state(0), got.append)
    buses[1].subscribe(KEYS.formation(1), got.append)
    _leader_reaches(buses[0], got)
    # A client that cannot log in is refused at the handshake...
    for name, (ep, settings) in attacks.items():
        with pytest.raises(zenoh.ZError):
            zenoh.open(_raw("client", ep, **settings))
            pytest.fail(f"{name}: opened")
    # ...and a peer that keeps retrying stays alone: no sample in, none out.
    retry = {"connect/exit_on_failure": False, "connect/timeout_ms": 0}
    attackers = [zenoh.open(_raw("peer", ep, **retry, **settings)) for ep, settings in attacks.values()]
    stolen, subs = [], []
    try:
        for attacker in attackers:
            subs.append(attacker.declare_subscriber(KEYS.all, lambda s: stolen.append(s.payload.to_bytes())))
        for n in range(20):
            for attacker in attackers:
                attacker.put(KEYS.state(0), FORGED_STATE)
                attacker.put(KEYS.formation(1), FORGED_FORMATION)
            buses[0].publish(KEYS.state(0), b"legit-%d" % n)
            time.sleep(0.02)
        _leader_reaches(buses[0], got, b"legit-last")
        assert stolen and set(stolen) == {FORGED_STATE, FORGED_FORMATION}  # each hears its own puts, never the fleet's
        assert FORGED_STATE not in got and FORGED_FORMATION not in got
        assert all(not list(a.info.routers_zid()) and not list(a.info.peers_zid()) for a in attackers)
    finally:
        for attacker in attackers:
            attacker.close()


def test_a_certificate_and_a_password_of_two_vehicles_are_nobody(fleet):
    """Both valid, so the session opens; but no ACL subject has both, so it may do nothing."""
    made, _router, buses = fleet
    mixed = zenoh.Config.from_file(str(made.vehicles[2]))
    mixed.insert_json5("transport/auth/usrpwd/password", json.dumps(_password(made.vehicles[1])))
    mixed.insert_json5("transport/auth/usrpwd/user", json.dumps(made.usernames[1]))
    mixed = ZenohBus(mixed)
    try:
        got, stolen = [], []
        buses[1].subscribe(KEYS.all, got.append)
        mixed.subscribe(KEYS.all, stolen.append)
        _leader_reaches(buses[0], got)
        for _ in range(10):
            mixed.publish(KEYS.state(1), b"FORGED")
            mixed.publish(KEYS.state(2), b"FORGED")
            time.sleep(0.02)
        _leader_reaches(buses[0], got, b"legit-last")
        assert mixed.peers() == 1  # it is connected...
        assert set(stolen) == {b"FORGED"} and b"FORGED" not in got  # ...and hears only itself, reaches nobody
    finally:
        mixed.close()


@both_kinds
def test_authenticated_vehicles_keep_to_their_rights(fleet):
    made, _router, buses = fleet
    buses[2] = ZenohBus(config_from_file(made.vehicles[2]))  # closed by the fixture
    got = []
    for key in (KEYS.state(0), KEYS.formation(1), KEYS.state(1), KEYS.state(2)):
        buses[1].subscribe(key, got.append)
    _leader_reaches(buses[0], got)
    # a follower's own state gets through; forging the leader's keys or another vehicle's does not
    follower = buses[2]
    forged = {KEYS.state(0): FORGED_STATE, KEYS.formation(1): FORGED_FORMATION,
              KEYS.state(1): b"forged-vehicle-1"}
    for key, payload in forged.items():
        follower.publish(key, payload)
    wait_until(lambda: (follower.publish(KEYS.state(2), b"own") or True) and b"own" in got, "vehicle 2's own state")
    # the router drops an oversized payload even from the leader (the subscriber never sees it)
    buses[0].publish(KEYS.state(0), b"x" * (MAX_PAYLOAD_BYTES + 1))
    _leader_reaches(buses[0], got, b"after-oversized")
    assert not set(forged.values()) & set(got)
    assert follower.counters["tx_errors"] == 0  # the router dropped them, nobody told the follower
    assert buses[1].counters["rx_oversized"] == 0 and max(map(len, got)) <= MAX_PAYLOAD_BYTES


def test_a_flooding_vehicle_cannot_starve_the_leaders_stream(fleet):
    """Vehicle 2 logs in with its own credentials and, from its own process and a bare
    Zenoh session (none of ZenohBus's limits), floods the leader's key and its own as
    fast as it can: the router's ACL drops the first, its per-session rate the second,
    and every one of the leader's 60 states reaches follower 1 in order."""
    made, _router, buses = fleet
    leader_states, flood = [], []
    buses[1].subscribe(KEYS.state(0), leader_states.append)
    buses[1].subscribe(KEYS.state(2), flood.append)
    _leader_reaches(buses[0], leader_states, b"warm-up")
    with Flood(made.vehicles[2], 3.6, KEYS.state(0), KEYS.state(2)) as flooder:
        wait_until(lambda: flood, "the flood on vehicle 2's own key")
        leader_states.clear()
        start = time.monotonic()
        for n in range(60):  # the leader's 20 Hz stream
            buses[0].publish(KEYS.state(0), b"L%02d" % n)
            time.sleep(0.05)
    time.sleep(0.3)
    elapsed = time.monotonic() - start
    assert [s for s in leader_states if s.startswith(b"L")] == [b"L%02d" % n for n in range(60)]
    assert all(s.startswith(b"L") for s in leader_states)  # none of the flood on the leader's key
    assert flooder.sent > 100 * len(flood)  # it did flood
    assert 0 < len(flood) <= ROUTER_RATE_HZ * (elapsed + 1.0) + 2  # +1 s: it ran before the leader started
    assert buses[1].counters["rx_rate_limited"] == 0  # the router's limit, not the bus's, did it


def test_shipped_configs_are_secure_and_work_once_filled_in(tmp_path):
    router_cfg = config_from_file(DEPLOY / "router.json5")
    reference = zenoh.Config()
    reference.insert_json5("access_control", json.dumps(access_control("default", range(5), [0], tls=True)))
    for key, value in flood_limits("default", range(5)).items():
        reference.insert_json5(key, json.dumps(value))
    for key in ("access_control", "downsampling", "low_pass_filter"):  # the file is what generate() writes
        assert json.loads(router_cfg.get_json(key)) == json.loads(reference.get_json(key)), key
    assert json.loads(router_cfg.get_json("transport/link/protocols")) == ["tls"]
    with pytest.raises(ZenohConfigError, match="placeholder"):
        config_from_file(DEPLOY / "vehicle.json5")
    # filled in as docs/security.md says, with a launch's files: the router's, vehicles 0 and 1's
    made = generate(tmp_path, "default", range(5), free_endpoint("tls"))
    ep = json.loads(zenoh.Config.from_file(str(made.router)).get_json("listen/endpoints"))[0]
    router_cfg.insert_json5("listen/endpoints", json.dumps([ep]))
    router_cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(made.dictionary)))
    router_cfg.insert_json5("transport/link/tls", json.dumps(_tls_of(made.router)))
    vehicles = {}
    for i in (0, 1):
        cfg = zenoh.Config.from_file(str(DEPLOY / "vehicle.json5"))
        assert json.loads(cfg.get_json("connect/retry")) == RECONNECT  # the shipped file retries as generated ones do
        cfg.insert_json5("connect/endpoints", json.dumps([ep]))
        cfg.insert_json5("transport/auth/usrpwd", json.dumps({"user": made.usernames[i], "password": _password(made.vehicles[i])}))
        cfg.insert_json5("transport/link/tls", json.dumps(_tls_of(made.vehicles[i])))
        vehicles[i] = check_config(cfg, f"vehicle {i}", require_auth=True)
    keys = FleetKeys("default")
    router = ZenohBus(check_config(router_cfg, "router", require_auth=True))
    buses = {}
    try:
        buses = {i: ZenohBus(cfg) for i, cfg in vehicles.items()}
        got = []
        buses[1].subscribe(keys.state(0), got.append)
        wait_until(lambda: (buses[0].publish(keys.state(0), b"hi") or True) and b"hi" in got, "leader to vehicle 1")
        with pytest.raises(zenoh.ZError):
            zenoh.open(_raw("client", ep))
    finally:
        for bus in (*buses.values(), router):
            bus.close()
