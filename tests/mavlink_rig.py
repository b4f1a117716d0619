"""The rig the MAVLink tests share: an emulated autopilot on a real-time
runner (real UDP on 127.0.0.1) and a driver pointed at it."""

from __future__ import annotations

import time
from contextlib import contextmanager

import numpy as np

from drivers.mavlink import MavlinkDriver, MavlinkSettings
from sim_backend.mavlink_autopilot import AutopilotSettings, MavlinkAutopilot
from sim_backend.realtime import RealtimeRunner, RealtimeSpec
from sim_backend.vehicle import ActuatorModel

KEY = bytes(range(1, 33))
FAST_DRIVER = dict(heartbeat_period_s=0.1, ack_timeout_s=0.3, px4_prestream_s=0.3, reconnect_backoff_s=0.1)
FAST_AP = dict(heartbeat_hz=10.0, local_position_hz=50.0, attitude_hz=50.0, px4_prestream_s=0.2)


def wait_for(pred, limit_s: float = 10.0) -> bool:
    """Poll ``pred`` until true; the limit only bounds a hang, it is not the property tested."""
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return bool(pred())


@contextmanager
def vehicle(pose=(1.0, 2.0, 0.3), scan=None, key=None, faults=None, tcp_port=None, fixed_peers=(), **ap_kw):
    runner = RealtimeRunner(RealtimeSpec(1, np.array([pose]), ActuatorModel(), 0.005))
    ap = MavlinkAutopilot(runner.physics, 0, settings=AutopilotSettings(**{**FAST_AP, **ap_kw}), scan_provider=scan, signing_key=key, faults=faults,
                          tcp_port=tcp_port, fixed_peers=fixed_peers)
    runner.attach(0, ap)
    thread, stop = runner.start_thread()
    try:
        yield runner, ap
    finally:
        stop.set()
        thread.join()
        runner.close()


@contextmanager
def driver(port: int, key=None, **kw):
    d = MavlinkDriver(f"udpout:127.0.0.1:{port}", settings=MavlinkSettings(**{**FAST_DRIVER, **kw}), signing_key=key)
    try:
        yield d
    finally:
        d.close()


def drive(d: MavlinkDriver, v: float, w: float, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        d.command(v, w, time.monotonic())
        time.sleep(0.02)
