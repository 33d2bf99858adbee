"""Bad input: the bounded CI subset of tools/fuzz.py, and Hypothesis properties of the
codec, the signature checks and what an agent takes from the wire."""

import importlib.util
import math
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from chaoslink import protocol as pr
from chaoslink.agent import Agent
from chaoslink.runs import load_scenario

TOOL = Path(__file__).resolve().parents[1] / "tools" / "fuzz.py"


def _tool():
    spec = importlib.util.spec_from_file_location("fuzz_tool", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_swarm_under_bad_input_at_every_port_counts_it_all_and_flies_the_same_run():
    """3 000 bad datagrams to each of plant, emulator and agents, interleaved with a
    lockstep run (the tool does 1 000 000 each: see docs/RELIABILITY.md)."""
    result = _tool().run(3000, seed=7, duration=2.0)
    assert not result["errors"], result["errors"][:3]
    sent = result["sent"]
    for service in ("plant", "medium", "agent"):
        assert sum(n for (s, _), n in sent.items() if s == service) >= 3000
        assert {k for (s, k) in sent if s == service} == set(_tool().KINDS)
    assert sum(result["uncounted"].values()) == 0, result["uncounted"]
    assert result["finite"] and result["finished"] and result["same_as_simulate"]


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=3000))
def test_any_bytes_decode_to_messages_or_to_a_counted_drop(data):
    endpoint = pr.Endpoint(1)
    messages = endpoint.receive(data)
    assert isinstance(messages, list)
    assert messages or sum(endpoint.drops.values()) >= 1


_frame = pr.Endpoint(3, 191).encode(pr.chaos_tx(2, 1.25, 0.5, 3.0))


@settings(max_examples=300, deadline=None)
@given(st.integers(0, len(_frame) - 1), st.integers(1, 255))
def test_a_changed_byte_never_gets_through_a_signed_link(position, flip):
    def clock():
        return 1.8e9
    sender = pr.Endpoint(3, 191, signing=pr.Signing(bytes(32), 1, clock))
    receiver = pr.Endpoint(250, 1, signing=pr.Signing(bytes(32), 0, clock))
    frame = bytearray(sender.encode(pr.chaos_tx(2, 1.25, 0.5, 3.0)))
    frame[position % len(frame)] ^= flip
    assert receiver.receive(bytes(frame)) == []
    assert sum(receiver.drops.values()) >= 1


_agent = Agent(load_scenario("three-ellipses", {"coupling": "sampled",
                                                "exchange_period": 0.05}), 1)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(width=32) | st.sampled_from([math.nan, math.inf, -1e38, 1e38]),
                min_size=7, max_size=7), st.integers(0, 10**9))
def test_an_agent_keeps_only_sane_replies(values, time_usec):
    """r, the relayed σ_j and bearings from the wire: stored only if finite and bounded,
    stamped near the agent's own period; anything else is a counted drop."""
    agent = _agent
    agent.signal.clear()
    agent.medium_link.drops.clear()
    data = [0.0] * pr.FLOATS
    data[:7] = values
    message = pr.ChaosArray(time_usec, pr.RX, 1, data)
    frame = pr.Endpoint(250).encode(message)
    agent.on_datagram("medium", frame, None, 0.0)
    stored = list(agent.signal.values())
    if stored:
        r, relay = stored[0]
        assert math.isfinite(r) and abs(r) <= pr.CHAOS_LIMIT
        assert np.all(np.isfinite(relay.sigma)) and np.all(np.abs(relay.sigma) <= pr.CHAOS_LIMIT)
        assert np.all(np.isfinite(relay.bearings))
    else:
        assert sum(agent.medium_link.drops.values()) == 1


def test_mavlink1_frames_are_decoded_and_counted():
    beat = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    frame = bytes(beat.pack(mavlink.MAVLink(None, 9, 1), force_mavlink1=True))
    endpoint = pr.Endpoint(1)
    assert [m.get_type() for m in endpoint.receive(frame)] == ["HEARTBEAT"]
    assert endpoint.mavlink1 == 1
