"""The wire codec of docs/protocol.md: round trips, limits, and every malformed
payload rejected as a MessageError naming the message and the field."""

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleetctl.core.messages import (
    MAX_MESSAGE_BYTES, MAX_SECTORS, MAX_VEHICLES, TYPE_FORMATION, DecodeOnce, FormationCommand, MessageError, PilotOrder, PilotReport, ScanMessage,
    VehicleState, decode, encode_formation, encode_order, encode_report, encode_scan, encode_vehicle_state,
)
from fleetctl.core.pilot import SubFleetOrder, SubFleetReport

fin = st.floats(-1e5, 1e5, allow_nan=False)
ids = st.integers(0, MAX_VEHICLES - 1)
seqs = st.integers(0, 2**32 - 1)
stamps = st.floats(0, 1e9)
# names are NUL-padded on the wire; lone surrogates have no UTF-8 (refused: test below)
names = st.text(st.characters(blacklist_characters="\0", blacklist_categories=("Cs",)), max_size=4)  # 4 code points of up to 4 bytes: within the 16-byte name
HEADER = 22  # magic 2, version 1, type 1, sender 2, epoch 4, seq 4, stamp 8


@given(ids, seqs, stamps, fin, fin, st.floats(-6, 6), st.floats(-50, 50), st.floats(-50, 50), ids, st.integers(0, 4), seqs)
def test_vehicle_state_round_trip(sender, seq, stamp, x, y, th, v, w, leader, health, epoch):
    m = VehicleState(sender, seq, stamp, x, y, th, v, w, leader, health, epoch)
    assert decode(encode_vehicle_state(m)) == m


@given(ids, seqs, stamps, ids, ids, fin, fin, st.floats(-10, 10), st.floats(-10, 10), names, st.booleans(), ids, stamps, seqs, st.booleans())
def test_formation_round_trip(sender, seq, stamp, vehicle, leader, lx, ly, rx, ry, name, moving, successor, mission_t, epoch, held):
    m = FormationCommand(sender, seq, stamp, vehicle, leader, lx, ly, rx, ry, name, moving, successor, mission_t, epoch, held)
    assert decode(encode_formation(m)) == m


@given(ids, stamps, st.lists(st.one_of(st.just(math.nan), st.floats(0.5, 60.0, width=32)), max_size=80))
def test_scan_round_trip_keeps_no_return_as_nan(sender, stamp, ranges):
    m = ScanMessage(sender, 1, stamp, -math.pi, math.radians(5), 0.5, 60.0, tuple(ranges))
    out = decode(encode_scan(m))
    assert out._replace(ranges_m=()) == m._replace(ranges_m=())
    assert [math.isnan(r) for r in out.ranges_m] == [math.isnan(r) for r in ranges]
    assert [r for r in out.ranges_m if not math.isnan(r)] == [r for r in ranges if not math.isnan(r)]


pos = st.floats(0, 1e3)


@given(ids, stamps, ids, names, pos, st.sampled_from([None, "left", "right"]), pos, pos, fin, fin, pos)
def test_order_round_trip(sender, stamp, vehicle, name, spacing, side, w_l, w_r, n_pref, gap, fit):
    m = PilotOrder(sender, 3, stamp, vehicle, SubFleetOrder(name, spacing, side, w_l, w_r, n_pref, gap, fit), 7)
    assert decode(encode_order(m)) == m


def test_a_name_with_no_utf8_is_refused_naming_the_field():
    order = PilotOrder(0, 3, 1.0, 1, SubFleetOrder("\ud800", 1.0, None, 1.0, 1.0, 0.0, 0.0, 3.0), 7)
    with pytest.raises(MessageError, match="formation"):
        encode_order(order)


@given(ids, stamps, st.lists(fin, min_size=9, max_size=9), st.booleans())
def test_report_round_trip(sender, stamp, values, obstacle):
    m = PilotReport(sender, 1, stamp, SubFleetReport(values[0], values[1], obstacle, *values[2:]))
    assert decode(encode_report(m)) == m


