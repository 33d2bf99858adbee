"""A sans-I/O MAVLink 2 endpoint on pymavlink's generated codec, and the chaos messages.

Bytes in, messages out; messages in, bytes out — no socket here (the services and
the agent's transport own those). pymavlink's quirks are wrapped once:

* its parser is a byte stream, so a truncated datagram would swallow the start of the
  next one: every datagram is cut into frames by their length fields and each frame
  decoded on its own, as ``MAVLink.decode`` does it (length, CRC);
* what ``decode`` rejects, and what is left over, becomes a counted drop by reason;
* its generic ``decode`` and ``_pack`` cost more than everything else a message goes
  through: :func:`decode` gives what ``decode`` gives from tables worked out once per
  message type, and :class:`Lean` frames the messages of every period as ``_pack``
  frames them, byte for byte (both checked against pymavlink for every message);
* only ``send()`` advances the sequence number, and we never call ``send()``: each
  :class:`Endpoint` keeps the sequence of its own link;
* signing (MAVLink 2, a shared 32-byte key): pymavlink signs what we send, but its
  checks of what comes in have two gaps — it stores a packet's timestamp *before* it
  verifies the signature (one forged packet stamped far ahead locks the real sender of
  that stream out), and it hands a packet whose signature fails to the
  allow-unsigned callback as if it carried none. :class:`Signing` checks every frame
  itself before pymavlink sees it: signature first, then the stream's timestamp; nothing
  unsigned passes. Drops are counted by reason (``unsigned``, ``bad_signature``,
  ``replayed``, ``stale_timestamp``, ``future_timestamp``).

The chaos exchange uses DEBUG_FLOAT_ARRAY from common.xml (ArduPilot forwards it
between its ports; private dialects get dropped by routers):

    name "CL_TX"  agent → medium   array_id = agent index, time_usec = sample time (µs)
                  data[0] = H(x_i), data[1] = σ_i, data[2] = flags (bit 0: σ valid)
    name "CL_RX"  medium → agent   array_id = agent index, time_usec = sample time (µs)
                  data[0] = r_i, data[1 : 1+N] = relayed σ_j, data[1+N : 1+2N] = φ_ij
    name "CL_PROBE" agent → medium → agent (echoed): array_id = agent index, time_usec =
                  a nonce, data = a pattern filling all 58 floats (a preflight proves the
                  path carries the chaos message whole, both ways)
"""

from __future__ import annotations

import collections
import hashlib
import hmac
import math
import operator
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from .errors import ChaoslinkError, ScenarioError

TX, RX, PROBE, BYE = b"CL_TX", b"CL_RX", b"CL_PROBE", b"CL_BYE"
FLOATS = 58  # DEBUG_FLOAT_ARRAY data length
MAX_DATAGRAM = 2048

Message = mavlink.MAVLink_message


def _reason(text: str) -> str:
    text = text.lower()
    if "crc" in text:
        return "bad_crc"
    if "unknown" in text and "id" in text:
        return "unknown_id"
    if "prefix" in text:
        return "garbage"
    if "signature" in text or "sign" in text:
        return "bad_signature"
    return "malformed"


EPOCH_2015 = 1_420_070_400  # MAVLink signing timestamps: 10 µs units since 2015-01-01 UTC
KEY_BYTES = 32
SIGNATURE_BLOCK = 13        # link id, 48-bit timestamp, 48-bit signature


class SigningError(ChaoslinkError):
    """A signing key that cannot be used (the message says why and what to do)."""


