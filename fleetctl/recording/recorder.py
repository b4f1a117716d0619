"""One place every recorded message passes: encoding, schemas, sinks.

A message is either a Foxglove well-known message (``foxglove.messages``,
protobuf, with the schema foxglove-sdk ships) or a JSON object on one of our
channels (JSON schema, :data:`~fleetctl.recording.channels.JSON_SCHEMAS`).
JSON has no NaN or infinity: :func:`jsonable` writes NaN as null and
infinities as the strings "inf" / "-inf", and :func:`number` reads them back,
so a float makes the round trip exactly.  Writers may call from several
threads (a transport's and the control loop's); one lock orders them.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections import Counter
from typing import Any, Protocol

import numpy as np

from fleetctl.recording.channels import JSON_SCHEMAS
from fleetctl.recording.mcap_file import SchemaSpec

log = logging.getLogger(__name__)


class Sink(Protocol):
    def write(self, topic: str, schema: SchemaSpec, data: bytes, log_time_ns: int, publish_time_ns: int) -> None: ...
    def flush(self) -> None: ...
    def close(self) -> None: ...


def jsonable(x: Any) -> Any:
    """``x`` (numbers, arrays, lists, dicts, tuples) as JSON values, non-finite numbers spelled out."""
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if math.isfinite(x):
            return x
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return x


def number(x: Any) -> float:
    """The float :func:`jsonable` wrote."""
    if x is None:
        return math.nan
    if isinstance(x, str):
        return {"inf": math.inf, "-inf": -math.inf}[x]
    return float(x)


def _plain(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    raise TypeError(f"{type(x).__name__} is not JSON")


def encode_json(obj: dict) -> bytes:
    """``obj`` as compact JSON; the slow, exact :func:`jsonable` only when a non-finite number is in it
    (the fast encoder spells those NaN/Infinity, which JSON does not have; a false alarm costs time only)."""
    text = json.dumps(obj, separators=(",", ":"), default=_plain)
    if "NaN" in text or "Infinity" in text:
        text = json.dumps(jsonable(obj), separators=(",", ":"), allow_nan=False)
    return text.encode()


def seconds_to_ns(t_s: float) -> int:
    return int(round(t_s * 1e9)) if math.isfinite(t_s) and t_s >= 0.0 else 0


class Recorder:
    """Writes to every sink; counts (never raises) what a sink refused."""

    def __init__(self, sinks: list[Sink]):
        self.sinks = list(sinks)
        self.counters: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._fox_schemas: dict[type, SchemaSpec] = {}
        self._closed = False

    def json(self, topic: str, schema_name: str, obj: dict, t_s: float, stamp_s: float | None = None) -> None:
        self._write(topic, JSON_SCHEMAS[schema_name], encode_json(obj), t_s, stamp_s)

    def foxglove(self, topic: str, msg: Any, t_s: float, stamp_s: float | None = None) -> None:
        cls = type(msg)
        schema = self._fox_schemas.get(cls)
        if schema is None:
            fs = cls.get_schema()
            schema = self._fox_schemas[cls] = SchemaSpec(fs.name, fs.encoding, bytes(fs.data), "protobuf")
        self._write(topic, schema, msg.encode(), t_s, stamp_s)

    def _write(self, topic: str, schema: SchemaSpec, data: bytes, t_s: float, stamp_s: float | None) -> None:
        log_ns = seconds_to_ns(t_s)
        pub_ns = log_ns if stamp_s is None else seconds_to_ns(stamp_s)
        with self._lock:
            if self._closed:
                self.counters["after_close"] += 1
                return
            for sink in self.sinks:
                try:
                    sink.write(topic, schema, data, log_ns, pub_ns)
                except Exception:  # a full disk or a dropped client must not stop the fleet
                    self.counters[f"{type(sink).__name__}_errors"] += 1
                    if self.counters[f"{type(sink).__name__}_errors"] == 1:
                        log.exception("recording: %s refused a message on %s", type(sink).__name__, topic)
            self.counters["messages"] += 1

    def flush(self) -> None:
        with self._lock:
            for sink in self.sinks:
                try:
                    sink.flush()
                except Exception:
                    self.counters[f"{type(sink).__name__}_errors"] += 1

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for sink in self.sinks:
                try:
                    sink.close()
                except Exception:
                    log.exception("recording: closing %s failed", type(sink).__name__)
