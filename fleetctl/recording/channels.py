"""Topics and our JSON schemas (docs/recording.md lists them with their meaning).

Foxglove's well-known messages (FrameTransform, PoseInFrame, LaserScan,
SceneUpdate) carry the protobuf schemas foxglove-sdk ships; everything of
ours is JSON with a JSON schema, so the Foxglove app can plot any field.
Numbers that may be NaN or infinite are ``NUM`` (see
:func:`fleetctl.recording.recorder.jsonable`).
"""

from __future__ import annotations

import json

from fleetctl.recording.mcap_file import SchemaSpec

WORLD_FRAME = "world"
TF = "/tf"
WORLD = "/world"
FOOTPRINTS = "/footprints"
DECISION = "/decision"
EVENTS = "/events"
SIM_START = "/sim/start"
SIM_TRUTH = "/sim/truth"
SIM_END = "/sim/end"


def vehicle_frame(i: int) -> str:
    return f"vehicle_{i}"


def pose_topic(i: int) -> str:
    return f"/vehicle/{i}/pose"


def scan_topic(i: int) -> str:
    return f"/vehicle/{i}/scan"


def health_topic(i: int) -> str:
    return f"/vehicle/{i}/health"


def counters_topic(i: int) -> str:
    return f"/vehicle/{i}/counters"


NUM = {"type": ["number", "null", "string"], "description": "null: NaN; \"inf\"/\"-inf\": infinities"}
_NUMS = {"type": "array", "items": NUM}
_XY = {"type": "array", "items": {"type": "array", "items": NUM, "minItems": 2, "maxItems": 2}}
_COUNTS = {"type": "object", "additionalProperties": {"type": "integer"}}
_CHANGE = {"type": "object", "properties": {"t": NUM, "kind": {"type": "string"}, "formation": {"type": "string"},
                                            "reason": {"type": "string"}, "factors": {"type": "object", "additionalProperties": NUM}}}


def _schema(title: str, description: str, properties: dict, required: tuple[str, ...]) -> dict:
    return {"$schema": "http://json-schema.org/draft-07/schema#", "title": title, "description": description, "type": "object",
            "properties": properties, "required": list(required)}


_SCHEMAS = {
    "fleetctl.BusMessage": _schema(
        "fleetctl.BusMessage", "one payload on the fleet's bus: the wire bytes (base64) and, if they decode, the message",
        {"key": {"type": "string"}, "kind": {"type": "string"}, "raw": {"type": "string", "contentEncoding": "base64"},
         "message": {"type": ["object", "null"]}, "error": {"type": ["string", "null"]}},
        ("key", "kind", "raw")),
    "fleetctl.Decision": _schema(
        "fleetctl.Decision", "the decision-maker's plan at one tick, with the influence factors behind it",
        {"tick": {"type": "integer"}, "t": NUM, "vehicle": {"type": "integer"}, "formation": {"type": "string"},
         "in_transition": {"type": "boolean"}, "leader_of": {"type": "array", "items": {"type": "integer"}},
         "slots": _XY, "target_slots": _XY, "factors": {"type": "object", "additionalProperties": NUM},
         "changes": {"type": "array", "items": _CHANGE}},
        ("t", "formation", "in_transition", "leader_of", "slots", "target_slots", "factors", "changes")),
    "fleetctl.SimStart": _schema(
        "fleetctl.SimStart", "what a lockstep run was: the scenario file's text, the seed, the tick",
        {"scenario": {"type": "string"}, "source": {"type": "string"}, "source_dir": {"type": "string"},
         "scenario_toml": {"type": "string"}, "vehicles": {"type": ["integer", "null"]}, "seed": {"type": "integer"},
         "baseline": {"type": ["string", "null"]}, "control_period_s": {"type": "number"}, "fleet_size": {"type": "integer"}},
        ("scenario", "scenario_toml", "seed", "control_period_s", "fleet_size")),
    "fleetctl.SimTruth": _schema(
        "fleetctl.SimTruth", "ground truth of a lockstep tick: true axle poses (x, y, theta), speeds, vehicles whose program is dead",
        {"tick": {"type": "integer"}, "t": {"type": "number"}, "pose": {"type": "array", "items": _NUMS}, "v": _NUMS, "w": _NUMS,
         "lost": {"type": "array", "items": {"type": "integer"}}},
        ("tick", "t", "pose", "v", "w", "lost")),
    "fleetctl.SimEnd": _schema(
        "fleetctl.SimEnd", "how a lockstep run ended: contacts and their events, the vehicle programs' events, counters",
        {"ticks": {"type": "integer"}, "wall_time_s": {"type": "number"}, "stale_commands": {"type": "integer"},
         "contacts": {"type": "object"}, "contact_events": {"type": "array", "items": {"type": "object"}},
         "events": {"type": "array", "items": {"type": "object"}}},
        ("ticks", "wall_time_s", "stale_commands", "contacts", "contact_events", "events")),
    "fleetctl.Health": _schema(
        "fleetctl.Health", "a vehicle's driver health",
        {"vehicle": {"type": "integer"}, "state": {"type": "string"}, "detail": {"type": "string"}, "counters": _COUNTS},
        ("vehicle", "state")),
    "fleetctl.Counters": _schema(
        "fleetctl.Counters", "a vehicle program's counters (rejected payloads, stops, commands) and its transport's",
        {"vehicle": {"type": "integer"}, "node": _COUNTS, "bus": _COUNTS, "recorder": _COUNTS}, ("vehicle", "node")),
    "fleetctl.Event": _schema(
        "fleetctl.Event", "something that happened once: a fault, a health change, a formation change, a contact",
        {"t": NUM, "kind": {"type": "string"}, "vehicle": {"type": ["integer", "null"]}, "detail": {"type": "string"}},
        ("t", "kind")),
}

JSON_SCHEMAS: dict[str, SchemaSpec] = {
    name: SchemaSpec(name, "jsonschema", json.dumps(schema, separators=(",", ":")).encode(), "json") for name, schema in _SCHEMAS.items()
}
