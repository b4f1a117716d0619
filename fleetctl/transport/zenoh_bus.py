"""A thin Zenoh transport: bytes published and subscribed on fleet keys.

Discovery is explicit on purpose.  Multicast scouting would make every vehicle
on a shared field network find (and route for) every other fleet's sessions,
and on a test machine it would send traffic off 127.0.0.1; so every config
built or accepted here has ``scouting/multicast/enabled = false`` and names
its endpoints.  Gossip scouting stays on: a vehicle that knows only the
router learns the other peers' locators through it and keeps talking to them
directly if the router goes away.

Authentication (docs/security.md): a config from a file, or any config with
an endpoint off the loopback interface, must authenticate
(``transport/auth/usrpwd``), and a session that accepts connections must
check them (``dictionary_file``) and filter by ``access_control`` with
``default_permission: "deny"``; a ``tls/`` endpoint must be mutual TLS
against a named root CA.  :mod:`.security` generates such configs per launch.
Only a config built in code for 127.0.0.1 (tests, a bench on one machine) may
go without.

Nothing received can raise into Zenoh's threads: samples above a
subscription's rate per key and sender are dropped before the callback,
oversized payloads are dropped, and a callback that raises is counted and
logged.  Publishing never raises
into the control loop either; failures are counted.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Callable, Iterable

import zenoh

from fleetctl.core.messages import MAX_MESSAGE_BYTES

log = logging.getLogger(__name__)

MODES = ("router", "peer", "client")
MAX_PAYLOAD_BYTES = MAX_MESSAGE_BYTES  # the largest fleet message; anything bigger is not ours
# Above the fastest control rate a node accepts (200 Hz): a legitimate stream
# is never cut, a flood costs a dict lookup per sample instead of a decode.
DEFAULT_MAX_RATE_HZ = 250.0
DEFAULT_BURST = 25
MAX_KEYS_PER_SUBSCRIPTION = 256  # forged keys or sender ids cannot grow a bucket each
MIN_PASSWORD_CHARS = 16
PLACEHOLDER = "CHANGE-ME"  # what deploy/zenoh/vehicle.json5 ships instead of a password
_WILDCARD = re.compile(r"/(\[::\]|0\.0\.0\.0):")
_ENDPOINT = re.compile(r"(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):\d{1,5}")
_LOOPBACK = re.compile(r"[a-z]+/(127\.\d+\.\d+\.\d+|localhost|\[::1\]):\d+")


# Found on zenoh 1.x: a router does not forward between two peers; peers learn
# each other's locators by gossip and connect directly, so a peer with nothing
# to listen on receives nothing from other peers (clients are routed normally).
_PEER_LISTEN = "a peer must listen on an explicit endpoint (e.g. tcp/127.0.0.1:0) so other peers can reach it; or use mode client"


class ZenohConfigError(ValueError):
    pass


def check_endpoints(what: str, endpoints: Iterable[str]) -> list[str]:
    out = []
    for ep in endpoints:
        if not isinstance(ep, str) or not _ENDPOINT.fullmatch(ep):
            raise ZenohConfigError(f"{what} endpoint {ep!r}: expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447")
        out.append(ep)
    return out


def session_config(mode: str, *, connect: Iterable[str] = (), listen: Iterable[str] = ()) -> zenoh.Config:
    """A Zenoh config built in code: ``mode``, explicit endpoints, no multicast scouting.

    ``listen`` is always set (possibly empty): Zenoh's default for a router or
    peer is to listen on every interface (``tcp/[::]:7447`` / ``tcp/[::]:0``).
    """
    if mode not in MODES:
        raise ZenohConfigError(f"mode {mode!r}: one of {', '.join(MODES)}")
    connect_eps = check_endpoints("connect", connect)
    listen_eps = check_endpoints("listen", listen)
    if mode == "client" and listen_eps:
        raise ZenohConfigError("a client does not listen; use mode 'peer' to accept connections")
    if mode != "router" and not connect_eps:
        raise ZenohConfigError(f"a {mode} without multicast scouting needs at least one connect endpoint")
    if mode == "peer" and not listen_eps:
        raise ZenohConfigError(_PEER_LISTEN)
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("connect/endpoints", json.dumps(connect_eps))
    cfg.insert_json5("listen/endpoints", json.dumps(listen_eps))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "true")
    return cfg


def check_config(cfg: zenoh.Config, source: str = "config", *, require_auth: bool | None = None) -> zenoh.Config:
    """Refuse a config (e.g. from a file) that scouts by multicast, has no explicit endpoints or is not authenticated.

    Zenoh's endpoint lists may be per mode (``{router: [...], peer: [...]}``)
    and default to every interface for routers and peers, so the lists are
    resolved for the config's mode and a wildcard listen address is refused.
    ``require_auth=None`` requires authentication as soon as one endpoint is
    off the loopback interface.
    """
    if json.loads(cfg.get_json("scouting/multicast/enabled")) is not False:
        raise ZenohConfigError(f"{source}: scouting.multicast.enabled must be false (explicit endpoints only)")
    mode = json.loads(cfg.get_json("mode")) or "peer"  # Zenoh's default mode
    connect = _for_mode(json.loads(cfg.get_json("connect/endpoints")), mode)
    listen = _for_mode(json.loads(cfg.get_json("listen/endpoints")), mode) if mode != "client" else []
    if not connect and not listen:
        raise ZenohConfigError(f"{source}: name connect and/or listen endpoints")
    if mode == "peer" and not listen:
        raise ZenohConfigError(f"{source}: {_PEER_LISTEN}")
    check_endpoints(f"{source} connect", connect)
    for ep in check_endpoints(f"{source} listen", listen):
        if _WILDCARD.search(ep):
            raise ZenohConfigError(f"{source}: listen endpoint {ep} is every interface; name the address")
    if require_auth is None:
        require_auth = not all(_LOOPBACK.fullmatch(ep) for ep in connect + listen)
    _check_auth(cfg, source, connects=bool(connect), listens=bool(listen), required=require_auth)
    _check_tls(cfg, source, connect=connect, listen=listen)
    return cfg


def _check_tls(cfg: zenoh.Config, source: str, *, connect: list[str], listen: list[str]) -> None:
    """TLS endpoints are mutual TLS against our own CA, with the router's name verified."""
    where = f"{source}: transport.link.tls"
    tls = json.loads(cfg.get_json("transport/link/tls"))
    for side, endpoints in (("connect", connect), ("listen", listen)):
        if not any(ep.startswith("tls/") for ep in endpoints):
            continue
        if not tls.get("root_ca_certificate"):
            raise ZenohConfigError(f"{where}.root_ca_certificate required: without it any public CA's certificate passes")
        if tls.get("verify_name_on_connect") is False:
            raise ZenohConfigError(f"{where}.verify_name_on_connect must not be false: the router's certificate must name it")
        if tls.get("enable_mtls") is not True:
            raise ZenohConfigError(f"{where}.enable_mtls must be true (both sides show a certificate)")
        for field in (f"{side}_certificate", f"{side}_private_key"):
            if not tls.get(field):
                raise ZenohConfigError(f"{where}.{field} required for a tls {side} endpoint (mutual TLS)")
        _check_private(tls[f"{side}_private_key"], f"{where}.{side}_private_key")