def load_key(path: str | Path) -> bytes:
    """A 32-byte signing secret from a file: the raw bytes, or 64 hex digits."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SigningError(f"signing key {path}: no such file (fix: chaoslink keygen "
                        f"{path})") from None
    except OSError as exc:
        raise SigningError(f"signing key {path}: {exc.strerror}") from None
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningError(f"signing key {path}: {len(data)} bytes; a MAVLink 2 signing key is a "
                    "32-byte secret, raw or as 64 hex digits (fix: chaoslink keygen FILE)")


@dataclass
class Signing:
    """MAVLink 2 signing of one link: ``key`` shared by everyone on it, this end's
    ``link_id``, and a wall clock (UNIX seconds; injected: the core reads no clock)."""

    key: bytes
    link_id: int
    clock: Callable[[], float]
    window: float = 60.0  # s: a new stream's first timestamp this close to our clock
    streams: dict = field(default_factory=dict)  # (link id, sysid, compid) → last timestamp

    def __post_init__(self) -> None:
        if len(self.key) != KEY_BYTES:
            raise SigningError(f"a signing key is {KEY_BYTES} bytes, got {len(self.key)}")

    def now(self) -> int:
        return int((self.clock() - EPOCH_2015) * 1e5)

    def check(self, frame: bytes) -> str | None:
        """Why ``frame`` must be dropped, or None: signature first, then the timestamp
        (a frame that fails its signature changes nothing)."""
        if frame[0] != 0xFD or not frame[2] & mavlink.MAVLINK_IFLAG_SIGNED or \
                len(frame) < 12 + SIGNATURE_BLOCK:
            return "unsigned"
        expected = hashlib.sha256(self.key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, frame[-6:]):
            return "bad_signature"  # a wrong key, a forgery or tampering: never "unsigned"
        stream = (frame[-13], frame[5], frame[6])
        stamp = int.from_bytes(frame[-12:-6], "little")
        last = self.streams.get(stream)
        if last is not None and stamp <= last:
            return "replayed"
        now, window = self.now(), int(self.window * 1e5)
        if last is None and stamp < now - window:
            return "stale_timestamp"
        if stamp > now + window:
            return "future_timestamp"  # a key holder's clock far ahead: refused
        self.streams[stream] = stamp
        return None


def signing_for(key: bytes | None, link_id: int,
                clock: Callable[[], float] | None) -> Signing | None:
    """The Signing of one link, or None without a key."""
    if key is None:
        return None
    if clock is None:
        raise SigningError("signing needs a wall clock (UNIX seconds) for its timestamps")
    return Signing(key, link_id, clock)


@dataclass
class Endpoint:
    """One end of one MAVLink link: decodes datagrams, encodes messages with its own seq;
    with ``signing``, signs what it sends and drops what is not signed with the key."""

    system_id: int
    component_id: int = 1
    sequence: int = 0
    received: int = 0
    sent: int = 0
    mavlink1: int = 0
    drops: collections.Counter = field(default_factory=collections.Counter)
    signing: Signing | None = None
    lean: bool = False  # a chaos link: chaos frames read as Chaos tuples (decode_lean)

    def __post_init__(self) -> None:
        self._decode = decode_lean if self.lean else decode
        self._encoder = mavlink.MAVLink(None, srcSystem=self.system_id,
                                        srcComponent=self.component_id)
        self._decoder = mavlink.MAVLink(None, srcSystem=self.system_id,
                                        srcComponent=self.component_id)
        if self.signing is not None:  # pymavlink signs; checks are ours (Signing.check)
            sign = self._encoder.signing
            sign.secret_key, sign.link_id, sign.sign_outgoing = \
                self.signing.key, self.signing.link_id, True

    def receive(self, datagram: bytes) -> list[Message]:
        """Every message of one datagram; anything else is a counted drop.

        The datagram is cut into frames by their length fields and each frame is
        decoded on its own (:func:`decode`: header, length, CRC; signatures by
        :class:`Signing` first): what is cut short or corrupt never reaches into the
        next datagram.
        """
        out = []
        # (the usual datagram, one whole frame, as it is: frames_of would find the same)
        frames = (datagram,) if _whole_frame(datagram) else frames_of(datagram, self.drops)
        for frame in frames:
            if self.signing is not None:
                reason = self.signing.check(frame)
                if reason is not None:
                    self.drops[reason] += 1
                    continue
            try:
                message = self._decode(frame, self._decoder)
            except mavlink.MAVError as exc:
                self.drops[_reason(str(exc))] += 1
                continue
            except Exception:  # noqa: BLE001  pymavlink raises bare errors on some payloads
                self.drops["malformed"] += 1
                continue
            if isinstance(message, mavlink.MAVLink_unknown):  # an id outside common.xml
                self.drops["unknown_id"] += 1
                continue
            if frame[0] == 0xFE:
                self.mavlink1 += 1
            out.append(message)
        self.received += len(out)
        return out

    def encode(self, message: Message) -> bytes:
        """The message as a MAVLink 2 datagram from this endpoint, sequence advanced."""
        self._encoder.seq = self.sequence
        if self.signing is not None:  # the clock's, and never one already used
            sign = self._encoder.signing
            sign.timestamp = max(sign.timestamp, self.signing.now())
        data = message.pack(self._encoder)
        self.sequence = (self.sequence + 1) % 256
        self.sent += 1
        return bytes(data)

    def encode_chaos(self, name: bytes, agent: int, time_usec: int, values) -> bytes:
        """``encode(ChaosArray(time_usec, name, agent, values))``, byte for byte, without
        the message: the chaos messages of every period, a sixth of the cost (the
        message's construction and ``pack`` cost 8 µs here, this 1.3). ``values``: the
        first floats of ``data``, the rest zero. A signed link takes the message's
        path (pymavlink signs)."""
        if self.signing is not None or _crc16 is None:
            data = [0.0] * FLOATS
            data[:len(values)] = values
            return self.encode(ChaosArray(time_usec, name, agent, data))
        frame = chaos_frame(self.sequence, self.system_id, self.component_id, name, agent,
                            time_usec, values)
        self.sequence = (self.sequence + 1) % 256
        self.sent += 1
        return frame


_V2_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, flags ×2, seq, sysid, compid, msgid
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_IGNORE_CRC = bool(mavlink.MAVLINK_IGNORE_CRC)
_crc16 = getattr(mavlink, "mcrf4xx", None)  # fastcrc's, pymavlink's own dependency


def decode(frame: bytes, decoder: mavlink.MAVLink) -> Message:
    """pymavlink's ``MAVLink.decode`` of one whole frame, message for message and
    attribute for attribute, in about half its time (:class:`_Layout`); MAVLink 1 frames,
    ids outside common.xml and frames whose length is wrong go to ``decoder``'s own."""
    layout = None
    if frame[0] == 0xFD and _crc16 is not None:
        _, mlen, incompat, compat, seq, sysid, compid, low, high = \
            _V2_HEADER.unpack_from(frame)
        msg_id = low | high << 16
        layout = _LAYOUTS.get(msg_id) or _layout(msg_id)
        end = len(frame) - (2 + SIGNATURE_BLOCK if incompat & _SIGNED else 2)
    if layout is None or mlen != end - 10:
        return decoder.decode(bytearray(frame))  # (it raises the length error)
    crc = frame[end] | frame[end + 1] << 8
    if crc != _crc16(layout.crc_extra, _crc16(frame[1:end], 0xFFFF)) and not _IGNORE_CRC:
        raise mavlink.MAVError(f"invalid MAVLink CRC in msgID {msg_id} 0x{crc:04x}")
    payload = frame[10:end]
    if mlen < layout.size:  # MAVLink 2 drops a payload's trailing zeros
        payload += bytes(layout.size - mlen)
    elif mlen > layout.size:  # fields of a newer dialect: not ours to read
        payload = payload[:layout.size]
    values = layout.unpack(payload)
    try:
        message = layout.cls(*(values if layout.pick is None else layout.pick(values)))
    except Exception as exc:  # noqa: BLE001  (as pymavlink words it)
        raise mavlink.MAVError(f"Unable to instantiate MAVLink message of type "
                               f"{layout.cls} : {exc}") from None
    buffer = bytearray(frame)
    message._signed = False  # (pymavlink's decoder holds no key here: Signing checks first)
    message._msgbuf = buffer
    message._payload = buffer[6:end]  # sic: pymavlink's, from byte 6 in MAVLink 2 too
    message._crc = crc
    message._header = mavlink.MAVLink_header(msg_id, incompat, compat, mlen, seq, sysid,
                                             compid)
    return message


@dataclass(frozen=True)
class _Layout:
    """How pymavlink's ``decode`` turns one message type's payload into the arguments of
    its generated class, worked out once from that class (``unpacker``, ``orders``,
    ``lengths``) instead of on every frame.

    ``decode`` spends most of its time on steps that are the same for every frame of a
    type: it reorders the unpacked values field by field in Python, looks for strings
    among them one by one, and builds CRC objects. Here that reordering is a precomputed
    ``pick`` (none where the wire order is the constructor's), the CRC two calls of
    fastcrc. The result is pymavlink's: the same class built with the same arguments,
    and the header, buffer, payload and CRC it sets (``tests/test_protocol.py`` checks it
    against ``decode`` for every message of common.xml, corrupt frames included)."""

    cls: type
    size: int
    unpack: Callable
    crc_extra: bytes
    pick: Callable | None


def _layout(msg_id: int) -> _Layout | None:
    cls = mavlink.mavlink_map.get(msg_id)
    if cls is None:
        return None
    zero = cls.unpacker.unpack(bytes(cls.unpacker.size))
    fields = []  # per argument: where in the unpacked values, how many, a string?
    for order in cls.orders:
        tip, length = sum(cls.lengths[:order]), cls.lengths[order]
        fields.append((tip, length, isinstance(zero[tip], bytes)))
    if [tip for tip, _, _ in fields] == list(range(len(zero))) and \
            not any(length != 1 or text for _, length, text in fields):
        pick = None  # the unpacked values are the arguments, as they are
    elif all(length == 1 and not text for _, length, text in fields) and len(fields) > 1:
        pick = operator.itemgetter(*(tip for tip, _, _ in fields))
    else:
        def pick(values, fields=tuple(fields)):
            return [values[tip].rstrip(b"\0") if text else values[tip] if length == 1
                    else list(values[tip:tip + length]) for tip, length, text in fields]
    _LAYOUTS[msg_id] = layout = _Layout(cls, cls.unpacker.size, cls.unpacker.unpack,
                                        bytes((cls.crc_extra,)), pick)
    return layout


_LAYOUTS: dict[int, _Layout] = {}


class Chaos(NamedTuple):
    """A chaos message as a chaos link reads it (:func:`decode_lean`): the fields of
    DEBUG_FLOAT_ARRAY that the exchange uses, and the sender's ids, as pymavlink's
    message names them (``name`` as bytes, ``data`` a tuple of the 58 floats)."""

    time_usec: int
    array_id: int
    name: bytes
    data: tuple
    srcSystem: int
    srcComponent: int
    seq: int

    def get_type(self) -> str:
        return "DEBUG_FLOAT_ARRAY"

    def get_srcSystem(self) -> int:
        return self.srcSystem

    def get_srcComponent(self) -> int:
        return self.srcComponent

    def get_seq(self) -> int:
        return self.seq


_CHAOS_MSG = mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY
_CHAOS_EXTRA = bytes((mavlink.MAVLink_debug_float_array_message.crc_extra,))
_CHAOS_HEAD = struct.Struct("<QH10s")  # time_usec, array_id, name; data (an extension) last
_CHAOS_SIZE = _CHAOS_HEAD.size + 4 * FLOATS
_CHAOS_DATA = struct.Struct(f"<{FLOATS}f")
_CHAOS_VALUES = [struct.Struct(f"<{n}f") for n in range(FLOATS + 1)]


def chaos_frame(seq: int, system_id: int, component_id: int, name: bytes, agent: int,
                time_usec: int, values) -> bytes:
    """An unsigned MAVLink 2 chaos frame (DEBUG_FLOAT_ARRAY ``name``, ``agent``'s, at
    ``time_usec``; ``values`` the first floats of ``data``, the rest zero), as pymavlink
    frames it (``tests/test_protocol.py`` checks it byte for byte): the payload's
    trailing zeros dropped, as MAVLink 2 drops them."""
    payload = (_CHAOS_HEAD.pack(time_usec, agent, name)
               + _CHAOS_VALUES[len(values)].pack(*values)).rstrip(b"\0")
    frame = _V2_HEADER.pack(0xFD, len(payload), 0, 0, seq, system_id, component_id,
                            _CHAOS_MSG & 0xFFFF, _CHAOS_MSG >> 16) + payload
    return frame + _CRC(_crc16(_CHAOS_EXTRA, _crc16(frame[1:], 0xFFFF)))


def decode_lean(frame: bytes, decoder: mavlink.MAVLink) -> Message | Chaos:
    """:func:`decode`, but a MAVLink 2 chaos frame as a :class:`Chaos` tuple, not as
    pymavlink's message: what the chaos links read every period, in under half the
    time (2.4 µs here, :func:`decode` 5.3). The same checks, and the same errors: length
    and CRC (a signature is :class:`Signing`'s, before)."""
    if frame[0] != 0xFD or frame[7:10] != _CHAOS_ID or _crc16 is None:
        return decode(frame, decoder)
    mlen = frame[1]
    end = len(frame) - (2 + SIGNATURE_BLOCK if frame[2] & _SIGNED else 2)
    if mlen != end - 10:
        return decode(frame, decoder)  # (it raises the length error)
    crc = frame[end] | frame[end + 1] << 8
    if crc != _crc16(_CHAOS_EXTRA, _crc16(frame[1:end], 0xFFFF)) and not _IGNORE_CRC:
        raise mavlink.MAVError(f"invalid MAVLink CRC in msgID {_CHAOS_MSG} 0x{crc:04x}")
    payload = frame[10:end]
    if mlen < _CHAOS_SIZE:  # MAVLink 2 drops a payload's trailing zeros
        payload += bytes(_CHAOS_SIZE - mlen)
    time_usec, agent, name = _CHAOS_HEAD.unpack_from(payload)
    return Chaos(time_usec, agent, name.split(b"\0", 1)[0],  # (as pymavlink cuts it)
                 _CHAOS_DATA.unpack_from(payload, _CHAOS_HEAD.size), frame[5], frame[6],
                 frame[4])


# --------------------------------------------------------------------------- chaos messages


_CRC = struct.Struct("<H").pack


class Lean:
    """A mixin for the messages of every period: pymavlink's ``_pack``, byte for byte
    and attribute for attribute, at about half its cost.

    MAVLink 2 drops a payload's trailing zeros; pymavlink's generic ``_pack`` finds them
    one byte at a time in Python (about 15 µs for a chaos message, whose 58 floats are
    mostly unused), and builds a header object and two CRC objects on the way.
    ``bytes.rstrip`` finds them in C, one ``struct`` call packs the header and fastcrc
    the CRC. MAVLink 1 and signed frames take pymavlink's own path (it signs)."""

    def _pack(self, mav, crc_extra, payload, force_mavlink1=False):
        if force_mavlink1 or mav.signing.sign_outgoing or _crc16 is None:
            return super()._pack(mav, crc_extra, payload, force_mavlink1)
        payload = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2 keeps one byte
        msg_id, size = self._header.msgId, len(payload)
        self._payload = payload
        self._header = mavlink.MAVLink_header(msg_id, 0, 0, size, mav.seq, mav.srcSystem,
                                              mav.srcComponent)
        frame = _V2_HEADER.pack(0xFD, size, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                                msg_id & 0xFFFF, msg_id >> 16) + payload
        self._crc = _crc16(bytes((crc_extra,)), _crc16(frame[1:], 0xFFFF))
        frame += _CRC(self._crc)
        self._msgbuf = bytearray(frame)
        return frame


class ChaosArray(Lean, mavlink.MAVLink_debug_float_array_message):
    """DEBUG_FLOAT_ARRAY, the chaos messages' carrier, framed by :class:`Lean`; its
    payload packed with the 58 floats passed on in one C call (pymavlink's ``pack``
    indexes them one by one in Python)."""

    def pack(self, mav, force_mavlink1=False):
        return self._pack(mav, self.crc_extra,
                          self.unpacker.pack(self.time_usec, self.array_id, self._name_raw,
                                             *self.data[:FLOATS]),
                          force_mavlink1=force_mavlink1)


class LocalPositionNed(Lean, mavlink.MAVLink_local_position_ned_message):
    """LOCAL_POSITION_NED, framed by :class:`Lean` (a vehicle's telemetry, each period)."""


class GlobalPositionInt(Lean, mavlink.MAVLink_global_position_int_message):
    """GLOBAL_POSITION_INT, framed by :class:`Lean` (the emulator's positions)."""


class Attitude(Lean, mavlink.MAVLink_attitude_message):
    """ATTITUDE, framed by :class:`Lean`."""


class ObstacleDistance(Lean, mavlink.MAVLink_obstacle_distance_message):
    """OBSTACLE_DISTANCE, framed by :class:`Lean` (the range finder's sweep)."""


class SetPositionTargetLocalNed(Lean, mavlink.MAVLink_set_position_target_local_ned_message):
    """SET_POSITION_TARGET_LOCAL_NED, framed by :class:`Lean` (the agent's setpoints)."""


LEAN = (ChaosArray, LocalPositionNed, GlobalPositionInt, Attitude, ObstacleDistance,
        SetPositionTargetLocalNed)


def chaos_tx(agent: int, t: float, h: float, sigma: float, sigma_valid: bool = True) -> Message:
    data = [0.0] * FLOATS
    data[:3] = tx_values(h, sigma, sigma_valid)
    return ChaosArray(time_us(t), TX, agent, data)


def tx_values(h: float, sigma: float, sigma_valid: bool = True) -> tuple[float, ...]:
    """CL_TX's first floats (the module docstring; :meth:`Endpoint.encode_chaos`)."""
    return (float(h), float(sigma), 1.0 if sigma_valid else 0.0)


def chaos_bye(agent: int, t: float) -> Message:
    """An agent's last word on the chaos link: it has r for its last period and is gone
    (the emulator need not wait for repeats of what it sent last)."""
    return ChaosArray(time_us(t), BYE, agent, [0.0] * FLOATS)


RELAY_AGENTS = (FLOATS - 1) // 2  # CL_RX carries r, then σ_j and φ_ij of each agent


def check_relay(count: int) -> None:
    """A relay (σ_j and bearings, besides r) for ``count`` agents fits one CL_RX, or a
    ScenarioError says why not (the swarm's; in-process runs have no wire)."""
    if count > RELAY_AGENTS:
        raise ScenarioError(
            f"{count} agents: the swarm relays r, every σ_j and every bearing in one CL_RX "
            f"(DEBUG_FLOAT_ARRAY, {FLOATS} floats), room for {RELAY_AGENTS} agents",
            key="identification",
            fix=f"at most {RELAY_AGENTS} agents in the swarm, or no [identification]; "
                "chaoslink simulate has no such limit")


def chaos_rx(agent: int, t: float, r: float, sigma: np.ndarray | None = None,
             bearings: np.ndarray | None = None) -> Message:
    data = [0.0] * FLOATS
    values = rx_values(r, sigma, bearings)
    data[:len(values)] = values
    return ChaosArray(time_us(t), RX, agent, data)


def rx_values(r: float, sigma: np.ndarray | None = None,
              bearings: np.ndarray | None = None) -> list[float]:
    """CL_RX's first floats: r, and the relay's σ_j and bearings if any (the module
    docstring; :meth:`Endpoint.encode_chaos`)."""
    values = [float(r)]
    if sigma is not None:
        values += [float(v) for v in sigma]
        if bearings is not None:
            values += [float(v) for v in bearings]
    return values


def probe(agent: int, nonce: int) -> Message:
    """A message-survival probe: every one of the 58 floats set (the last too, so a path
    that cuts the message short is caught), each exact in float32."""
    return ChaosArray(nonce, PROBE, agent, probe_pattern(nonce))


def probe_pattern(nonce: int) -> list[float]:
    return [(k + 1) * 0.5 + nonce % 1024 for k in range(FLOATS)]


def probe_echo(message: Message) -> Message:
    """The medium's answer to a probe: the same array, back."""
    return ChaosArray(message.time_usec, PROBE, message.array_id, list(message.data))


def probe_intact(message: Message) -> bool:
    """An echoed probe carries exactly the pattern its nonce says."""
    return list(message.data) == probe_pattern(int(message.time_usec))


def time_us(t: float) -> int:
    """Sample time on the wire: whole microseconds of simulation time."""
    return int(round(t * 1e6))


def is_chaos(message: Message, name: bytes) -> bool:
    return chaos_name(message) == name


def chaos_name(message: Message) -> bytes | None:
    """A chaos message's name (``TX``, ``RX``, …), or None for any other message."""
    return _name(message) if message.get_type() == "DEBUG_FLOAT_ARRAY" else None


_CHAOS_ID = mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY.to_bytes(3, "little")
_ARRAY_ID = 10 + 8  # DEBUG_FLOAT_ARRAY's array_id in a MAVLink 2 frame: after time_usec


def chaos_target(frame: bytes) -> int | None:
    """The agent a chaos message frame is for (its array_id), read from the frame's bytes
    without decoding it, to hand it to that agent's endpoint, which checks it all (CRC,
    signature, name); None for any other frame. A payload cut before array_id (MAVLink 2
    drops trailing zeros) reads its missing bytes as the zeros they were."""
    if len(frame) < 12 or frame[0] != 0xFD or frame[7:10] != _CHAOS_ID:
        return None
    end = min(len(frame), 10 + frame[1])
    return int.from_bytes(frame[_ARRAY_ID:min(_ARRAY_ID + 2, end)].ljust(2, b"\0"), "little")


def _name(message: Message) -> bytes:
    name = message.name
    return name.encode() if isinstance(name, str) else bytes(name).rstrip(b"\0")


CHAOS_LIMIT = 1e6  # |H|, |r|, σ: an oscillator's output is O(10); beyond this, garbage


def interval_settled(ack: Message) -> bool:
    """A COMMAND_ACK that ends a SET_MESSAGE_INTERVAL request: accepted, or refused for
    good (asking again cannot change DENIED or UNSUPPORTED; TEMPORARILY_REJECTED and
    IN_PROGRESS can). The agent and the emulator ask for their streams until one comes;
    which part it is addressed to, each checks itself."""
    return ack.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and \
        ack.result not in (mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                           mavlink.MAV_RESULT_IN_PROGRESS)


REBOOT_BACKSTEP_MS = 1000  # time_boot_ms going back this far: the vehicle rebooted


def rebooted(before_ms: int, now_ms: int) -> bool:
    """A vehicle's ``time_boot_ms`` went back by more than a second: it rebooted (and
    forgot what it was asked to stream). Not a datagram overtaken by a newer one (that is
    a period or two), nor the uint32 wrapping after 49.7 days (back by nearly 2^32)."""
    return REBOOT_BACKSTEP_MS < before_ms - now_ms < 2**31


def finite_values(message: Message, count: int, limit: float = CHAOS_LIMIT) -> bool:
    """The first ``count`` floats are finite and within ``limit`` (bad values — NaN, inf,
    1e38 — are dropped, not used)."""
    return within_limit(message.data[:count], limit)


def plausible(*values: float, limit: float) -> bool:
    """Every value finite and within ``limit`` (telemetry, setpoints, command params)."""
    return within_limit(values, limit)


def within_limit(values, limit: float) -> bool:
    """Every value finite and within ``limit`` (a sequence: no unpacking)."""
    # First the sum of the magnitudes, in C (0.74 µs for a chaos message's 41 floats
    # here, the loop alone 1.18): it bounds each one, and is NaN if one is NaN, inf if
    # one is inf. Only a sum beyond the limit (or inf: the limit may be inf, and many
    # large values may overflow) needs the values one by one
    total = sum(map(abs, values))
    if total <= limit and total != math.inf:
        return True
    if math.isnan(total):
        return False
    isfinite = math.isfinite
    for v in values:
        if not (isfinite(v) and abs(v) <= limit):
            return False
    return True


def _whole_frame(buffer: bytes) -> bool:
    """``buffer`` is exactly one MAVLink 2 frame, by its length field (and signature flag)."""
    return buffer[:1] == b"\xfd" and len(buffer) >= 3 and \
        len(buffer) == 12 + buffer[1] + (13 if buffer[2] & 0x01 else 0)


def frames_of(datagram: bytes, drops: collections.Counter) -> list[bytes]:
    """The whole frames of one datagram; what is not one is counted in ``drops`` by what
    it is: ``oversized``, ``empty``, ``garbage`` (bytes before the first start marker),
    ``truncated`` (a frame cut short at the end)."""
    size = len(datagram)
    if size > MAX_DATAGRAM:
        drops["oversized"] += 1
        return []
    if not size:
        drops["empty"] += 1
        return []
    if datagram[0] not in (0xFD, 0xFE):
        drops["garbage"] += 1
    frames, rest = split_frames(datagram)  # (the usual datagram, one whole frame: at once)
    if rest:
        drops["truncated"] += 1
    return frames


def split_frames(buffer: bytes) -> tuple[list[bytes], bytes]:
    """Cut a byte stream (TCP, serial) into whole MAVLink frames; returns (frames, rest).

    Bytes before a start marker are skipped; an incomplete frame stays in ``rest``.
    """
    if _whole_frame(buffer):
        return [buffer], b""  # the usual datagram: exactly one MAVLink 2 frame
    frames, i = [], 0
    while True:
        starts = [k for k in (buffer.find(b"\xfd", i), buffer.find(b"\xfe", i)) if k >= 0]
        if not starts:
            return frames, b""
        i = min(starts)
        if len(buffer) - i < 3:
            return frames, buffer[i:]
        length = buffer[i + 1]
        if buffer[i] == 0xFD:
            size = 12 + length + (13 if buffer[i + 2] & 0x01 else 0)
        else:
            size = 8 + length
        if len(buffer) - i < size:
            return frames, buffer[i:]
        frames.append(buffer[i:i + size])
        i += size
