"""Per-launch Zenoh credentials and configs for one fleet (docs/security.md).

:func:`generate` writes, mode 0600 in a 0700 folder:

* ``credentials.txt``: zenoh's usrpwd dictionary, one ``user:password`` line
  per vehicle, fresh random passwords on every call;
* with ``tls=True`` (the default), a fresh CA's ``ca.pem`` and a certificate
  and key per vehicle and for the router (:mod:`.certs`; the CA's key is
  deleted once they are signed): links are encrypted, vehicles verify the
  router, and the router accepts only certificates of this launch;
* ``router.json5``: the router listens on the given endpoint, authenticates
  every session (password, and certificate under TLS) and filters them with a
  deny-by-default ``access_control``: every vehicle may subscribe to and
  receive ``fleet/<fleet>/**``; only the leaders (the decision-makers) may
  publish FormationCommands and PilotOrders (``vehicle/*/formation``,
  ``vehicle/*/order``); vehicle I alone publishes its state, report and scans
  (``vehicle/I/state``, ``vehicle/I/report``, ``vehicle/I/scan``).
  Per session, ``downsampling`` caps each of those publishing rights at
  :data:`ROUTER_RATE_HZ` and ``low_pass_filter`` drops oversized payloads, so
  a misbehaving vehicle cannot flood the others' links;
* ``vehicle-I.json5``: a client of that router with vehicle I's credentials.

Vehicles are clients: the router is the only session that accepts
connections, so it is the one place that authenticates and filters.  (Peers
would each need the whole dictionary and the ACL, and would talk to each
other past the router's rate limits.)
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable

from fleetctl.transport import certs
from fleetctl.transport.keys import FleetKeys, check_vehicle_id
from fleetctl.transport.zenoh_bus import MAX_PAYLOAD_BYTES, check_endpoints, config_from_file

# Per session and publishing right (the leader keys; one vehicle's own keys).
# The fastest node publishes its VehicleState at 200 Hz; the router's gate is a
# minimum interval, not a bucket, so it sits well below 1 / jitter.
ROUTER_RATE_HZ = 100.0
PASSWORD_BYTES = 24  # token_urlsafe: 32 characters of [A-Za-z0-9_-], never ':'
CERT_DAYS = 30  # a launch's certificates; generate() again for the next one


@dataclass(frozen=True)
class FleetConfigs:
    """Where :func:`generate` wrote each file, and which zenoh user each vehicle is."""

    router: Path
    vehicles: dict[int, Path]
    dictionary: Path
    usernames: dict[int, str]
    machine_files: dict[str, list[Path]]  # "router", "vehicle-I": what to copy to that machine


def username(fleet: str, vehicle_id: int) -> str:
    return f"{FleetKeys(fleet).fleet}-vehicle-{vehicle_id}"


def access_control(fleet: str, vehicle_ids: Iterable[int], leaders: Iterable[int], *, tls: bool) -> dict:
    """The router's ACL: deny by default, the fleet's rights by authenticated identity.

    One subject per vehicle: its username and, under TLS, its certificate's CN
    (zenoh requires both of one subject to match, so vehicle 2's certificate
    with vehicle 1's password is nobody).
    """
    keys = FleetKeys(fleet)
    ids, leader_ids = _ids(vehicle_ids, leaders)

    def allow(rule_id: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> dict:
        return {"id": rule_id, "permission": "allow", "messages": messages, "flows": flows, "key_exprs": key_exprs}

    def vehicle(i: int) -> dict:
        names = [username(fleet, i)]
        return {"id": f"vehicle-{i}", "usernames": names, **({"cert_common_names": names} if tls else {})}

    rules = [
        allow("fleet-subscribe", ["declare_subscriber"], ["ingress", "egress"], [keys.all]),
        allow("fleet-deliver", ["put", "delete"], ["egress"], [keys.all]),
        allow("leader-publish", ["put"], ["ingress"], [f"{keys.prefix}/vehicle/*/formation", f"{keys.prefix}/vehicle/*/order"]),
        *(allow(f"vehicle-{i}-publish", ["put", "delete"], ["ingress"], [keys.state(i), keys.report(i), keys.scan(i)]) for i in ids),
    ]
    policies = [
        {"rules": ["fleet-subscribe", "fleet-deliver"], "subjects": [f"vehicle-{i}" for i in ids]},
        {"rules": ["leader-publish"], "subjects": [f"vehicle-{i}" for i in leader_ids]},
        *({"rules": [f"vehicle-{i}-publish"], "subjects": [f"vehicle-{i}"]} for i in ids),
    ]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [vehicle(i) for i in ids], "policies": policies}


def flood_limits(fleet: str, vehicle_ids: Iterable[int]) -> dict:
    """``downsampling`` and ``low_pass_filter`` of the router: per session, so one sender's flood is its own loss."""
    keys = FleetKeys(fleet)
    ids, _ = _ids(vehicle_ids, ())
    # one rule per concrete key: a vehicle's state and report leave in the same tick
    rate_keys = [k for i in ids for k in (keys.state(i), keys.report(i), keys.scan(i), keys.formation(i), keys.order(i))]
    return {
        "downsampling": [{
            "id": "fleet-rate-per-session", "flows": ["ingress"], "messages": ["put", "delete"],
            "rules": [{"key_expr": k, "freq": ROUTER_RATE_HZ} for k in rate_keys],
        }],
        "low_pass_filter": [{
            "id": "fleet-payload-size", "flows": ["ingress"], "messages": ["put"],
            "key_exprs": [keys.all], "size_limit": MAX_PAYLOAD_BYTES,
        }],
    }


def router_config(fleet: str, vehicle_ids: Iterable[int], leaders: Iterable[int], endpoint: str,
                  dictionary_file: str, tls: dict | None) -> dict:
    """``tls``: ``root_ca_certificate``, ``listen_certificate``, ``listen_private_key`` paths, or None."""
    ids = list(vehicle_ids)
    return {
        "mode": "router",
        "listen": {"endpoints": check_endpoints("router", [endpoint])},
        "connect": {"endpoints": []},
        "scouting": _SCOUTING,
        "transport": {"auth": {"usrpwd": {"dictionary_file": dictionary_file}}, **_tls_link(tls)},
        "access_control": access_control(fleet, ids, leaders, tls=tls is not None),
        **flood_limits(fleet, ids),
    }


# A vehicle whose link to the router drops (radio, cable, a router restart) tries again every 0.2 s at
# first, then at most every 0.5 s: Zenoh's default (1 s, doubling to 4 s) left a follower stopped for up
# to 4 s after its link was back.
RECONNECT = {"period_init_ms": 200, "period_max_ms": 500, "period_increase_factor": 1.5}


def vehicle_config(endpoint: str, user: str, password: str, tls: dict | None) -> dict:
    """``tls``: ``root_ca_certificate``, ``connect_certificate``, ``connect_private_key`` paths, or None."""
    return {
        "mode": "client",
        "connect": {"endpoints": check_endpoints("router", [endpoint]), "retry": dict(RECONNECT)},
        "listen": {"endpoints": []},
        "scouting": _SCOUTING,
        "transport": {"auth": {"usrpwd": {"user": user, "password": password}}, **_tls_link(tls)},
    }


def _tls_link(tls: dict | None) -> dict:
    if tls is None:
        return {}
    # only TLS links; the certificate's expiry ends the link, not just new handshakes
    return {"link": {"protocols": ["tls"], "tls": {**tls, "enable_mtls": True, "close_link_on_expiration": True}}}


def generate(out_dir: str | Path, fleet: str, vehicle_ids: Iterable[int], router_endpoint: str, *,
             leaders: Iterable[int] = (0,), tls: bool = True, install_dir: str | None = None,
             vehicle_endpoints: dict[int, str] | None = None) -> FleetConfigs:
    """Fresh credentials, certificates (``tls``) and the router's and every vehicle's config in ``out_dir``.

    ``router_endpoint``: as vehicles reach the router, ``tls/HOST:PORT`` (or
    ``tcp/`` with ``tls=False``).  ``leaders``: the vehicles allowed to publish
    FormationCommands and PilotOrders (the decision-maker, vehicle 0 by default).
    ``install_dir``: where the files will be on each machine (default: here).
    ``vehicle_endpoints``: vehicle -> the endpoint it reaches the router at
    instead of ``router_endpoint`` (same host: a relay in front of the router).
    Every config is checked with :func:`config_from_file` before returning.
    """
    ids, leader_ids = _ids(vehicle_ids, leaders)
    proto, address = check_endpoints("router", [router_endpoint])[0].split("/", 1)
    if (proto == "tls") != tls:
        raise ValueError(f"router endpoint {router_endpoint}: {'tls/HOST:PORT' if tls else 'not tls/'} with tls={tls}")
    out = Path(out_dir)
    out.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    there = Path(install_dir) if install_dir else out.resolve()
    stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
    users = {i: username(fleet, i) for i in ids}
    passwords = {i: secrets.token_urlsafe(PASSWORD_BYTES) for i in ids}
    dictionary = out / "credentials.txt"
    _write_private(dictionary, "".join(f"{users[i]}:{passwords[i]}\n" for i in ids))
    tls_files = _certificates(out, there, fleet, users, address.rsplit(":", 1)[0]) if tls else None
    router = out / "router.json5"
    _write_private(router, _json5(f"Zenoh router of fleet {fleet}, generated {stamp}", router_config(
        fleet, ids, leader_ids, router_endpoint, str(there / dictionary.name), tls_files and tls_files.router)))
    vehicles = {i: out / f"vehicle-{i}.json5" for i in ids}
    for i, path in vehicles.items():
        _write_private(path, _json5(f"Zenoh session of vehicle {i} of fleet {fleet}, generated {stamp}", vehicle_config(
            (vehicle_endpoints or {}).get(i, router_endpoint), users[i], passwords[i], tls_files and tls_files.vehicles[i])))
    for path in (router, *vehicles.values()):
        config_from_file(path)
    tls_of = tls_files.files if tls_files else {}
    files = {"router": [router, dictionary, *tls_of.get("router", [])],
             **{f"vehicle-{i}": [vehicles[i], *tls_of.get(f"vehicle-{i}", [])] for i in ids}}
    return FleetConfigs(router=router, vehicles=vehicles, dictionary=dictionary, usernames=users, machine_files=files)


@dataclass(frozen=True)
class _TlsFiles:
    router: dict  # transport/link/tls paths as the router reads them
    vehicles: dict[int, dict]
    files: dict[str, list[Path]]  # machine -> the files written here for it


def _certificates(out: Path, there: Path, fleet: str, users: dict[int, str], router_host: str) -> _TlsFiles:
    router_cn = f"{fleet}-router"
    ca, leaves = certs.issue(out, f"{fleet}-ca-{secrets.token_hex(4)}",
                             {router_cn: certs.subject_alt_name(router_host), **{u: f"DNS:{u}" for u in users.values()}},
                             CERT_DAYS)

    def side(cn: str, which: str) -> dict:
        return {"root_ca_certificate": str(there / ca.name), f"{which}_certificate": str(there / leaves[cn].certificate.name),
                f"{which}_private_key": str(there / leaves[cn].private_key.name)}

    files = {"router": [ca, leaves[router_cn].certificate, leaves[router_cn].private_key],
             **{f"vehicle-{i}": [ca, leaves[u].certificate, leaves[u].private_key] for i, u in users.items()}}
    return _TlsFiles(router=side(router_cn, "listen"), vehicles={i: side(u, "connect") for i, u in users.items()}, files=files)


_SCOUTING = {"multicast": {"enabled": False}, "gossip": {"enabled": True}}


def _ids(vehicle_ids: Iterable[int], leaders: Iterable[int]) -> tuple[list[int], list[int]]:
    ids = [check_vehicle_id(i) for i in vehicle_ids]
    leader_ids = [check_vehicle_id(i) for i in leaders]
    if not ids or len(set(ids)) != len(ids):
        raise ValueError(f"vehicle ids {ids}: at least one, each once")
    if not set(leader_ids) <= set(ids):
        raise ValueError(f"leaders {leader_ids}: must be among the vehicle ids {ids}")
    return sorted(ids), sorted(set(leader_ids))


def _json5(comment: str, config: dict) -> str:
    return f"// {comment}.\n// Holds or points at secrets: keep it mode 0600. See docs/security.md.\n{json.dumps(config, indent=2)}\n"


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
    try:
        os.fchmod(fd, 0o600)  # an older file of the same name may have been wider
        os.write(fd, text.encode())
    finally:
        os.close(fd)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m fleetctl.transport.security",
                                description="write per-launch Zenoh credentials and configs of one fleet")
    p.add_argument("out_dir")
    p.add_argument("--fleet", required=True)
    p.add_argument("--vehicles", type=int, nargs="+", required=True, help="vehicle ids, e.g. 0 1 2 3 4")
    p.add_argument("--leader", type=int, action="append", default=None, help="vehicle allowed to lead (default 0; repeatable)")
    p.add_argument("--router", required=True, help="the router's endpoint as vehicles reach it, e.g. tls/10.0.0.1:7447")
    p.add_argument("--no-tls", action="store_true", help="password authentication only, unencrypted tcp links")
    p.add_argument("--install-dir", default=None, help="where the files will be on each machine (default: OUT_DIR)")
    args = p.parse_args(argv)
    try:
        made = generate(args.out_dir, args.fleet, args.vehicles, args.router, leaders=args.leader or (0,),
                        tls=not args.no_tls, install_dir=args.install_dir)
    except (ValueError, OSError, certs.CertificateError) as exc:  # ZenohConfigError is a ValueError
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({machine: [str(path) for path in paths] for machine, paths in made.machine_files.items()}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
