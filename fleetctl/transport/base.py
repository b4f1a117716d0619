"""What a node needs of a transport: bytes published on keys, callbacks on key expressions.

Key expressions are Zenoh's subset that fleetctl uses: ``/``-separated chunks,
``*`` matching exactly one chunk, ``**`` any number (see
:mod:`fleetctl.transport.keys`).  Both :class:`~fleetctl.transport.zenoh_bus.ZenohBus`
and :class:`~fleetctl.transport.inproc.InProcBus` implement :class:`Bus`.
"""

from __future__ import annotations

from typing import Callable, Protocol


class Subscription(Protocol):
    def close(self) -> None:
        """Stop calling the callback (idempotent)."""


class Bus(Protocol):
    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` on ``key``; never raises into the caller (failures are counted)."""

    def subscribe(self, key_expr: str, callback: Callable[[bytes], None]) -> Subscription:
        """Call ``callback(payload)`` for every payload on a key matching ``key_expr``."""


def key_matches(key_expr: str, key: str) -> bool:
    """Does the concrete ``key`` match ``key_expr`` (``*`` one chunk, ``**`` any number)?"""
    return _match(key_expr.split("/"), key.split("/"))


def _match(expr: list[str], key: list[str]) -> bool:
    if not expr:
        return not key
    head = expr[0]
    if head == "**":
        return any(_match(expr[1:], key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    return (head == "*" or head == key[0]) and _match(expr[1:], key[1:])
