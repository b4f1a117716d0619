"""The emulated autopilot's signature gate and peer table, as properties."""

from __future__ import annotations

import time

from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sim_backend.mavlink_channels import PeerTable, SignatureGate, signing_timestamp

KEY = bytes(range(1, 33))


def _frame(key: bytes, timestamp: int, sysid: int = 245, compid: int = 191) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = key, True, timestamp
    return bytes(mav.heartbeat_encode(18, 8, 0, 0, 4).pack(mav))


@given(st.lists(st.tuples(st.binary(min_size=32, max_size=32), st.integers(0, 2**48 - 2)), max_size=8))
def test_forged_frames_with_any_timestamp_change_nothing(forgeries):
    gate = SignatureGate(KEY, accept_unsigned=False)
    now = signing_timestamp()
    assert gate.check(_frame(KEY, now)) is None
    for key, stamp in forgeries:
        if key != KEY:
            assert gate.check(_frame(key, stamp)) == "rejected_signature"
    assert gate.check(_frame(KEY, now + 1)) is None  # the genuine stream goes on
    assert gate.check(_frame(KEY, now + 1)) == "rejected_replay"


def test_unsigned_stale_and_replayed_frames_are_named():
    gate = SignatureGate(KEY, accept_unsigned=False)
    unsigned = bytes(mavlink2.MAVLink(None, srcSystem=245).heartbeat_encode(18, 8, 0, 0, 4).pack(mavlink2.MAVLink(None, srcSystem=245)))
    assert gate.check(unsigned) == "rejected_unsigned"
    assert SignatureGate(KEY, accept_unsigned=True).check(unsigned) is None
    assert gate.check(_frame(KEY, signing_timestamp(time.time() - 600))) == "rejected_stale_timestamp"


@given(st.lists(st.tuples(st.integers(0, 30), st.floats(0.0, 1.0), st.booleans()), max_size=200))
def test_a_full_table_refuses_newcomers_and_never_evicts_a_live_peer(events):
    gcs, real = ("127.0.0.1", 14550), ("127.0.0.1", 9999)
    table = PeerTable(fixed=(gcs,), max_peers=4, timeout_s=2.0)
    now, last_real = 0.0, 0.0
    assert table.heard(real, now)
    for port, dt, real_talks in events:
        now += dt
        if real_talks and table.heard(real, now):
            last_real = now
        table.heard(("127.0.0.1", 20000 + port), now)  # a spammer on a new or old source port
        addrs = table.addresses(now)
        assert gcs in addrs and len(addrs) <= 1 + 4
        if now - last_real <= 2.0:
            assert real in addrs
