"""Recording (fleetctl/recording): a `fleetctl sim narrowing` recording opens
with the mcap library, every channel has a schema, the Foxglove channels
decode against the protobuf schemas foxglove-sdk ships and have the fields
of Foxglove's published schemas, and `fleetctl replay` reproduces the run's
metrics.json and trajectory exactly; the codec's edge cases; files cut short."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from fleetctl.cli import main
from fleetctl.core.messages import VehicleState, encode_vehicle_state
from fleetctl.recording.channels import JSON_SCHEMAS
from fleetctl.recording.mcap_file import McapFile, read_messages
from fleetctl.recording.recorder import Recorder, jsonable, number
from fleetctl.recording.tap import BusTap
from fleetctl.transport.inproc import InProcBus
from fleetctl.transport.keys import FleetKeys

# field names of Foxglove's published protobuf schemas (foxglove/schemas, schemas/proto/foxglove/*.proto)
PUBLISHED_FIELDS = {
    "foxglove.FrameTransform": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
    "foxglove.PoseInFrame": ["timestamp", "frame_id", "pose"],
    "foxglove.LaserScan": ["timestamp", "frame_id", "pose", "start_angle", "end_angle", "ranges", "intensities"],
    "foxglove.SceneUpdate": ["deletions", "entities"],
}


@pytest.fixture(scope="module")
def narrowing(tmp_path_factory):
    out = tmp_path_factory.mktemp("narrowing")
    rc = main(["sim", "narrowing", "--out", str(out), "--no-plots"])
    return out, rc


def _decoder(schema):
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    while pending:  # dependencies first, in whatever order the set lists them
        for fd in list(pending):
            if all(_has_file(pool, dep) for dep in fd.dependency):
                pool.Add(fd)
                pending.remove(fd)
    desc = pool.FindMessageTypeByName(schema.name)
    return desc, message_factory.GetMessageClass(desc)


def check_foxglove_channels(path) -> set[str]:
    """Decode every protobuf message of the recording at ``path`` against the schema its
    channel carries, and check it has the fields of Foxglove's published schema; the
    Foxglove schema names seen."""
    seen = set()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if schema.encoding != "protobuf":
                continue
            desc, cls = _decoder(schema)
            cls.FromString(message.data)
            assert set(PUBLISHED_FIELDS[schema.name]) <= {fd.name for fd in desc.fields}, (channel.topic, schema.name)
            seen.add(schema.name)
    return seen


def _has_file(pool, name) -> bool:
    try:
        pool.FindFileByName(name)
        return True
    except KeyError:
        return False


@pytest.mark.slow
def test_sim_recording_has_a_schema_on_every_channel_and_foxglove_messages_decode(narrowing):
    out, rc = narrowing
    assert rc == 0
    with open(out / "run.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        schemas, channels = summary.schemas, summary.channels
        topics = {c.topic for c in channels.values()}
        for c in channels.values():
            assert c.schema_id in schemas, c.topic
            s = schemas[c.schema_id]
            assert (s.encoding, c.message_encoding) in (("jsonschema", "json"), ("protobuf", "protobuf")), c.topic
        for needed in ("/tf", "/world", "/footprints", "/decision", "/sim/start", "/sim/truth", "/sim/end", "/vehicle/0/pose",
                       "fleet/sim/vehicle/1/state", "fleet/sim/vehicle/1/formation"):
            assert needed in topics, needed
        assert "/vehicle/0/scan" in topics  # the decision-maker's own scanner
        decoders = {s.id: _decoder(s) for s in schemas.values() if s.encoding == "protobuf"}
        for name, fields in PUBLISHED_FIELDS.items():
            desc = next(d for d, _ in decoders.values() if d.full_name == name)
            assert [f.name for f in desc.fields] == fields
        fh.seek(0)
        seen: dict[str, int] = {}
        tf_vs_state = []
        for schema, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            seen[schema.name] = seen.get(schema.name, 0) + 1
            if schema.encoding == "protobuf":
                msg = decoders[schema.id][1].FromString(message.data)
                if schema.name == "foxglove.FrameTransform":
                    assert msg.parent_frame_id == "world" and msg.child_frame_id.startswith("vehicle_")
                    tf_vs_state.append(msg)
            else:
                obj = json.loads(message.data)
                required = json.loads(JSON_SCHEMAS[schema.name].data)["required"]
                assert all(k in obj for k in required), (channel.topic, required)
    for name in ("foxglove.FrameTransform", "foxglove.PoseInFrame", "foxglove.SceneUpdate", "foxglove.LaserScan", "fleetctl.Decision", "fleetctl.BusMessage"):
        assert seen.get(name, 0) > 100 or name == "foxglove.SceneUpdate" and seen[name] > 10, (name, seen)
    assert any(abs(m.translation.x) > 1.0 for m in tf_vs_state)  # the fleet moved


@pytest.mark.slow
def test_replay_reproduces_the_runs_metrics_and_trajectory_exactly(narrowing, tmp_path):
    out, _ = narrowing
    assert main(["replay", str(out / "run.mcap"), "--out", str(tmp_path)]) == 0
    original = json.loads((out / "metrics.json").read_text())
    replayed = json.loads((tmp_path / "metrics.json").read_text())
    assert replayed == original
    assert original["mission_completed"] and original["formation_changes"]  # a run with something to reproduce
    assert (tmp_path / "trajectory.csv").read_bytes() == (out / "trajectory.csv").read_bytes()
    assert {p.name for p in tmp_path.glob("*.png")} >= {"trajectories.png", "lx.png", "decision.png"}


@pytest.mark.slow
def test_decision_channel_carries_the_factor_values(narrowing):
    out, _ = narrowing
    messages, _ = read_messages(out / "run.mcap")
    decisions = [m.json() for m in messages if m.topic == "/decision"]
    assert decisions and all(d["factors"] for d in decisions)
    changes = [c for d in decisions for c in d["changes"]]
    metrics = json.loads((out / "metrics.json").read_text())
    assert [c["kind"] for c in changes] == [c["kind"] for c in metrics["formation_changes"]]


def test_replay_refuses_what_is_not_a_sim_recording(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert main(["replay", str(junk), "--out", str(tmp_path / "o")]) == 2
    rec = Recorder([McapFile(tmp_path / "other.mcap")])
    rec.json("/events", "fleetctl.Event", {"t": 0.0, "kind": "x"}, 0.0)
    rec.close()
    assert main(["replay", str(tmp_path / "other.mcap"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 2 and "/sim/start" in err


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=8))
def test_numbers_survive_the_json_round_trip_exactly(values):
    back = [number(v) for v in json.loads(json.dumps(jsonable(np.array(values, dtype=float)), allow_nan=False))]
    assert len(back) == len(values)
    for a, b in zip(values, back):
        assert (math.isnan(a) and math.isnan(b)) or a == b


def test_tap_records_raw_and_decoded_payloads_and_undecodable_ones(tmp_path):
    bus = InProcBus()
    keys = FleetKeys("t")
    rec = Recorder([McapFile(tmp_path / "tap.mcap")])
    BusTap(rec, bus, keys, lambda: bus.now)
    state = VehicleState(2, 7, 1.5, 3.0, 4.0, 0.5, 1.0, 0.0, leader=0, health=3)
    bus.publish(keys.state(2), encode_vehicle_state(state))
    bus.publish(keys.state(2), b"FC garbage")
    bus.deliver(2.0)
    rec.close()
    messages, info = read_messages(tmp_path / "tap.mcap")
    by_topic: dict[str, list] = {}
    for m in messages:
        by_topic.setdefault(m.topic, []).append(m)
    assert not info["truncated"]
    bus_msg = by_topic["fleet/t/vehicle/2/state"][0].json()
    assert bus_msg["message"]["x"] == 3.0 and bus_msg["kind"] == "state"
    bad = by_topic["fleet/t/undecodable"][0].json()
    assert bad["error"] and bad["raw"]
    assert by_topic["/tf"][0].schema_name == "foxglove.FrameTransform"
    fault = by_topic["/events"][0].json()
    assert fault["kind"] == "fault" and fault["vehicle"] == 2


def test_a_file_cut_anywhere_reads_up_to_the_cut(tmp_path):
    path = tmp_path / "whole.mcap"
    mf = McapFile(path, chunk_bytes=512)
    rec = Recorder([mf])
    for k in range(200):
        rec.json("/events", "fleetctl.Event", {"t": float(k), "kind": "tick"}, float(k))
        if k % 50 == 49:
            rec.flush()
    rec.close()
    data = path.read_bytes()
    counts = []
    for cut in sorted({len(data) // 7 * i for i in range(1, 7)} | {len(data) - 1, 9}):
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[:cut])
        messages, info = read_messages(part)
        ts = [m.json()["t"] for m in messages]
        assert info["truncated"] and ts == [float(k) for k in range(len(ts))]
        counts.append(len(ts))
    assert counts == sorted(counts) and counts[-1] >= 150  # flushed chunks survive the cut


@given(st.dictionaries(st.text(max_size=5), st.one_of(st.floats(), st.integers(-5, 5), st.text(max_size=6), st.booleans()), max_size=6))
def test_encoded_json_is_strict_json_and_equal_to_the_exact_path(obj):
    from fleetctl.recording.recorder import encode_json

    for arr in ([1.5, 2.0], [1.5, math.nan, -math.inf]):  # the fast path, and the exact one
        data = encode_json({"a": obj, "arr": np.array(arr), "i": np.int64(3)})
        back = json.loads(data, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
        assert back == json.loads(json.dumps(jsonable({"a": obj, "arr": arr, "i": 3}), allow_nan=False))


def test_replay_of_a_run_with_leader_loss_reproduces_its_metrics_and_events(tmp_path):
    out = tmp_path / "run"
    assert main(["sim", "formation-keeping", "--no-plots", "--out", str(out), "--fault", "kill-leader@20"]) == 0
    assert main(["replay", str(out / "run.mcap"), "--out", str(tmp_path / "replayed")]) == 0
    original = json.loads((out / "metrics.json").read_text())
    replayed = json.loads((tmp_path / "replayed" / "metrics.json").read_text())
    assert replayed == original
    assert {"leader-lost", "leader-elected", "watchdog-stop"} <= {e["kind"] for e in replayed["events"]}
