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


_INTEGERS = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1),
             "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1),
             "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
             "uint64_t": (0, 2**64 - 1)}


def _value(kind: str, length: int):
    """A field's values, zero often (MAVLink 2 cuts a payload's trailing zeros)."""
    if kind == "char":
        return st.binary(max_size=length)
    one = _floats if kind == "float" else st.just(0.0) | st.floats(allow_nan=False) \
        if kind == "double" else st.just(0) | st.integers(*_INTEGERS[kind])
    return st.lists(one, min_size=length, max_size=length) if length else one


@settings(max_examples=1500, deadline=None)
@given(cls=st.sampled_from(pr.LEAN), data=st.data(), seq=st.integers(0, 255),
       sysid=st.integers(0, 255), compid=st.integers(0, 255))
def test_lean_messages_pack_byte_for_byte_as_pymavlink_does(cls, data, seq, sysid, compid):
    """Each message framed by protocol.Lean: pymavlink's own bytes, and the header, buffer,
    payload and CRC pymavlink's ``_pack`` leaves on the message; decoded back, the values
    sent. (DEBUG_FLOAT_ARRAY's id, 350, exists only in MAVLink 2.)"""
    stock_cls = cls.__mro__[2]
    kinds = dict(zip(stock_cls.fieldnames, stock_cls.fieldtypes))
    lengths = dict(zip(stock_cls.ordered_fieldnames, stock_cls.array_lengths))  # wire order
    args = [data.draw(_value(kinds[name], lengths[name])) for name in stock_cls.fieldnames]
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    ours, stock = cls(*args), stock_cls(*args)
    assert ours.pack(mav) == stock.pack(mav)
    assert _attributes(ours) == _attributes(stock)
    (back,) = pr.Endpoint(9).receive(ours.pack(mav))
    assert type(back) is stock_cls and back.get_seq() == seq
    assert bytes(back.pack(mav)) == bytes(stock.pack(mav))


def _frame(msg_id: int, payload: bytes, seq: int, sysid: int, compid: int,
           signed: bool, crc_delta: int) -> bytes:
    """A MAVLink 2 frame of ``payload`` as any sender would frame it, CRC by pymavlink's
    own x25crc (off by ``crc_delta``); signed: a signature block (of no key: the
    endpoint decodes after Signing has checked, or without it)."""
    cls = mavlink.mavlink_map[msg_id]
    header = bytes([0xFD, len(payload), pr.mavlink.MAVLINK_IFLAG_SIGNED if signed else 0, 0,
                    seq, sysid, compid, msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16])
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([cls.crc_extra]))
    crc = (crc.crc + crc_delta) & 0xFFFF
    return header + payload + crc.to_bytes(2, "little") + (bytes(range(13)) if signed else b"")


def _decoded_as_pymavlink(frame: bytes, decode):
    """(``decode``'s message, pymavlink's MAVLink.decode's) of one frame; None where
    pymavlink raises, once ``decode`` has raised too, for the same counted reason."""
    try:
        expected = mavlink.MAVLink(None, srcSystem=250, srcComponent=1).decode(bytearray(frame))
    except mavlink.MAVError as exc:
        with pytest.raises(mavlink.MAVError) as raised:
            decode(frame, mavlink.MAVLink(None, 250, 1))
        assert pr._reason(str(raised.value)) == pr._reason(str(exc))
        return None
    return decode(frame, mavlink.MAVLink(None, 250, 1)), expected


def _attributes(message):
    """Everything a decoded message holds, NaN equal to NaN (by repr)."""
    state = dict(vars(message))
    state["_header"] = vars(state["_header"])
    return repr(sorted(state.items()))


@settings(max_examples=3000, deadline=None)
@given(msg_id=st.sampled_from(sorted(mavlink.mavlink_map)), data=st.data(),
       seq=st.integers(0, 255), sysid=st.integers(0, 255), compid=st.integers(0, 255),
       signed=st.booleans(), crc_delta=st.sampled_from([0, 0, 0, 1, 0x100]))
def test_the_endpoint_decodes_every_message_as_pymavlink_does(msg_id, data, seq, sysid, compid,
                                                             signed, crc_delta):
    """protocol.decode (the precomputed layouts) against pymavlink's MAVLink.decode, for
    every message id of common.xml: any payload (cut short, whole, or longer, as a newer
    dialect sends), signed or not, a CRC right or wrong. The same message, attribute for
    attribute, or the same error."""
    size = mavlink.mavlink_map[msg_id].unpacker.size
    payload = data.draw(st.binary(min_size=0, max_size=min(255, size + 8)))
    frame = _frame(msg_id, payload, seq, sysid, compid, signed, crc_delta)
    both = _decoded_as_pymavlink(frame, pr.decode)
    if both is None:
        return
    got, expected = both
    assert type(got) is type(expected) and _attributes(got) == _attributes(expected)


def test_the_endpoint_decodes_every_message_of_common_xml_once_with_values():
    """Each message type once, with every byte of its payload set (no trailing zero cut,
    every string and array full), through Endpoint.receive: what pymavlink decodes."""
    endpoint = pr.Endpoint(250)
    for msg_id, cls in sorted(mavlink.mavlink_map.items()):
        payload = bytes((7 * k + msg_id) % 251 + 1 for k in range(cls.unpacker.size))
        frame = _frame(msg_id, payload, 9, 3, 1, False, 0)
        expected = mavlink.MAVLink(None, 250, 1).decode(bytearray(frame))
        (got,) = endpoint.receive(frame)
        assert _attributes(got) == _attributes(expected), cls.msgname
    assert endpoint.received == len(mavlink.mavlink_map) and not endpoint.drops


