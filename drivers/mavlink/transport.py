"""Byte transports for the MAVLink driver, chosen by URL.

    udpout:HOST:PORT   we send to HOST:PORT (an autopilot / SITL that listens)
    udpin:HOST:PORT    we listen; we answer whoever last sent a valid frame
    tcp:HOST:PORT      TCP client
    /dev/ttyX:BAUD     serial port, raw 8N1 (termios, no pyserial needed)

Every transport is non-blocking: ``recv(timeout)`` returns a list of chunks
(UDP: one chunk per datagram, ``datagram`` is True) and ``send`` never blocks
the control loop; a send that would block is reported as False and counted
by the caller.
"""

from __future__ import annotations

import errno
import os
import select
import socket
from dataclasses import dataclass

MAX_DATAGRAM = 65535
BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000, 2000000)


@dataclass(frozen=True)
class Endpoint:
    kind: str  # "udpout" | "udpin" | "tcp" | "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


def parse_url(url: str) -> Endpoint:
    """Parse a connection URL; raises ValueError naming what is wrong."""
    if not isinstance(url, str) or not url:
        raise ValueError("connection URL is empty")
    if url.startswith("/dev/"):
        device, sep, baud = url.rpartition(":")
        if not sep or not baud.isdigit() or int(baud) not in BAUDS:
            raise ValueError(f"serial URL {url!r} must be /dev/NAME:BAUD with BAUD one of {BAUDS}")
        return Endpoint("serial", device=device, baud=int(baud))
    kind, _, rest = url.partition(":")
    if kind not in ("udpout", "udpin", "tcp"):
        raise ValueError(f"unknown connection kind {kind!r} in {url!r} (udpout:, udpin:, tcp:, /dev/...:BAUD)")
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{url!r}: expected {kind}:HOST:PORT")
    if not host:
        if kind != "udpin":
            raise ValueError(f"{url!r}: missing host")
        host = "0.0.0.0"
    if kind != "udpin" and int(port) == 0:
        raise ValueError(f"{url!r}: port 0 is only valid for udpin")
    return Endpoint(kind, host=host, port=int(port))


class Transport:
    datagram = False

    def fileno(self) -> int:
        raise NotImplementedError

    def send(self, data: bytes) -> bool:
        raise NotImplementedError

    def read_ready(self) -> list[bytes]:
        raise NotImplementedError

    def recv(self, timeout: float) -> list[bytes]:
        try:
            ready, _, _ = select.select([self.fileno()], [], [], max(timeout, 0.0))
        except (OSError, ValueError):  # closed under us
            return []
        return self.read_ready() if ready else []

    def close(self) -> None:
        raise NotImplementedError


class UdpTransport(Transport):
    datagram = True

    def __init__(self, ep: Endpoint):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        if ep.kind == "udpout":
            # connect(): the kernel then drops datagrams from anyone but the autopilot
            self.sock.connect((ep.host, ep.port))
            self.peer: tuple[str, int] | None = (ep.host, ep.port)
            self._connected = True
        else:
            self.sock.bind((ep.host, ep.port))
            self.peer = None
            self._connected = False
        self.last_source: tuple[str, int] | None = None

    def fileno(self) -> int:
        return self.sock.fileno()

    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def send(self, data: bytes) -> bool:
        try:
            if self._connected:
                self.sock.send(data)
            elif self.peer is not None:
                self.sock.sendto(data, self.peer)
            else:
                return False
            return True
        except OSError:  # ECONNREFUSED (nobody listening yet), EAGAIN, ENETUNREACH
            return False

    def read_ready(self) -> list[bytes]:
        out = []
        for _ in range(256):  # bounded: a flood cannot starve the rest of the loop
            try:
                data, src = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable surfaces here on Linux
                continue
            self.last_source = src
            out.append(data)
        return out

    def accept_peer(self) -> None:
        """udpin: reply to the source of the last datagram (called once it proved valid)."""
        if not self._connected and self.last_source is not None:
            self.peer = self.last_source

    def close(self) -> None:
        self.sock.close()


class TcpTransport(Transport):
    def __init__(self, ep: Endpoint, connect_timeout_s: float = 2.0):
        self.sock = socket.create_connection((ep.host, ep.port), timeout=connect_timeout_s)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.setblocking(False)
        self.closed_by_peer = False

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes) -> bool:
        try:
            return self.sock.send(data) == len(data)
        except OSError:
            return False

    def read_ready(self) -> list[bytes]:
        try:
            data = self.sock.recv(MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            self.closed_by_peer = True
            return []
        if not data:
            self.closed_by_peer = True
        return [data] if data else []

    def close(self) -> None:
        self.sock.close()


class SerialTransport(Transport):
    def __init__(self, ep: Endpoint):
        import termios  # POSIX only; imported here so the module loads anywhere

        self.fd = os.open(ep.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        attrs = termios.tcgetattr(self.fd)
        speed = getattr(termios, f"B{ep.baud}")
        attrs[0] = 0  # iflag: no translation, no flow control
        attrs[1] = 0  # oflag: raw output
        attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL
        attrs[3] = 0  # lflag: no echo, non-canonical
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        self.closed_by_peer = False

    def fileno(self) -> int:
        return self.fd

    def send(self, data: bytes) -> bool:
        try:
            return os.write(self.fd, data) == len(data)
        except OSError:
            return False

    def read_ready(self) -> list[bytes]:
        try:
            data = os.read(self.fd, 4096)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EINTR):
                self.closed_by_peer = True
            return []
        return [data] if data else []

    def close(self) -> None:
        os.close(self.fd)


def open_transport(ep: Endpoint) -> Transport:
    if ep.kind in ("udpout", "udpin"):
        return UdpTransport(ep)
    if ep.kind == "tcp":
        return TcpTransport(ep)
    return SerialTransport(ep)
