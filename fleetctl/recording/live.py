"""The live sink: the same channels over the Foxglove WebSocket protocol (foxglove-sdk).

Each :class:`LiveServer` has its own foxglove ``Context``, so a recording
and a server in one process (or two servers in a test) never share
channels.  Channels are created on first use with the schema the MCAP file
gets.  :class:`Pacer` holds a lockstep run to real time (or ``speed`` times
it) so the app shows the fleet as it drives.
"""

from __future__ import annotations

import time

import foxglove

from fleetctl.recording.mcap_file import SchemaSpec


class LiveServer:
    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "fleetctl"):
        self._closed = False
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self.port = self.server.port
        self._channels: dict[str, foxglove.Channel] = {}

    def write(self, topic: str, schema: SchemaSpec, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = foxglove.Channel(
                topic, schema=foxglove.Schema(name=schema.name, encoding=schema.encoding, data=schema.data),
                message_encoding=schema.message_encoding, context=self.context)
        channel.log(data, log_time=log_time_ns)

    def flush(self) -> None:
        pass  # the server sends as it logs

    def close(self) -> None:
        """Stop serving (idempotent: a recorder closes its sinks, their owner may too)."""
        if self._closed:
            return
        self._closed = True
        for channel in self._channels.values():
            channel.close()
        self.server.stop()


class Pacer:
    """Sleeps so that simulated time ``t`` is reached no earlier than ``t / speed`` of wall time."""

    def __init__(self, speed: float = 1.0):
        if not speed > 0.0:
            raise ValueError(f"speed {speed}: must be > 0")
        self.speed = speed
        self._wall0: float | None = None

    def wait_for(self, t_s: float) -> None:
        now = time.monotonic()
        if self._wall0 is None:
            self._wall0 = now - t_s / self.speed
        ahead = self._wall0 + t_s / self.speed - now
        if ahead > 0.0:
            time.sleep(ahead)
