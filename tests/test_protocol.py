"""The sans-I/O MAVLink endpoint: one datagram at a time, every bad byte counted."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from chaoslink import protocol as pr


def _heartbeat():
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                             0, 0, 0, 3)


def test_chaos_messages_round_trip_with_their_documented_layout():
    a, b = pr.Endpoint(1, 191), pr.Endpoint(250, 1)
    sigma = np.array([0.5, 0.25, 0.125])
    tx = b.receive(a.encode(pr.chaos_tx(2, 1.25, 3.5, 0.7, sigma_valid=False)))
    rx = a.receive(b.encode(pr.chaos_rx(2, 1.25, -0.75, sigma, np.array([0.1, 0.2, 0.3]))))
    (tx,), (rx,) = tx, rx
    assert pr.is_chaos(tx, pr.TX) and not pr.is_chaos(tx, pr.RX) and pr.is_chaos(rx, pr.RX)
    assert tx.array_id == 2 and tx.time_usec == 1_250_000 and tx.get_srcSystem() == 1
    assert tx.get_srcComponent() == 191
    assert list(tx.data[:3]) == [3.5, np.float32(0.7), 0.0]
    assert rx.data[0] == -0.75 and list(rx.data[1:4]) == [0.5, 0.25, 0.125]
    assert np.allclose(rx.data[4:7], [0.1, 0.2, 0.3])


def test_each_endpoint_numbers_its_own_link():
    a, b = pr.Endpoint(1), pr.Endpoint(2)
    seqs_a = [a.encode(_heartbeat())[4] for _ in range(300)]
    seqs_b = [b.encode(_heartbeat())[4] for _ in range(3)]
    assert seqs_a[:3] == [0, 1, 2] and seqs_a[256] == 0 and seqs_a[299] == 43
    assert seqs_b == [0, 1, 2] and a.sent == 300


def test_a_truncated_datagram_does_not_eat_the_next_one():
    sender, receiver = pr.Endpoint(1), pr.Endpoint(2)
    good = sender.encode(_heartbeat())
    assert receiver.receive(good[:7]) == []
    (message,) = receiver.receive(sender.encode(_heartbeat()))
    assert message.get_type() == "HEARTBEAT"
    assert receiver.drops["truncated"] == 1 and receiver.received == 1


def test_bad_datagrams_are_counted_by_reason():
    sender, receiver = pr.Endpoint(1), pr.Endpoint(2)
    frame = bytearray(sender.encode(_heartbeat()))
    frame[-1] ^= 0xFF
    assert receiver.receive(bytes(frame)) == []
    assert receiver.receive(b"\x00" * 40) == []
    assert receiver.receive(b"\xfd" * (pr.MAX_DATAGRAM + 1)) == []
    unknown = bytearray(sender.encode(_heartbeat()))
    unknown[7:10] = (60_000).to_bytes(3, "little")
    assert receiver.receive(bytes(unknown)) == []
    assert receiver.drops["bad_crc"] >= 1 and receiver.drops["oversized"] == 1
    assert receiver.drops["unknown_id"] == 1
    assert sum(receiver.drops.values()) >= 4 and receiver.received == 0
    (ok,) = receiver.receive(sender.encode(_heartbeat()))
    assert ok.get_type() == "HEARTBEAT"


def test_mavlink1_frames_are_decoded_and_counted():
    v1 = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    data = _heartbeat().pack(v1, force_mavlink1=True)
    receiver = pr.Endpoint(2)
    (message,) = receiver.receive(bytes(data))
    assert message.get_srcSystem() == 7 and receiver.mavlink1 == 1


def test_several_frames_in_one_datagram_and_a_stream_cut_anywhere():
    sender = pr.Endpoint(1)
    frames = [sender.encode(_heartbeat()) for _ in range(3)]
    assert len(pr.Endpoint(2).receive(b"".join(frames))) == 3
    stream = b"junk" + b"".join(frames)
    whole, rest = pr.split_frames(stream[:30])
    more, rest = pr.split_frames(rest + stream[30:])
    assert whole + more == frames and rest == b""


def test_non_finite_payloads_are_recognised():
    a = pr.Endpoint(1)
    (good,) = pr.Endpoint(2).receive(a.encode(pr.chaos_tx(0, 0.0, 1.0, 1.0)))
    (bad,) = pr.Endpoint(2).receive(a.encode(pr.chaos_tx(0, 0.0, math.nan, 1.0)))
    assert pr.finite_values(good, 2) and not pr.finite_values(bad, 2)


def _each_within(values, limit):
    return all(math.isfinite(v) and abs(v) <= limit for v in values)


@pytest.mark.parametrize("values, limit, expected", [
    ([1.0, -2.0], 1e6, True), ([], 1e6, True), ([-0.0], 0.0, True),
    ([1.0, math.nan], 1e6, False), ([math.inf, 1.0], 1e6, False),
    ([math.inf], math.inf, False), ([-math.inf, 1.0], math.inf, False),
    ([math.nan], math.inf, False),
    ([6e5, 6e5], 1e6, True),  # the magnitudes' sum is beyond the limit, no value is
    ([6e5, 1.1e6], 1e6, False),
    ([1e308, 1e308], math.inf, True),  # their sum overflows to inf; both are finite
    ([1e308, 1e308, math.nan], math.inf, False),
])
def test_within_limit_takes_every_value_one_by_one(values, limit, expected):
    assert pr.within_limit(values, limit) is expected == _each_within(values, limit)


@settings(max_examples=500, deadline=None)
@given(values=st.lists(st.floats() | st.integers(-10**6, 10**6), max_size=60),
       limit=st.sampled_from([0.0, 1.0, 1e4, 1e6, 1e38, math.inf]))
def test_within_limit_is_its_definition(values, limit):
    """The fast path (the magnitudes' sum) answers as the value-by-value test does."""
    assert pr.within_limit(values, limit) == _each_within(values, limit)


_floats = st.floats(width=32, allow_nan=False) | st.just(0.0)


@settings(max_examples=300, deadline=None)
@given(data=st.lists(_floats, min_size=58, max_size=58), used=st.integers(0, 58),
       seq=st.integers(0, 255), array_id=st.integers(0, 65535))
def test_chaos_arrays_pack_byte_for_byte_as_pymavlink_does(data, used, seq, array_id):
    """The faster trailing-zero cut gives pymavlink's own bytes (DEBUG_FLOAT_ARRAY's id,
    350, exists only in MAVLink 2)."""
    data = data[:used] + [0.0] * (58 - used)  # unused slots are zero, as on the wire
    mav = mavlink.MAVLink(None, srcSystem=3, srcComponent=191)
    ours = pr.ChaosArray(123_456, pr.TX, array_id, data)
    stock = mavlink.MAVLink_debug_float_array_message(123_456, pr.TX, array_id, data)
    mav.seq = seq
    got = ours.pack(mav)
    assert got == stock.pack(mav)
    (back,) = pr.Endpoint(9).receive(ours.pack(mav))
    assert list(back.data) == list(np.float32(data))
