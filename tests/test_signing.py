"""MAVLink 2 signing on every link: what is dropped, and the two gaps of pymavlink's own
checks that must not reach chaoslink."""

import hashlib
import struct
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import ardupilotmega
from pymavlink.dialects.v20 import common as mavlink

from chaoslink.errors import ChaoslinkError
from chaoslink.protocol import EPOCH_2015, Endpoint, Signing, chaos_tx, load_key

KEY, OTHER = bytes(range(32)), bytes(range(1, 33))
NOW = 1_800_000_000.0  # a fixed wall clock (UNIX s): every timestamp below is from it


def _signing(key=KEY, link_id=1, clock=lambda: NOW):
    return Signing(key, link_id, clock)


def _pair(**kw):
    return Endpoint(1, 191, signing=_signing(**kw)), Endpoint(250, 1, signing=_signing(**kw))


def _timestamp(seconds: float) -> int:
    return int((seconds - EPOCH_2015) * 1e5)


def _forge(frame: bytes, *, key: bytes, timestamp: int, link_id: int = 1) -> bytes:
    """``frame`` re-signed with ``key`` at ``timestamp``: what a sender with that key (or an
    attacker with a wrong one) puts on the air."""
    body = frame[:-13] + struct.pack("<BQ", link_id, timestamp)[:7]
    return body + hashlib.sha256(key + body).digest()[:6]


def _beat():
    return mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3)


def test_signed_frames_pass_and_stock_pymavlink_verifies_our_signatures():
    sender, receiver = _pair()
    data = sender.encode(chaos_tx(0, 1.0, 0.5, 2.0))
    assert data[2] & mavlink.MAVLINK_IFLAG_SIGNED and len(data) > 13
    assert [m.get_type() for m in receiver.receive(data)] == ["DEBUG_FLOAT_ARRAY"]
    stock = ardupilotmega.MAVLink(None)
    stock.signing.secret_key = KEY
    stock.signing.timestamp = _timestamp(NOW)
    assert stock.decode(bytearray(data)).get_type() == "DEBUG_FLOAT_ARRAY"
    assert stock.signing.goodsig_count == 1


def test_unsigned_wrong_key_tampered_and_replayed_packets_are_dropped_and_counted():
    sender, receiver = _pair()
    plain = Endpoint(1, 191).encode(_beat())
    assert receiver.receive(plain) == []
    wrong = Endpoint(1, 191, signing=_signing(key=OTHER)).encode(_beat())
    assert receiver.receive(wrong) == []
    good = sender.encode(_beat())
    tampered = bytearray(good)
    tampered[12] ^= 0x01  # a payload bit flipped, the CRC made to match again
    crc = mavlink.x25crc(bytes(tampered[1:-15]) + bytes([mavlink.MAVLink_heartbeat_message.crc_extra]))
    tampered[-15:-13] = struct.pack("<H", crc.crc)
    assert receiver.receive(bytes(tampered)) == []
    assert len(receiver.receive(good)) == 1
    assert receiver.receive(good) == []  # the same packet again: a replay
    mavlink1 = bytes(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(
        mavlink.MAVLink(None, 1, 191), force_mavlink1=True))
    assert receiver.receive(mavlink1) == []  # MAVLink 1 cannot be signed
    assert dict(receiver.drops) == {"unsigned": 2, "bad_signature": 2, "replayed": 1}


def test_a_forged_far_future_timestamp_does_not_lock_out_the_real_sender():
    """pymavlink stores a packet's timestamp before it checks the signature: one forged
    packet stamped far ahead makes it reject every later packet of that stream."""
    sender, receiver = _pair()
    legit = sender.encode(_beat())
    forged = _forge(legit, key=OTHER, timestamp=_timestamp(NOW) + 10**12)

    stock = ardupilotmega.MAVLink(None)
    stock.signing.secret_key, stock.signing.timestamp = KEY, _timestamp(NOW)
    with pytest.raises(ardupilotmega.MAVError, match="Invalid signature"):
        stock.decode(bytearray(forged))
    with pytest.raises(ardupilotmega.MAVError, match="Invalid signature"):
        stock.decode(bytearray(legit))  # the gap: the real sender is locked out

    assert receiver.receive(forged) == [] and receiver.drops["bad_signature"] == 1
    assert len(receiver.receive(legit)) == 1  # chaoslink: it is not
    assert len(receiver.receive(sender.encode(_beat()))) == 1