_CHAOS_FIELDS = ("time_usec", "array_id", "data")


@settings(max_examples=1500, deadline=None)
@given(payload=st.binary(min_size=0, max_size=260), seq=st.integers(0, 255),
       sysid=st.integers(0, 255), compid=st.integers(0, 255), signed=st.booleans(),
       crc_delta=st.sampled_from([0, 0, 0, 1, 0x100]))
def test_a_chaos_link_reads_a_chaos_frame_as_pymavlink_decodes_it(payload, seq, sysid, compid,
                                                                  signed, crc_delta):
    """protocol.decode_lean against pymavlink's MAVLink.decode for DEBUG_FLOAT_ARRAY: any
    payload (cut short, whole, longer), signed or not, a CRC right or wrong. The same
    fields and ids (the name as bytes, pymavlink's as ASCII text; the floats as a
    tuple), or the same error."""
    msg_id = mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY
    frame = _frame(msg_id, payload, seq, sysid, compid, signed, crc_delta)
    both = _decoded_as_pymavlink(frame, pr.decode_lean)
    if both is None:
        return
    got, expected = both
    assert type(got) is pr.Chaos
    assert repr([getattr(got, f) for f in _CHAOS_FIELDS]) == \
        repr([getattr(expected, f) if f != "data" else tuple(expected.data)
              for f in _CHAOS_FIELDS])  # (by repr: NaN equal to NaN)
    assert got.name.decode("ascii", "replace") == expected.name  # (pymavlink's: text)
    ours = (pr.TX, pr.RX, pr.PROBE, pr.BYE)
    assert (pr.chaos_name(got) in ours) == (pr.chaos_name(expected) in ours)
    assert pr.chaos_name(got) == pr.chaos_name(expected) or pr.chaos_name(got) not in ours
    assert (got.get_type(), got.get_srcSystem(), got.get_srcComponent(), got.get_seq()) == \
        (expected.get_type(), expected.get_srcSystem(), expected.get_srcComponent(),
         expected.get_seq())


def test_a_chaos_link_reads_other_frames_as_every_link_does():
    """A lean endpoint: a chaos frame is a Chaos tuple, any other message pymavlink's."""
    lean, plain = pr.Endpoint(250, lean=True), pr.Endpoint(250)
    sender = pr.Endpoint(3, 191)
    datagrams = [sender.encode(_heartbeat()), sender.encode(pr.chaos_tx(2, 1.25, 3.5, 0.7))]
    got = [m for d in datagrams for m in lean.receive(d)]
    assert type(got[0]) is mavlink.MAVLink_heartbeat_message and type(got[1]) is pr.Chaos
    assert [type(m) for d in datagrams for m in plain.receive(d)] == \
        [mavlink.MAVLink_heartbeat_message, mavlink.MAVLink_debug_float_array_message]
    assert lean.received == 2 and not lean.drops
    corrupt = bytearray(datagrams[1])
    corrupt[12] ^= 0xFF
    assert lean.receive(bytes(corrupt)) == [] and lean.drops == {"bad_crc": 1}


@settings(max_examples=500, deadline=None)
@given(name=st.sampled_from([pr.TX, pr.RX, pr.PROBE, pr.BYE]), agent=st.integers(0, 2**16 - 1),
       time_usec=st.integers(0, 2**64 - 1), values=st.lists(_floats, max_size=pr.FLOATS),
       seq=st.integers(0, 255), sysid=st.integers(1, 255), compid=st.integers(0, 255),
       signed=st.booleans())
def test_a_chaos_frame_is_encoded_byte_for_byte_as_its_message_is(name, agent, time_usec,
                                                                  values, seq, sysid, compid,
                                                                  signed):
    """Endpoint.encode_chaos against Endpoint.encode of the ChaosArray message: the same
    bytes, signed or not, and the same sequence after."""
    key = bytes(range(32)) if signed else None

    def endpoint():
        e = pr.Endpoint(sysid, compid, signing=pr.signing_for(key, 3, lambda: 1.8e9))
        e.sequence = seq
        return e

    lean, plain = endpoint(), endpoint()
    data = values + [0.0] * (pr.FLOATS - len(values))
    assert lean.encode_chaos(name, agent, time_usec, values) == \
        plain.encode(pr.ChaosArray(time_usec, name, agent, data))
    assert (lean.sequence, lean.sent) == (plain.sequence, plain.sent) == ((seq + 1) % 256, 1)


@pytest.mark.parametrize("before, now, expected", [
    (60_000, 100, True),            # back to its boot: rebooted
    (60_000, 59_900, False),        # a datagram overtaken by a newer one
    (60_000, 58_999, True),         # back by more than a second
    (60_000, 61_000, False),        # forward
    (2**32 - 50, 30, False),        # uint32 wrapping after 49.7 days
])
def test_a_reboot_is_time_boot_ms_going_back_by_more_than_a_second(before, now, expected):
    assert pr.rebooted(before, now) is expected
