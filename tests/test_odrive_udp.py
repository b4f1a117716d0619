"""Driver and emulator in two processes over python-can's ``udp_multicast`` bus.

Both run inside a network namespace made for this test (``unshare -n``) with
only ``lo`` up and a multicast route on it, so no datagram can leave through
a real interface.  Waiting is by condition with generous deadlines; nothing
asserts on how long anything took.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

CHILD = textwrap.dedent(
    """
    import json, subprocess, sys, time
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    subprocess.run(["ip", "route", "add", "224.0.0.0/4", "dev", "lo"], check=True)
    GROUP, PORT = "239.74.163.2", 43117
    emu = subprocess.Popen([sys.executable, "-m", "sim_backend.odrive_emulator", "--can-interface", "udp_multicast",
                            "--can-channel", GROUP, "--port", str(PORT), "--vehicles", "2", "--duration", "20",
                            "--watchdog", "0.3"], stdout=subprocess.PIPE, text=True)
    from drivers.odrive_can import BusConfig, OdriveCanConfig, OdriveCanDriver
    from fleetctl.core.interfaces import HealthState
    out = {}
    # vehicle 1 of the fleet: nodes 2 and 3; vehicle 0's frames are foreign here
    cfg = OdriveCanConfig(bus=BusConfig(interface="udp_multicast", channel=GROUP, port=PORT),
                          left_node_id=2, right_node_id=3)
    d = OdriveCanDriver(cfg)
    def wait(cond, seconds, command=True):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not cond():
            if command:
                d.command(0.5, 0.0, time.monotonic())
            time.sleep(0.02)
        return cond()
    # the emulator process may start after our arm(): the driver re-arms idle axes it hears
    out["reached_ok"] = wait(lambda: d.health().state is HealthState.OK, 10.0)
    out["moved"] = wait(lambda: (d.pose() is not None and d.pose().x > 0.2), 3.0)
    out["pose_x"] = d.pose().x if d.pose() else None
    out["fault_after_silence"] = wait(lambda: d.health().state is HealthState.FAULT, 3.0, command=False)
    out["detail"] = d.health().detail
    out["counters"] = d.counters
    d.close()
    emu.terminate()
    emu_out, _ = emu.communicate(timeout=10)
    out["emulator"] = json.loads(emu_out) if emu_out.strip() else None
    print(json.dumps(out))
    """
)


def _namespaces_permitted() -> bool:
    try:
        return subprocess.run(["unshare", "-n", "true"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def test_round_trip_over_udp_multicast_in_a_network_namespace(tmp_path):
    if not _namespaces_permitted():
        pytest.skip("cannot create a network namespace here (unshare -n refused); udp_multicast would use eth0")
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    proc = subprocess.run(["unshare", "-n", sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["reached_ok"], out
    assert out["moved"] and out["pose_x"] > 0.2, out
    # the control loop went quiet: the emulated watchdog tripped and the driver saw it
    assert out["fault_after_silence"] and "WATCHDOG_TIMER_EXPIRED" in out["detail"], out
    assert out["counters"]["foreign_frames"] > 0  # vehicle 0's axes share the bus
    assert out["counters"].get("internal_errors", 0) == 0
    if out["emulator"] is not None:  # terminated emulators may not get to print
        assert out["emulator"][1]["counts"]["tx"] > 0
