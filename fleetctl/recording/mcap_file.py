"""The MCAP sink: a file a SIGKILL cannot make unreadable, and its reader.

Messages go into zstd chunks (the ``mcap`` library's writer).  The file is
opened unbuffered, so a chunk the writer has finished is in the kernel at
once, and :meth:`McapFile.flush` closes the open chunk: a process that
calls it every second and is then killed with SIGKILL loses at most that
second.  Such a file has no summary and no footer; :func:`read_messages`
reads it front to back and stops at the cut.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterator, NamedTuple

from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

PROFILE = ""  # not ROS: Foxglove's own well-known schemas and JSON schemas
CHUNK_BYTES = 256 * 1024
MAX_RECORD_BYTES = 256 * 1024 * 1024  # a larger record is a corrupted length, not ours


class McapFile:
    def __init__(self, path: Path, *, chunk_bytes: int = CHUNK_BYTES):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._fh = _WriteThrough(open(path, "wb", buffering=0))
        self._writer = Writer(self._fh, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="fleetctl")
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.closed = False

    def write(self, topic: str, schema: "SchemaSpec", data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            key = (schema.name, schema.encoding, schema.data)
            sid = self._schemas.get(key)
            if sid is None:
                sid = self._schemas[key] = self._writer.register_schema(schema.name, schema.encoding, schema.data)
            channel = self._channels[topic] = self._writer.register_channel(topic, schema.message_encoding, sid)
        seq = self._seq[channel] = self._seq.get(channel, 0) + 1
        self._writer.add_message(channel, log_time_ns, data, publish_time_ns, sequence=seq & 0xFFFFFFFF)

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._writer.finish()
        self._fh.close()


class _WriteThrough:
    """An unbuffered file the writer takes as a stream (it would buffer a raw file itself):
    every record it writes is in the kernel when ``write`` returns."""

    def __init__(self, raw):
        self._raw = raw

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            view = view[self._raw.write(view):]
        return len(data)

    def tell(self) -> int:
        return self._raw.tell()

    def flush(self) -> None:
        pass  # nothing is buffered here

    def close(self) -> None:
        self._raw.close()


class SchemaSpec(NamedTuple):
    """A channel's schema record: ``encoding`` "jsonschema" or "protobuf"."""

    name: str
    encoding: str
    data: bytes
    message_encoding: str  # "json" or "protobuf"


class RecordedMessage(NamedTuple):
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    log_time_ns: int
    data: bytes

    def json(self):
        return json.loads(self.data)


def read_messages(path: str | Path) -> tuple[Iterator[RecordedMessage], dict]:
    """Every message of ``path`` in file order, also of a file cut short by a
    kill (``info["truncated"]`` then says so once iteration ended)."""
    info = {"truncated": False}

    def messages() -> Iterator[RecordedMessage]:
        with open(path, "rb") as fh:
            try:
                for schema, channel, msg in NonSeekingReader(fh, record_size_limit=MAX_RECORD_BYTES).iter_messages(log_time_order=False):
                    yield RecordedMessage(channel.topic, schema.name if schema else "", schema.encoding if schema else "",
                                          channel.message_encoding, msg.log_time, msg.data)
            except Exception as exc:  # McapError, struct.error, zstd's: a file cut mid-record; keep what was read
                info["truncated"] = True
                info["error"] = f"{type(exc).__name__}: {exc}"

    return messages(), info
