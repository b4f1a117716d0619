"""A TCP relay between one vehicle program and the router that the launcher
can cut: the ``drop-link`` fault of ``fleetctl launch`` (:mod:`fleetctl.faults`).

The vehicle's Zenoh config names the relay's port instead of the router's;
the relay copies bytes both ways (TLS passes through untouched: the vehicle
still authenticates the router and the router the vehicle).  :meth:`cut`
closes every connection through it and turns away new ones until
:meth:`restore`, so the process keeps running while its link is gone, as a
vehicle whose radio drops out does; its Zenoh session reconnects by itself
once the link is back.
"""

from __future__ import annotations

import socket
import threading
from collections import Counter

_CHUNK = 65536


class LinkRelay:
    def __init__(self, upstream_port: int, host: str = "127.0.0.1"):
        self.upstream = (host, upstream_port)
        self._listener = socket.create_server((host, 0))
        self.port = self._listener.getsockname()[1]
        self._lock = threading.Lock()
        self._open: set[socket.socket] = set()
        self._cut = False
        self._closed = False
        self.counters: Counter[str] = Counter()
        self._thread = threading.Thread(target=self._accept_loop, name=f"link-relay-{self.port}", daemon=True)

    def start(self) -> "LinkRelay":
        self._thread.start()
        return self

    @property
    def is_cut(self) -> bool:
        return self._cut

    def cut(self) -> None:
        """Close every connection through the relay and refuse new ones."""
        with self._lock:
            self._cut = True
            victims, self._open = self._open, set()
        for s in victims:
            _shut(s)
        self.counters["cuts"] += 1

    def restore(self) -> None:
        with self._lock:
            self._cut = False

    def close(self) -> None:
        self._closed = True
        self.cut()
        _shut(self._listener)
        self._thread.join(2.0)

    def _accept_loop(self) -> None:
        while not self._closed:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return  # closed
            if self._cut:
                self.counters["refused"] += 1
                _shut(client)
                continue
            try:
                upstream = socket.create_connection(self.upstream, timeout=2.0)
                upstream.settimeout(None)
            except OSError:
                self.counters["upstream_failed"] += 1
                _shut(client)
                continue
            with self._lock:
                if self._cut:
                    _shut(client), _shut(upstream)
                    continue
                self._open |= {client, upstream}
            self.counters["connections"] += 1
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(a, b), name=f"link-relay-{self.port}-pump", daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while True:
                data = src.recv(_CHUNK)
                if not data:
                    break
                dst.sendall(data)
        except OSError:
            pass
        finally:  # one side gone: the connection is gone
            with self._lock:
                self._open.discard(src), self._open.discard(dst)
            _shut(src), _shut(dst)


def _shut(s: socket.socket) -> None:
    try:
        s.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    s.close()