def test_a_wrong_key_is_never_taken_for_unsigned():
    """pymavlink hands a packet whose signature fails to allow_unsigned_callback, as if it
    carried none: a receiver that lets some messages through unsigned takes wrong-key
    ones too. chaoslink allows nothing unsigned, and a bad signature is a bad signature."""
    wrong = Endpoint(1, 191, signing=_signing(key=OTHER)).encode(_beat())
    stock = ardupilotmega.MAVLink(None)
    stock.signing.secret_key, stock.signing.timestamp = KEY, _timestamp(NOW)
    stock.signing.allow_unsigned_callback = lambda mav, msg_id: msg_id == 0  # HEARTBEAT
    assert stock.decode(bytearray(wrong)).get_type() == "HEARTBEAT"  # the gap
    _, receiver = _pair()
    assert receiver.receive(wrong) == [] and receiver.drops == {"bad_signature": 1}


def test_timestamps_far_from_our_clock_open_no_stream():
    sender, receiver = _pair()
    legit = sender.encode(_beat())
    old = _forge(legit, key=KEY, timestamp=_timestamp(NOW - 3600))
    ahead = _forge(legit, key=KEY, timestamp=_timestamp(NOW + 3600))
    assert receiver.receive(old) == [] and receiver.receive(ahead) == []
    assert dict(receiver.drops) == {"stale_timestamp": 1, "future_timestamp": 1}
    assert len(receiver.receive(legit)) == 1


def test_outgoing_timestamps_follow_the_clock_and_never_repeat():
    clock = [NOW]
    sender = Endpoint(1, 191, signing=_signing(clock=lambda: clock[0]))
    stamps = []
    for _ in range(3):
        frame = sender.encode(_beat())
        stamps.append(int.from_bytes(frame[-12:-6], "little"))
    assert stamps == [_timestamp(NOW), _timestamp(NOW) + 1, _timestamp(NOW) + 2]
    clock[0] = NOW - 10.0  # the wall clock stepped back: still never a repeat
    frame = sender.encode(_beat())
    assert int.from_bytes(frame[-12:-6], "little") == stamps[-1] + 1


def test_key_files_and_the_refusal_to_start_without_one(tmp_path):
    raw, text = tmp_path / "raw.key", tmp_path / "hex.key"
    raw.write_bytes(KEY)
    text.write_text(KEY.hex() + "\n")
    assert load_key(raw) == load_key(text) == KEY
    short = tmp_path / "short.key"
    short.write_bytes(b"secret")
    with pytest.raises(ChaoslinkError, match="32-byte secret"):
        load_key(short)
    with pytest.raises(ChaoslinkError, match="no such file"):
        load_key(tmp_path / "missing.key")
    out = subprocess.run([sys.executable, "-m", "chaoslink.cli", "swarm", "static-five",
                          "--require-signing", "--no-progress"], capture_output=True,
                         text=True, timeout=60, check=False)
    assert out.returncode != 0 and "--key" in out.stderr
    made = tmp_path / "new.key"
    subprocess.run([sys.executable, "-m", "chaoslink.cli", "keygen", str(made)], check=True,
                   capture_output=True, timeout=60)
    assert len(load_key(made)) == 32 and made.stat().st_mode & 0o077 == 0


