"""A thin Zenoh transport: bytes published and subscribed on fleet keys.

Discovery is explicit on purpose.  Multicast scouting would make every vehicle
on a shared field network find (and route for) every other fleet's sessions,
and on a test machine it would send traffic off 127.0.0.1; so every config
built or accepted here has ``scouting/multicast/enabled = false`` and names
its endpoints.  Gossip scouting stays on: a vehicle that knows only the
router learns the other peers' locators through it and keeps talking to them
directly if the router goes away.

Nothing received can raise into Zenoh's threads: oversized payloads are
dropped and counted, and a callback that raises is counted and logged.
Publishing never raises into the control loop either; failures are counted.
"""

from __future__ import annotations

import json
import logging
import re
import threading
from collections import Counter
from pathlib import Path
from typing import Callable, Iterable

import zenoh

from fleetctl.core.messages import MAX_MESSAGE_BYTES

log = logging.getLogger(__name__)

MODES = ("router", "peer", "client")
MAX_PAYLOAD_BYTES = MAX_MESSAGE_BYTES  # the largest fleet message; anything bigger is not ours
_WILDCARD = re.compile(r"/(\[::\]|0\.0\.0\.0):")
_ENDPOINT = re.compile(r"(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):\d{1,5}")


# Found on zenoh 1.x: a router does not forward between two peers; peers learn
# each other's locators by gossip and connect directly, so a peer with nothing
# to listen on receives nothing from other peers (clients are routed normally).
_PEER_LISTEN = "a peer must listen on an explicit endpoint (e.g. tcp/127.0.0.1:0) so other peers can reach it; or use mode client"


class ZenohConfigError(ValueError):
    pass


def _check_endpoints(what: str, endpoints: Iterable[str]) -> list[str]:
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
    connect_eps = _check_endpoints("connect", connect)
    listen_eps = _check_endpoints("listen", listen)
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


def check_config(cfg: zenoh.Config, source: str = "config") -> zenoh.Config:
    """Refuse a config (e.g. from a file) that scouts by multicast or has no explicit endpoints.

    Zenoh's endpoint lists may be per mode (``{router: [...], peer: [...]}``)
    and default to every interface for routers and peers, so the lists are
    resolved for the config's mode and a wildcard listen address is refused.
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
    _check_endpoints(f"{source} connect", connect)
    for ep in _check_endpoints(f"{source} listen", listen):
        if _WILDCARD.search(ep):
            raise ZenohConfigError(f"{source}: listen endpoint {ep} is every interface; name the address")
    return cfg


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
    return check_config(cfg, str(path))


class ZenohBus:
    """One Zenoh session; ``publish(key, payload)`` and ``subscribe(key, callback)`` on bytes."""

    def __init__(self, config: zenoh.Config):
        check_config(config)
        self.session = zenoh.open(config)
        self._lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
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
            pub.put(bytes(payload))
            with self._lock:
                self.counters["tx"] += 1
        except Exception as exc:  # zenoh.ZError and friends: the control loop goes on
            with self._lock:
                self.counters["tx_errors"] += 1
                first = self.counters["tx_errors"] == 1
            if first:
                log.warning("zenoh: publish on %s failed: %s", key, exc)

    def subscribe(self, key: str, callback: Callable[[bytes], None]) -> "_ZenohSubscription":
        """Call ``callback(payload_bytes)`` on Zenoh's thread for every sample on ``key``."""

        def on_sample(sample) -> None:
            try:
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
