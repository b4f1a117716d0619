"""A running fleet on the Foxglove WebSocket protocol (``fleetctl launch --live``).

A session of its own on the fleet's router, with a vehicle's credentials
(every vehicle may read the fleet's keys; this session publishes nothing),
taps every message of the fleet into the same channels a recording has
(poses, transforms, scans, bus messages, health events), and sends the world
now and then for a Foxglove client that joins late.
"""

from __future__ import annotations

import time
from pathlib import Path

from fleetctl.recording import scene
from fleetctl.recording.channels import WORLD
from fleetctl.recording.recorder import Recorder
from fleetctl.recording.tap import BusTap
from fleetctl.transport.keys import FleetKeys
from fleetctl.transport.zenoh_bus import ZenohBus, config_from_file

WORLD_REPEAT_S = 5.0


class FleetLive:
    def __init__(self, server, zenoh_config: Path, fleet: str, world_spec):
        self.recorder = Recorder([server])
        self.world_spec = world_spec
        self.bus = ZenohBus(config_from_file(zenoh_config))
        self.tap = BusTap(self.recorder, self.bus, FleetKeys(fleet), time.monotonic)
        self._next_world_s = -1.0

    def poll(self) -> None:
        """Called from the launcher's loop: the world again when it is due."""
        now = time.monotonic()
        if now >= self._next_world_s:
            self.recorder.foxglove(WORLD, scene.world_scene(self.world_spec, now), now)
            self._next_world_s = now + WORLD_REPEAT_S

    def close(self) -> None:
        self.tap.close()
        self.bus.close()
        self.recorder.close()