def _check_private(path: str, what: str) -> None:
    """A secret file readable by others is refused (a missing one is Zenoh's error when it opens)."""
    if os.path.exists(path) and os.stat(path).st_mode & 0o077:
        raise ZenohConfigError(f"{what} {path}: readable by others; chmod 600")


def _check_auth(cfg: zenoh.Config, source: str, *, connects: bool, listens: bool, required: bool) -> None:
    """usrpwd credentials that are real; a deny-by-default ACL; when ``required``, both where they apply.

    A session that connects out presents ``user``/``password``; one that
    listens checks its peers against ``dictionary_file`` and filters what they
    may publish or subscribe to with ``access_control`` (zenoh matches the
    ACL's ``usernames`` to the authenticated user of each session).
    """
    where = f"{source}: transport.auth.usrpwd"
    usrpwd = json.loads(cfg.get_json("transport/auth/usrpwd"))
    user, password, dictionary = usrpwd.get("user"), usrpwd.get("password"), usrpwd.get("dictionary_file")
    for field, value in (("user", user), ("password", password)):
        if value is not None and PLACEHOLDER in value:
            raise ZenohConfigError(f"{where}.{field} is still the shipped placeholder; use this vehicle's generated credentials (docs/security.md)")
    if password is not None and len(password) < MIN_PASSWORD_CHARS:
        raise ZenohConfigError(f"{where}.password: at least {MIN_PASSWORD_CHARS} characters")
    if dictionary is not None:
        _check_private(dictionary, f"{where}.dictionary_file")
    acl = json.loads(cfg.get_json("access_control"))
    if acl.get("enabled") and acl.get("default_permission") != "deny":
        raise ZenohConfigError(f"{source}: access_control.default_permission must be \"deny\" (allow only the fleet's rules)")
    if not required:
        return
    if connects and user is None:
        raise ZenohConfigError(f"{where}: user and password required off 127.0.0.1 and in every config file (docs/security.md)")
    if listens and dictionary is None:
        raise ZenohConfigError(f"{where}.dictionary_file required: a listening session must authenticate who connects")
    if listens and not acl.get("enabled"):
        raise ZenohConfigError(f"{source}: access_control.enabled must be true on a listening session")