def test_report_keeps_unknowns_as_nan_and_refuses_infinity():
    unknown = SubFleetReport(math.nan, math.nan, False, 1.0, math.nan, math.nan, math.nan, math.nan)
    out = decode(encode_report(PilotReport(2, 1, 1.0, unknown))).report
    assert math.isnan(out.n_lo) and out.n == 1.0 and not out.obstacle_ahead
    with pytest.raises(MessageError, match="PilotReport.alpha_l"):
        decode(encode_report(PilotReport(2, 1, 1.0, unknown._replace(alpha_l=math.inf))))


def test_order_refuses_negative_footprints_and_unknown_sides():
    good = SubFleetOrder("split", 5.0, "left", 1.0, 1.0, 0.0, 0.0, 3.0)
    with pytest.raises(MessageError, match="PilotOrder.w_l"):
        decode(encode_order(PilotOrder(0, 1, 1.0, 3, good._replace(w_l=-1.0))))
    with pytest.raises(MessageError, match="PilotOrder.fit_m"):
        decode(encode_order(PilotOrder(0, 1, 1.0, 3, good._replace(fit_m=-0.5))))
    payload = encode_order(PilotOrder(0, 1, 1.0, 3, good))
    with pytest.raises(MessageError, match="PilotOrder.side"):
        decode(payload[:22 + 18] + bytes([7]) + payload[22 + 19:])


def test_the_payload_limit_admits_the_largest_message():
    biggest = encode_scan(ScanMessage(1, 1, 1.0, 0.0, 0.001, 0.0, 10.0, (5.0,) * MAX_SECTORS))
    assert len(biggest) == MAX_MESSAGE_BYTES
    assert decode(biggest).ranges_m[0] == 5.0
    with pytest.raises(MessageError, match="ranges_m"):
        encode_scan(ScanMessage(1, 1, 1.0, 0.0, 0.001, 0.0, 10.0, (5.0,) * (MAX_SECTORS + 1)))
    with pytest.raises(MessageError, match="Header.length"):
        decode(biggest + b"\0")


@given(st.binary(max_size=400))
def test_random_bytes_never_escape_as_anything_but_message_error(data):
    try:
        decode(data)
    except MessageError:
        pass


GOOD = [
    encode_vehicle_state(VehicleState(0, 1, 2.0, 1, 2, 0.1, 1, 0)),
    encode_formation(FormationCommand(0, 1, 2.0, 3, 0, 0.0, -5.0)),
    encode_scan(ScanMessage(0, 1, 2.0, -math.pi, 0.1, 0.5, 60.0, (1.0, math.nan))),
    encode_order(PilotOrder(0, 1, 2.0, 3, SubFleetOrder("split", 5.0, "left", 1.0, 1.0, 0.0, 0.0, 3.0))),
    encode_report(PilotReport(3, 1, 2.0, SubFleetReport(0.0, 5.0, True, 1.0, 1.0, 0.0, 0.0, 1.0))),
]


@pytest.mark.parametrize("good", GOOD)
@given(data=st.data())
def test_truncated_and_padded_frames_are_rejected_naming_length(good, data):
    cut = data.draw(st.integers(0, len(good) - 1))
    with pytest.raises(MessageError, match="length|ranges_m"):
        decode(good[:cut])
    with pytest.raises(MessageError, match="length|ranges_m"):
        decode(good + b"\0" * data.draw(st.integers(1, 8)))


@pytest.mark.parametrize("field_index,name", [(0, "x"), (1, "y"), (3, "v")])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e300])
def test_non_finite_and_absurd_fields_name_the_field(field_index, name, bad):
    good = GOOD[0]
    values = list(struct.unpack_from("<5d", good, HEADER))
    values[field_index] = bad
    payload = good[:HEADER] + struct.pack("<5d", *values) + good[HEADER + 40:]
    with pytest.raises(MessageError, match=f"VehicleState.{name}"):
        decode(payload)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -1e13])
def test_bad_stamp_is_named(bad):
    payload = GOOD[3][:14] + struct.pack("<d", bad) + GOOD[3][HEADER:]
    with pytest.raises(MessageError, match="PilotOrder.stamp_s"):
        decode(payload)


