"""Helpers of the tests with real Zenoh sessions on 127.0.0.1."""

from __future__ import annotations

import socket
import time

import pytest


def free_endpoint(proto: str = "tcp") -> str:
    """A ``tcp`` (or ``tls``) endpoint on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"{proto}/127.0.0.1:{s.getsockname()[1]}"


def wait_until(pred, what: str, timeout_s: float = 10.0) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.02)