def _for_mode(value, mode: str) -> list[str]:
    if isinstance(value, dict):
        return list(value.get(mode, []))
    return list(value or [])


def config_from_file(path: str | Path) -> zenoh.Config:
    """A JSON5 Zenoh config file, read through :func:`fleetctl.settings.read_text`
    (size-bounded, UTF-8, a regular file) and checked before zenoh parses it."""
    from fleetctl.limits import MAX_ZENOH_CONFIG_BYTES
    from fleetctl.settings import SettingsError, json5_nesting, read_text

    max_nesting = 32  # zenoh's JSON5 parser recurses per level and segfaults deep down (found at 100000)
    try:
        text = read_text(path, MAX_ZENOH_CONFIG_BYTES)
    except SettingsError as exc:
        raise ZenohConfigError(str(exc)) from None
    if Path(path).suffix not in (".json5", ".json"):
        raise ZenohConfigError(f"{path}: a Zenoh config here is a .json5 (or .json) file")
    if json5_nesting(text) > max_nesting:
        raise ZenohConfigError(f"{path}: nested more than {max_nesting} levels deep")
    try:
        cfg = zenoh.Config.from_json5(text)
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"{path}: {exc}") from None
    return check_config(cfg, str(path), require_auth=True)  # a deployment's file always authenticates


class KeyRateLimit:
    """A token bucket per key (key expression and sender), at most ``max_keys`` of them (later keys share one)."""

    _OVERFLOW = "\0overflow"  # never a key expression

    def __init__(self, rate_hz: float, burst: int, max_keys: int = MAX_KEYS_PER_SUBSCRIPTION):
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"max_rate_hz {rate_hz!r}: a positive number")
        if not (isinstance(burst, int) and burst >= 1):
            raise ValueError(f"burst {burst!r}: an integer >= 1")
        self.rate_hz, self.burst, self.max_keys = float(rate_hz), burst, max_keys
        self._buckets: dict[str, list[float]] = {}  # key -> [tokens, last refill time]
        self._lock = threading.Lock()

    def allow(self, key: str, now: float) -> bool:
        with self._lock:
            bucket = self._buckets.get(key)
            if bucket is None:
                if len(self._buckets) >= self.max_keys:
                    key = self._OVERFLOW
                bucket = self._buckets.setdefault(key, [float(self.burst), now])
            tokens = min(float(self.burst), bucket[0] + (now - bucket[1]) * self.rate_hz)
            bucket[1] = now
            if tokens < 1.0 - 1e-9:  # a stream exactly at the rate is not cut by rounding
                bucket[0] = tokens
                return False
            bucket[0] = tokens - 1.0
            return True