def test_wrong_magic_version_type_sender_and_health():
    good = GOOD[0]
    with pytest.raises(MessageError, match="magic"):
        decode(b"XX" + good[2:])
    with pytest.raises(MessageError, match="version"):
        decode(good[:2] + bytes([1]) + good[3:])  # the previous protocol version is refused, not misread
    with pytest.raises(MessageError, match="type"):
        decode(good[:3] + bytes([77]) + good[4:])
    with pytest.raises(MessageError, match="VehicleState.sender"):
        decode(good[:4] + struct.pack("<H", MAX_VEHICLES) + good[6:])
    with pytest.raises(MessageError, match="VehicleState.health"):
        decode(good[:-1] + bytes([9]))
    with pytest.raises(MessageError, match="VehicleState.leader"):
        decode(good[:-3] + struct.pack("<H", MAX_VEHICLES) + good[-1:])
    # a state's length under another type's header is that type's wrong length, not a state
    with pytest.raises(MessageError, match="FormationCommand.length"):
        decode(good[:3] + bytes([TYPE_FORMATION]) + good[4:])


def test_scan_ranges_outside_the_limits_are_named():
    good = encode_scan(ScanMessage(0, 1, 2.0, 0.0, 0.1, 0.5, 60.0, (1.0, 2.0)))
    bad = good[:-4] + struct.pack("<f", 75.0)
    with pytest.raises(MessageError, match=r"ranges_m\[1\]"):
        decode(bad)


def test_formation_name_limits():
    with pytest.raises(MessageError, match="formation"):
        encode_formation(FormationCommand(0, 1, 1.0, 1, 0, 0.0, 0.0, formation="x" * 17))
    with pytest.raises(MessageError, match="NUL"):  # it would not survive the NUL padding
        encode_order(PilotOrder(0, 1, 1.0, 3, SubFleetOrder("a\0", 5.0, None, 1.0, 1.0, 0.0, 0.0, 3.0)))
    good = GOOD[1]
    tail = 1 + 2 + 8  # flags, successor, mission_t_s after the name
    with pytest.raises(MessageError, match="formation"):
        decode(good[:-16 - tail] + b"\xff" * 16 + good[-tail:])
    with pytest.raises(MessageError, match="flags"):
        decode(good[:-tail] + bytes([0x80]) + good[-tail + 1:])


@given(st.lists(st.binary(max_size=80), max_size=20), ids, seqs, stamps, fin, fin)
def test_decode_once_is_decode(junk, sender, seq, stamp, x, y):
    """The lockstep bus's shared decoder: decode's result, or decode's error, for every payload, every time."""
    good = encode_vehicle_state(VehicleState(sender, seq, stamp, x, y, 0.1, 1.0, 0.0))
    once = DecodeOnce(capacity=3)
    for payload in [good, *junk, good, bytearray(good), *junk]:
        try:
            expected = decode(payload)
        except MessageError as exc:
            with pytest.raises(MessageError) as caught:
                once(payload)
            assert str(caught.value) == str(exc)
        else:
            assert once(payload) == expected


def test_decode_once_hands_every_subscriber_the_same_message():
    payload = encode_vehicle_state(VehicleState(1, 2, 3.0, 4.0, 5.0, 0.0, 1.0, 0.0))
    once = DecodeOnce()
    assert once(payload) is once(bytes(bytearray(payload)))  # equal bytes, another object: one decode


def test_stamp_field_is_every_messages_stamp():
    """Hot-path readers take sender and stamp_s by position (messages.STAMP_FIELD; sender first)."""
    from fleetctl.core.messages import STAMP_FIELD

    for cls in (VehicleState, FormationCommand, ScanMessage, PilotOrder, PilotReport):
        assert cls._fields[STAMP_FIELD] == "stamp_s" and cls._fields[0] == "sender", cls
    assert VehicleState._fields[3:8] == ("x", "y", "theta", "v", "w") and len(VehicleState._fields) == 11  # VehicleNode._fleet_view
