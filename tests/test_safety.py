"""Safety limits between the controller and the vehicle: fence, speed, acceleration."""

import dataclasses

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega
from test_services import _swarm

from chaoslink.errors import ScenarioError, SimulationError
from chaoslink.runs import load_scenario
from chaoslink.safety import Guard, Safety
from chaoslink.simulate import simulate


def test_acceleration_is_clipped_and_speed_held_at_the_limit():
    guard = Guard(Safety(max_speed=2.0, max_accel=0.5), scale=1.0)
    a = guard.accel(np.zeros(2), np.array([0.0, 1.0]), np.array([3.0, 4.0]))
    assert np.hypot(*a) == pytest.approx(0.5) and guard.counts["accel"] == 1
    # at the speed limit: the part along v that would speed it up is removed
    a = guard.accel(np.zeros(2), np.array([2.0, 0.0]), np.array([0.4, 0.3]))
    assert a == pytest.approx([0.0, 0.3]) and guard.counts["speed"] == 1
    # over it: it brakes back
    a = guard.accel(np.zeros(2), np.array([3.0, 0.0]), np.array([0.0, 0.0]))
    assert a[0] < 0
    # in metres: a workspace at 2 m per unit halves the limits in units
    half = Guard(Safety(max_speed=2.0), scale=2.0)
    assert half.accel(np.zeros(2), np.array([1.0, 0.0]), np.array([1.0, 0.0]))[0] == 0.0


def test_the_fence_brakes_in_time_and_sends_back_a_vehicle_outside():
    guard = Guard(Safety(fence=(0.0, 0.0, 10.0, 10.0), fence_margin=0.5, max_accel=1.0))
    # 2 units/s towards y = 10 from y = 7.5: stopping takes 2 units, + 0.5 margin
    a = guard.accel(np.array([7.5, 5.0]), np.array([2.0, 0.0]), np.array([1.0, 0.0]))
    assert a[0] == -1.0 and guard.counts["fence"] == 1
    # far from it: untouched
    a = guard.accel(np.array([5.0, 5.0]), np.array([0.5, 0.0]), np.array([0.6, 0.2]))
    assert a == pytest.approx([0.6, 0.2])
    # outside: back in
    a = guard.accel(np.array([5.0, -1.0]), np.array([0.0, 0.0]), np.array([0.0, -1.0]))
    assert a[1] == 1.0
    p, v = guard.position(np.array([12.0, 5.0]), np.array([1.0, 1.0]))
    assert p == pytest.approx([10.0, 5.0]) and np.all(v == 0)


@pytest.mark.parametrize("table, key", [
    ({"fence": (5.0, 0.0, 1.0, 1.0)}, "fence"), ({"max_speed": -1.0}, "max_speed"),
    ({"max_accel": float("nan")}, "max_accel"), ({"link_timeout": -1.0}, "link_timeout")])
def test_bad_limits_name_their_key(table, key):
    with pytest.raises(ScenarioError, match=key):
        Safety(**table)


def test_agents_keep_the_swarm_inside_the_fence_and_under_the_speed_limit():
    """five-robots' lead robot passes y = 64 by t = 60; a fence at y = 55 holds it there."""
    base = load_scenario("five-robots", {"duration": 60.0, "coupling": "sampled",
                                         "exchange_period": 0.05, "record_interval": 0.5})
    free = simulate(base)
    assert free.p[:, :, 0].max() > 64  # without the fence they go past it
    scenario = dataclasses.replace(base, safety=Safety(fence=(-50.0, -50.0, 55.0, 250.0),
                                                       max_speed=0.8))
    codec, fastest = ardupilotmega.MAVLink(None), [0.0]

    def watch(src, dst, data):  # every position report the vehicles send their agents
        message = codec.decode(bytearray(data))
        if message.get_type() == "LOCAL_POSITION_NED":
            fastest[0] = max(fastest[0], float(np.hypot(message.vx, message.vy)))
        return True

    _, plant, medium, agents = _swarm(scenario, "ardupilot", tap=watch, max_time=1e4)
    assert medium.finished and all(a.done() for a in agents)
    assert plant.p[:, 0].max() <= 55.0
    assert sum(a.guard.counts["fence"] > 0 for a in agents) >= 1  # the leading ones
    assert all(a.guard.counts["speed"] > 0 for a in agents)
    assert all(np.all(np.isfinite(a.samples.sigma)) for a in agents)
    assert 0.7 < fastest[0] <= 0.8 * 1.02  # they fly at the limit, not over it
    assert np.hypot(*np.diff(free.p[:, 0], axis=0).T).max() / 0.5 > 0.95  # free: faster


def test_an_agent_whose_oscillator_diverges_stops_by_name_not_in_silence():
    """A fence that squeezes five-robots against it brings robots close: strong coupling,
    held over 0.05, blows the oscillators up. The agent says so (as simulate does), rather
    than sending NaN that the medium drops forever."""
    base = load_scenario("five-robots", {"duration": 150.0, "coupling": "sampled",
                                         "exchange_period": 0.05, "record_interval": 0.5})
    scenario = dataclasses.replace(base, safety=Safety(fence=(-50.0, -50.0, 60.0, 250.0)))
    with pytest.raises(SimulationError, match=r"agent \d became non-finite by t = "):
        _swarm(scenario, "ardupilot", max_time=1e4)
