"""A range scanner next to the ODrives: OBSTACLE_DISTANCE datagrams on UDP.

A CAN vehicle has no autopilot to relay its scanner, so the scanner (a
lidar bridge, or ``fleetctl sitl`` for an emulated CAN vehicle) sends MAVLink 2
OBSTACLE_DISTANCE frames (body frame, MAV_FRAME_BODY_FRD) to a UDP port this
source listens on.  :meth:`UdpScanSource.scan` is a
:class:`~fleetctl.core.interfaces.RangeSource`: it drains the socket without
blocking and returns the newest scan, stamped with its arrival on the
driver's clock, while it is fresher than ``fresh_s``.  Every datagram goes
through the MAVLink driver's own framer and conversion (this side of the
wire shares nothing with the emulator's); what is not a valid
OBSTACLE_DISTANCE is counted by reason, never raised.
"""

from __future__ import annotations

import socket
import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable

from drivers.mavlink import frames
from drivers.mavlink.codec import Framer, load_dialect
from fleetctl.core.interfaces import RangeScan
from fleetctl.settings import field

MAX_DATAGRAMS_PER_SCAN = 1000  # bound the work of one call whatever floods the port


@dataclass(frozen=True)
class ScannerConfig:
    udp_port: int = field(ge=1, le=65535, doc="UDP port the scanner's OBSTACLE_DISTANCE datagrams arrive on")
    host: str = field("127.0.0.1", doc="address to listen on (the scanner's network, never 0.0.0.0 by default)")
    fresh_s: float = field(0.5, gt=0.0, le=10.0, doc="an older scan is no scan")
    system_id: int | None = field(None, ge=1, le=255, doc="believe only frames from this MAVLink system id (absent: any)")


class UdpScanSource:
    def __init__(self, config: ScannerConfig, clock: Callable[[], float] = time.monotonic):
        self.config = config
        self._clock = clock
        self.counters: Counter[str] = Counter()
        self._framer = Framer(load_dialect("ardupilotmega"))
        self._latest: RangeScan | None = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((config.host, config.udp_port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)

    def scan(self) -> RangeScan | None:
        now = self._clock()
        for _ in range(MAX_DATAGRAMS_PER_SCAN):
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.counters["recv_errors"] += 1
                break
            self._on_datagram(data, now)
        latest = self._latest
        if latest is None or now - latest.stamp_s > self.config.fresh_s:
            return None
        return latest

    def _on_datagram(self, data: bytes, now: float) -> None:
        for msg in self._framer.feed(data, datagram=True):
            if msg.get_type() != "OBSTACLE_DISTANCE":
                self.counters["ignored_messages"] += 1
                continue
            if self.config.system_id is not None and msg.get_srcSystem() != self.config.system_id:
                self.counters["rejected_system_id"] += 1
                continue
            inc = msg.increment_f if msg.increment_f != 0.0 else float(msg.increment)
            scan = frames.obstacle_distance_to_scan(now, msg.distances, inc, msg.angle_offset, msg.min_distance,
                                                    msg.max_distance, msg.frame, None)
            if scan is None:
                self.counters["rejected_obstacle_distance"] += 1
                continue
            self.counters["scans"] += 1
            self._latest = scan
        for reason, n in self._framer.counters.items():  # framer rejects (CRC, truncated, unknown) by name
            self.counters[f"framer_{reason}"] = n

    def close(self) -> None:
        self.sock.close()
