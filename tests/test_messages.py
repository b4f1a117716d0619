import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleetctl.core.messages import (
    FormationCommand, LeaderState, MessageError, Slot, decode, encode_formation, encode_leader_state,
)

fin = st.floats(-1e5, 1e5, allow_nan=False)


@given(st.integers(0, 65535), st.integers(0, 2**32 - 1), st.floats(0, 1e9), fin, fin, st.floats(-6, 6), st.floats(-50, 50), st.floats(-50, 50))
def test_leader_state_round_trip(sender, seq, stamp, x, y, th, v, w):
    m = LeaderState(sender, seq, stamp, x, y, th, v, w)
    assert decode(encode_leader_state(m)) == m


@given(st.lists(st.tuples(fin, fin, st.floats(-10, 10), st.floats(-10, 10)), max_size=20), st.text(max_size=5))
def test_formation_round_trip(slots, name):
    m = FormationCommand(3, 9, 12.5, 0, name, tuple(Slot(i + 1, *s) for i, s in enumerate(slots)))
    assert decode(encode_formation(m)) == m


@given(st.binary(max_size=200))
def test_random_bytes_never_escape_as_anything_but_message_error(data):
    try:
        decode(data)
    except MessageError:
        pass


@given(st.data())
def test_truncated_frames_are_rejected_naming_length(data):
    payload = encode_leader_state(LeaderState(0, 1, 2.0, 1, 2, 0.1, 1, 0))
    cut = data.draw(st.integers(0, len(payload) - 1))
    with pytest.raises(MessageError, match="length"):
        decode(payload[:cut])


@pytest.mark.parametrize("field_index,name", [(1, "x"), (2, "y"), (4, "v")])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e300])
def test_non_finite_and_absurd_fields_name_the_field(field_index, name, bad):
    good = encode_leader_state(LeaderState(0, 1, 2.0, 1, 2, 0.1, 1, 0))
    values = list(struct.unpack_from("<6d", good, 10))
    values[field_index] = bad
    payload = good[:10] + struct.pack("<6d", *values)
    with pytest.raises(MessageError, match=f"LeaderState.{name}"):
        decode(payload)


def test_wrong_magic_version_type():
    good = encode_leader_state(LeaderState(0, 1, 2.0, 1, 2, 0.1, 1, 0))
    with pytest.raises(MessageError, match="magic"):
        decode(b"XX" + good[2:])
    with pytest.raises(MessageError, match="version"):
        decode(good[:2] + bytes([99]) + good[3:])
    with pytest.raises(MessageError, match="type"):
        decode(good[:3] + bytes([77]) + good[4:])


def test_duplicate_follower_in_formation_rejected():
    m = FormationCommand(0, 1, 1.0, 0, "base", (Slot(1, 0, 5), Slot(1, 0, -5)))
    with pytest.raises(MessageError, match="duplicate"):
        decode(encode_formation(m))
