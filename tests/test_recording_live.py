"""The live view: a lockstep run served over the Foxglove WebSocket protocol
(foxglove-sdk's server), read by a plain WebSocket client speaking the
protocol: the channels are advertised with their schemas, and a subscribed
FrameTransform decodes against the schema advertised with it."""

from __future__ import annotations

import base64
import dataclasses
import json
import struct
import threading
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

from fleetctl.recording.live import LiveServer, Pacer
from fleetctl.recording.recorder import Recorder
from fleetctl.recording.sim_recorder import SimRecorder
from fleetctl.runner import simulate
from fleetctl.scenario import load_scenario

WANTED = ("/tf", "/footprints", "/decision")


def _client(port: int, ready: threading.Event, got: dict) -> None:
    with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=10, close_timeout=1) as ws:
        got["server"] = json.loads(ws.recv(timeout=10))
        ready.set()
        channels: dict[str, dict] = {}
        while not all(t in channels for t in WANTED):
            msg = json.loads(ws.recv(timeout=20))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        got["channels"] = channels
        subs = {k: channels[t]["id"] for k, t in enumerate(WANTED)}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": k, "channelId": c} for k, c in subs.items()]}))
        frames: dict[int, list[bytes]] = {}
        while len(frames) < len(WANTED) or min(len(v) for v in frames.values()) < 3:
            msg = ws.recv(timeout=20)
            if isinstance(msg, str) and "Unknown channel ID" in msg:
                # foxglove-sdk 0.30 can advertise a new channel to a connected client a moment before it
                # accepts subscriptions to it (a race inside the SDK): subscribe again
                bad = int(msg.rsplit(":", 1)[1].strip(' "}'))
                k = next(k for k, c in subs.items() if c == bad)
                ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [k]}))
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": k, "channelId": bad}]}))
            if isinstance(msg, bytes) and msg[0] == 1:  # messageData: op, subscription id, log time, payload
                sub_id, _log_time = struct.unpack_from("<IQ", msg, 1)
                frames.setdefault(sub_id, []).append(msg[13:])
        got["frames"] = {WANTED[k]: v for k, v in frames.items()}


def _message_class(channel: dict):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    while pending:
        for fd in list(pending):
            try:
                for dep in fd.dependency:
                    pool.FindFileByName(dep)
            except KeyError:
                continue
            pool.Add(fd)
            pending.remove(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


def test_a_paced_sim_run_is_served_over_the_foxglove_websocket_protocol():
    sc = load_scenario("formation-keeping")
    short = dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, duration_s=6.0))
    for attr in ("source", "source_dir"):
        object.__setattr__(short, attr, getattr(sc, attr))
    live = LiveServer(port=0)
    ready, got = threading.Event(), {}
    client = threading.Thread(target=_client, args=(live.port, ready, got), daemon=True)
    client.start()
    assert ready.wait(10), "no serverInfo"
    recorder = SimRecorder(Recorder([live]), pacer=Pacer(4.0))
    wall0 = time.monotonic()
    result = simulate(short, 1, recorder=recorder)
    wall = time.monotonic() - wall0
    client.join(20)
    assert not client.is_alive() and "frames" in got, got.keys()
    assert wall > 6.0 / 4.0 * 0.95  # paced: not faster than 4x real time
    assert result.wall_time_s < wall - recorder.busy_s + 1e-6  # the waiting is not the run's wall time
    ch = got["channels"]
    assert ch["/tf"]["schemaName"] == "foxglove.FrameTransform" and ch["/tf"]["encoding"] == "protobuf"
    assert ch["/decision"]["schemaEncoding"] == "jsonschema" and json.loads(ch["/decision"]["schema"])["title"] == "fleetctl.Decision"
    tf_cls = _message_class(ch["/tf"])
    tfs = [tf_cls.FromString(b) for b in got["frames"]["/tf"]]
    assert all(t.parent_frame_id == "world" and t.child_frame_id.startswith("vehicle_") for t in tfs)
    decision = json.loads(got["frames"]["/decision"][0])
    assert decision["formation"] and len(decision["leader_of"]) == sc.vehicle_count
