"""Who the emulated autopilot listens to, whose frames it believes, and who gets its telemetry.

* :class:`SignatureGate` checks MAVLink 2 signatures in the order that cannot
  be abused: the HMAC first, and only an authentic frame advances its
  stream's timestamp.  pymavlink's own ``check_signature`` records the
  timestamp *before* comparing the HMAC, so one forged frame carrying a
  far-future timestamp would make every genuine frame of that stream look
  like a replay.  The stream table is shared by all sockets: moving to a new
  source port does not reset replay protection.
* :class:`PeerTable` holds the UDP addresses telemetry goes to: fixed ones
  (a ground station given on the command line) and the addresses that sent an
  accepted frame.  A full table refuses newcomers instead of evicting the
  oldest, and a peer silent for ``timeout_s`` is dropped, so a flood of new
  sockets can neither push a live peer out nor grow the table.
* :class:`TcpServer` is ArduPilot SITL's TCP port: a listening socket whose
  clients each get every frame, with their own output buffer (a client that
  stops reading is disconnected, it cannot stall the vehicle).

Written apart from ``drivers.mavlink`` on purpose: the two ends of the wire
share no code.
"""

from __future__ import annotations

import hashlib
import hmac
import itertools
import socket
import time
from collections import Counter

SIGNING_EPOCH_UNIX_S = 1420070400  # signing timestamps count 10 us from 2015-01-01 UTC
NEW_STREAM_SLACK = 60 * 100_000  # a stream we have not seen may lag our clock by a minute
MARKER_V2 = 0xFD
IFLAG_SIGNED = 0x01
SIGNED_MIN_LEN = 10 + 2 + 13  # header, CRC, signature
TCP_OUT_LIMIT = 256 * 1024  # bytes queued for one client before it counts as dead


def signing_timestamp(wall_s: float | None = None) -> int:
    now = time.time() if wall_s is None else wall_s
    return int(max(now - SIGNING_EPOCH_UNIX_S, 0.0) * 100_000)


class SignatureGate:
    def __init__(self, key: bytes, accept_unsigned: bool):
        if len(key) != 32:
            raise ValueError("signing key must be 32 bytes")
        self._key = bytes(key)
        self.accept_unsigned = accept_unsigned
        self._streams: dict[tuple[int, int, int], int] = {}

    def check(self, frame: bytes) -> str | None:
        """None if ``frame`` (one whole frame as received) may be believed, else a counter name."""
        signed = len(frame) >= SIGNED_MIN_LEN and frame[0] == MARKER_V2 and frame[2] & IFLAG_SIGNED
        if not signed:
            return None if self.accept_unsigned else "rejected_unsigned"
        expect = hashlib.sha256(self._key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(frame[-6:], expect):
            return "rejected_signature"
        stamp = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[-13], frame[5], frame[6])  # link id, system, component
        last = self._streams.get(stream)
        if last is not None and stamp <= last:
            return "rejected_replay"
        if last is None and stamp + NEW_STREAM_SLACK < signing_timestamp():
            return "rejected_stale_timestamp"
        self._streams[stream] = stamp
        return None


class PeerTable:
    def __init__(self, fixed: tuple[tuple[str, int], ...], max_peers: int, timeout_s: float):
        self.fixed = tuple(fixed)
        self.max_peers = max_peers
        self.timeout_s = timeout_s
        self._heard: dict[tuple[str, int], float] = {}

    def heard(self, addr: tuple[str, int], now: float) -> bool:
        """Note an accepted frame from ``addr``; False if the table is full and ``addr`` is new."""
        if addr in self.fixed:
            return True
        if addr not in self._heard:
            self._expire(now)
            if len(self._heard) >= self.max_peers:
                return False
        self._heard[addr] = now
        return True

    def addresses(self, now: float) -> list[tuple[str, int]]:
        self._expire(now)
        return [*self.fixed, *(a for a in self._heard if a not in self.fixed)]

    def _expire(self, now: float) -> None:
        for addr in [a for a, t in self._heard.items() if now - t > self.timeout_s]:
            del self._heard[addr]


class TcpServer:
    def __init__(self, host: str, port: int, max_clients: int, counters: Counter[str]):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((host, port))
            self.sock.listen(max_clients)
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.max_clients = max_clients
        self.counters = counters
        self._clients: dict[int, tuple[socket.socket, bytearray]] = {}
        self._ids = itertools.count()  # never reused, so a new client never inherits a parser

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    @property
    def client_count(self) -> int:
        return len(self._clients)

    def poll(self) -> list[tuple[int, bytes]]:
        """Accept waiting clients; (client id, bytes) for everything they sent."""
        self._accept()
        out = []
        for cid, (conn, _) in list(self._clients.items()):
            for _ in range(64):  # bounded per client and tick
                try:
                    data = conn.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    data = b""
                if not data:
                    self._drop(cid, "tcp_clients_closed")
                    break
                out.append((cid, data))
        return out

    def send(self, data: bytes) -> None:
        for cid, (conn, pending) in list(self._clients.items()):
            pending += data
            try:
                sent = conn.send(pending)
                del pending[:sent]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                self._drop(cid, "tcp_clients_closed")
                continue
            if len(pending) > TCP_OUT_LIMIT:
                self._drop(cid, "tcp_clients_too_slow")

    def close(self) -> None:
        for cid in list(self._clients):
            self._drop(cid, "tcp_clients_closed")
        self.sock.close()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.counters["tcp_accept_errors"] += 1
                return
            if len(self._clients) >= self.max_clients:
                self.counters["tcp_clients_refused"] += 1
                conn.close()
                continue
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._clients[next(self._ids)] = (conn, bytearray())
            self.counters["tcp_clients_accepted"] += 1

    def _drop(self, cid: int, reason: str) -> None:
        conn, _ = self._clients.pop(cid)
        self.counters[reason] += 1
        try:
            conn.close()
        except OSError:
            pass