class ZenohBus:
    """One Zenoh session; ``publish(key, payload)`` and ``subscribe(key, callback)`` on bytes."""

    def __init__(self, config: zenoh.Config):
        check_config(config)
        self.session = zenoh.open(config)
        self._lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._sequence: Counter[str] = Counter()
        self._subscribers: list = []
        self.counters: Counter[str] = Counter()
        self._closed = False

    @classmethod
    def open(cls, mode: str, *, connect: Iterable[str] = (), listen: Iterable[str] = ()) -> "ZenohBus":
        return cls(session_config(mode, connect=connect, listen=listen))

    def publish(self, key: str, payload: bytes) -> None:
        """Put ``payload`` on ``key`` (publisher declared once per key). Never raises."""
        try:
            with self._lock:
                if self._closed:
                    self.counters["tx_after_close"] += 1
                    return
                pub = self._publishers.get(key)
                if pub is None:
                    pub = self._publishers[key] = self.session.declare_publisher(key)
                self._sequence[key] += 1
                source = zenoh.SourceInfo(pub.id, self._sequence[key])
            pub.put(bytes(payload), source_info=source)  # the sender's bucket at the subscriber (subscribe)
            with self._lock:
                self.counters["tx"] += 1
        except Exception as exc:  # zenoh.ZError and friends: the control loop goes on
            with self._lock:
                self.counters["tx_errors"] += 1
                first = self.counters["tx_errors"] == 1
            if first:
                log.warning("zenoh: publish on %s failed: %s", key, exc)

    def subscribe(self, key: str, callback: Callable[[bytes], None], *,
                  max_rate_hz: float = DEFAULT_MAX_RATE_HZ, burst: int = DEFAULT_BURST) -> "_ZenohSubscription":
        """Call ``callback(payload_bytes)`` on Zenoh's thread for every sample on ``key``.

        Each concrete key and sending session keeps to ``max_rate_hz``
        (``burst`` samples at once); the rest are dropped before the callback
        and counted as ``rx_rate_limited``.  The sender is the session id in
        the sample's ``source_info`` (:meth:`publish` sets it), which the
        publisher writes itself: a flood without the leader's id cannot use up
        the leader's budget, one that forges it can.  Senders that cannot be
        trusted are kept out and limited by the router (:mod:`.security`).
        """
        limit = KeyRateLimit(max_rate_hz, burst)

        def on_sample(sample) -> None:
            try:
                source = sample.source_info
                sender = str(source.source_id.zid) if source is not None else ""
                if not limit.allow(f"{sample.key_expr}\0{sender}", time.monotonic()):
                    self._bump("rx_rate_limited")
                    return
                payload = sample.payload
                if len(payload) > MAX_PAYLOAD_BYTES:
                    self._bump("rx_oversized")
                    return
                self._bump("rx")
                callback(payload.to_bytes())
            except Exception:  # never into Zenoh's runtime
                self._bump("rx_callback_errors")
                log.exception("zenoh: subscriber callback on %s failed", key)

        with self._lock:
            if self._closed:
                raise RuntimeError("ZenohBus is closed")
            sub = _ZenohSubscription(self, self.session.declare_subscriber(key, on_sample))
            self._subscribers.append(sub)
        return sub

    def _forget(self, sub: "_ZenohSubscription") -> None:
        with self._lock:
            if sub in self._subscribers:
                self._subscribers.remove(sub)

    def peers(self) -> int:
        """How many routers and peers this session is connected to (for health displays)."""
        info = self.session.info
        return len(list(info.routers_zid())) + len(list(info.peers_zid()))

    def _bump(self, name: str) -> None:
        with self._lock:
            self.counters[name] += 1

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._publishers.clear()
            self._subscribers.clear()
        try:
            self.session.close()
        except Exception:
            log.exception("zenoh: close failed")

    def __enter__(self) -> "ZenohBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _ZenohSubscription:
    """A declared subscriber; :meth:`close` undeclares it (a node following a new leader)."""

    def __init__(self, bus: ZenohBus, subscriber) -> None:
        self._bus, self._subscriber = bus, subscriber

    def close(self) -> None:
        if self._subscriber is None:
            return
        sub, self._subscriber = self._subscriber, None
        self._bus._forget(self)
        try:
            sub.undeclare()
        except Exception:  # the session may be closing: nothing left to stop
            log.debug("zenoh: undeclare failed", exc_info=True)
