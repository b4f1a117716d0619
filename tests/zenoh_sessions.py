"""Helpers of the tests with real Zenoh sessions on 127.0.0.1."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest


def free_endpoint(proto: str = "tcp") -> str:
    """A ``tcp`` (or ``tls``) endpoint on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"{proto}/127.0.0.1:{s.getsockname()[1]}"


def wait_until(pred, what: str, timeout_s: float = 10.0, poll_s: float = 0.02) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(poll_s)


# A misbehaving vehicle as its own process (as it would be on the field, and so
# that its loop does not compete with the test's sessions for the GIL): opens a
# session from a config file and puts 1 kB of garbage on the given keys as fast
# as it can for the given seconds, then prints how many it sent.
_FLOOD = r"""
import sys, time, zenoh
session = zenoh.open(zenoh.Config.from_file(sys.argv[1]))
publishers = [session.declare_publisher(key) for key in sys.argv[3:]]
junk, sent, end = b"\xff" * 1000, 0, time.monotonic() + float(sys.argv[2])
print("flooding", flush=True)
while time.monotonic() < end:
    for publisher in publishers:
        publisher.put(junk)
    sent += len(publishers)
session.close()
print(sent, flush=True)
"""


class Flood:
    """``with Flood(config_path, seconds, *keys) as flood: ...``; then ``flood.sent``."""

    def __init__(self, config_path, seconds: float, *keys: str):
        self.args = [sys.executable, "-c", _FLOOD, str(config_path), str(seconds), *keys]
        self.seconds = seconds
        self.sent = 0

    def __enter__(self) -> "Flood":
        self.proc = subprocess.Popen(self.args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        if self.proc.stdout.readline().strip() != "flooding":
            self.proc.kill()
            pytest.fail("the flooding process did not start")
        return self

    def __exit__(self, *exc) -> None:
        try:
            out, _ = self.proc.communicate(timeout=self.seconds + 20)
            self.sent = int(out.split()[-1])
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