def test_a_signed_swarm_is_the_same_run_and_forged_traffic_changes_nothing():
    """Every link signed (in memory, virtual clock). An attacker without the key sends each
    agent a CL_RX saying r = 1e6 every period, unsigned and signed with a wrong key, and
    replays the medium's real ones: all dropped and counted; the run is the in-process one
    bit for bit."""
    import numpy as np
    from test_services import _swarm

    from chaoslink.protocol import chaos_rx
    from chaoslink.runs import load_scenario
    from chaoslink.simulate import simulate

    scenario = load_scenario("static-five", {"duration": 3.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    attacker = {"plain": Endpoint(250, 1), "wrong": Endpoint(250, 1, signing=Signing(
        OTHER, 0, lambda: 1.8e9 + 10**6))}  # and stamped far ahead
    injected = []

    def inject(src, dst, data):
        if src[0] == "medium" and dst[0].startswith("agent"):
            index = int(dst[0][5:])
            for endpoint in attacker.values():
                fake = endpoint.encode(chaos_rx(index, 0.0, 1e6))
                injected.append((src, dst, fake))
            injected.append((src, dst, data))  # a replay of the real one
        return True

    from bus import Bus

    bus = Bus()
    original = bus._emit

    def emit(name, outgoing):
        original(name, outgoing)
        while injected:
            bus.queue.append(injected.pop())

    bus._emit = emit
    _, _, medium, agents = _swarm(scenario, "px4", tap=inject, bus=bus, key=KEY)
    assert medium.finished and all(a.done() for a in agents)
    trace = simulate(scenario)
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    assert np.array_equal(x, trace.x)
    drops = [a.medium_link.drops for a in agents]
    assert all(d["unsigned"] >= 60 and d["bad_signature"] >= 60 and d["replayed"] >= 60
               for d in drops), drops


def test_a_signed_swarm_of_real_processes_runs_and_signs_every_vehicle_frame(tmp_path):
    from pymavlink import mavutil

    key = tmp_path / "swarm.key"
    subprocess.run([sys.executable, "-m", "chaoslink.cli", "keygen", str(key)], check=True,
                   capture_output=True, timeout=60)
    out = tmp_path / "run"
    result = subprocess.run([sys.executable, "-m", "chaoslink.cli", "swarm", "static-five",
                             "--duration", "5", "--exchange-period", "0.05", "--key", str(key),
                             "--require-signing", "--out", str(out), "--no-progress",
                             "--base-port", "22000"],
                            capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["swarm"]["periods"] == 101 and not summary["swarm"]["drops"]
    parts = summary["swarm"]["part_drops"]  # nothing the plant or an agent got was refused
    assert list(parts["plant"]) == [str(i) for i in range(5)], parts
    assert not any(parts["plant"].values()) and not parts["agent_processes"], parts
    assert parts["agents"] == [{"vehicle": {}, "medium": {}}] * 5, parts
    log = mavutil.mavlink_connection(str(out / "vehicle-0.tlog"))
    log.mav.signing.secret_key = load_key(key)  # stock pymavlink checks each signature
    log.mav.signing.timestamp = 0
    frames = 0
    while (m := log.recv_match()) is not None:
        frames += 1
        assert m.get_signed(), m
    log.close()
    assert frames > 200 and log.mav.signing.badsig_count == 0
    assert log.mav.signing.goodsig_count == frames


def test_resends_on_a_signed_lossy_link_are_new_frames_not_replays():
    """Lockstep resends what was lost: an agent its sample and setpoint, the emulator its
    reply. On a signed link a resent frame must be encoded anew (new timestamp): the same
    bytes again are a replay, dropped by the receiver (and a resend after a later frame
    could never pass). One datagram in seven lost, the run is still the in-process one and
    nobody counts a replay."""
    import numpy as np
    from test_services import _swarm

    from chaoslink.runs import load_scenario
    from chaoslink.simulate import simulate

    scenario = load_scenario("static-five", {"duration": 3.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    seen = {"lost": 0}

    def lossy(src, dst, data):
        seen[src, dst] = seen.get((src, dst), 0) + 1
        if seen[src, dst] % 7 == 3 and "plant" not in src[0]:  # agents' and emulator's sends
            seen["lost"] += 1
            return False
        return True

    _, plant, medium, agents = _swarm(scenario, "px4", tap=lossy, key=KEY)
    assert medium.finished and all(a.done() for a in agents)
    trace = simulate(scenario)
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    assert np.array_equal(x, trace.x)
    endpoints = [medium.agents_endpoint, *medium.vehicle_endpoints,
                 *(v.endpoint for v in plant.vehicles),
                 *(e for a in agents for e in (a.medium_link, a.vehicle_link))]
    assert seen["lost"] > 100
    assert sum(medium.stats[i].uplink_duplicates for i in range(5)) > 0  # resends happened
    assert not any(e.drops.get("replayed") for e in endpoints), \
        [dict(e.drops) for e in endpoints]
