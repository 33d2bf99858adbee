"""Plant, channel emulator and agents wired in memory: the swarm's logic, no sockets.

The lockstep services must reproduce the in-process sampled run exactly (the one
rule); the real-process version of this is tests/test_swarm.py.
"""

import collections
import dataclasses
import json

import numpy as np
import pytest
from bus import Bus
from pymavlink.dialects.v20 import ardupilotmega

from chaoslink import exchange as ex
from chaoslink.agent import Agent, AgentGroup
from chaoslink.protocol import Endpoint
from chaoslink.runs import load_scenario
from chaoslink.simulate import simulate
from chaoslink.wire import Site
from sitl.medium import STATS, Medium
from sitl.plant import Plant


def _swarm(scenario, personality="px4", tap=None, per_process=None, bus=None, max_time=300,
           lockstep=True, step=0.05, key=None, **plant):
    bus = bus or Bus()
    bus.tap = tap
    signed = {"key": key, "clock": lambda: 1.8e9 + bus.now} if key is not None else {}
    plant = Plant(scenario, personality=personality, lockstep=lockstep, clock_start=0.0,
                  **plant, **signed)
    medium = Medium(scenario, lockstep=lockstep, **signed)
    agents = [Agent(scenario, i, lockstep=lockstep, **signed) for i in range(scenario.n_agents)]
    bus.add("plant", plant)
    bus.add("medium", medium)
    for i, agent in enumerate(agents):
        if per_process is None:
            bus.add(f"agent{i}", agent)
            name, prefix = f"agent{i}", ""
        else:  # AgentGroup's link names: "I:vehicle", and "medium" for all of them
            name, prefix = f"group{i // per_process}", f"{i}:"
            if i % per_process == 0:
                bus.add(name, AgentGroup(agents[i:i + per_process]))
        bus.connect((name, f"{prefix}vehicle"), ("plant", f"vehicle-{i}"))
        bus.connect((name, "medium"), ("medium", "agents"))
        bus.connect(("medium", f"vehicle-{i}"), ("plant", f"vehicle-{i}"))
    bus.run(lambda: all(a.done() for a in agents) and medium.finished, max_time=max_time,
            step=step)
    return bus, plant, medium, agents


@pytest.mark.parametrize("name, personality", [
    ("static-five", "px4"), ("five-robots", "ardupilot"), ("three-ellipses", "px4"),
    ("formation", "ardupilot")])
def test_lockstep_services_equal_the_in_process_sampled_run(name, personality):
    scenario = load_scenario(name, {"duration": 5.0, "coupling": "sampled",
                                    "exchange_period": 0.05, "record_interval": 0.5})
    _, plant, medium, agents = _swarm(scenario, personality)
    trace = simulate(scenario)
    assert medium.finished and all(a.done() for a in agents)
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    sigma = np.array([a.samples.sigma for a in agents]).T
    assert x.shape == trace.x.shape
    assert np.array_equal(x, trace.x) and np.array_equal(sigma, trace.sigma)
    assert plant.tick == plant.ticks_total == 100


@pytest.mark.parametrize("per_process", [2, 5])
def test_agents_sharing_a_process_compute_what_each_computes_alone(per_process):
    scenario = load_scenario("five-robots", {"duration": 5.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus, _, medium, agents = _swarm(scenario, "ardupilot", per_process=per_process)
    trace = simulate(scenario)
    groups = [s for s in bus.services.values() if isinstance(s, AgentGroup)]
    assert len(groups) == -(-5 // per_process) and all(g.done() for g in groups)
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    sigma = np.array([a.samples.sigma for a in agents]).T
    assert np.array_equal(x, trace.x) and np.array_equal(sigma, trace.sigma)
    assert medium.finished


@pytest.mark.parametrize("per_process", [2, 5])
def test_agents_sharing_a_process_in_real_time_fly_what_each_flies_alone(per_process,
                                                                         monkeypatch):
    """A group serves an agent flying in real time only when that agent's deadline has
    come (AgentGroup), not on every wake-up, and its agents share one chaos link, whose
    frames come and go bundled: the run is the same, number for number, as the agents'
    alone, with far fewer of their timer calls and datagrams."""
    scenario = load_scenario("five-robots", {"duration": 3.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.1})
    calls = collections.Counter()
    on_timer = Agent.on_timer

    def counted(self, now):
        calls[self.i] += 1
        return on_timer(self, now)

    monkeypatch.setattr(Agent, "on_timer", counted)
    runs, bundles = [], collections.Counter()

    def frames(src, dst, data):  # the r's for a group: frames in each datagram
        if src == ("medium", "agents") and dst[0].startswith("group"):
            bundles[len(Endpoint(1, 191).receive(data))] += 1

    for grouped in (None, per_process):
        calls.clear()
        _, plant, medium, agents = _swarm(scenario, "px4", lockstep=False, max_time=60.0,
                                          step=0.01, per_process=grouped, tap=frames)
        assert medium.finished and all(a.done() for a in agents)
        runs.append((plant, agents, sum(calls.values())))
    # a period's r's for a group's agents came in one datagram (the last group may be
    # smaller): periods × groups datagrams, not periods × agents
    assert bundles.most_common(1)[0][0] == per_process
    assert sum(bundles.values()) < 1.1 * 60 * -(-5 // per_process)
    (plant, alone, alone_calls), (grouped_plant, grouped, grouped_calls) = runs
    for a, b in zip(grouped, alone):
        assert np.array_equal(np.array(a.samples.x), np.array(b.samples.x))
        assert a.samples.sigma == b.samples.sigma and a.samples.rho == b.samples.rho
        assert (a.tick, a.missed, a.overruns) == (b.tick, b.missed, b.overruns)
    assert np.array_equal(grouped_plant.p, plant.p)
    assert grouped_calls < 0.6 * alone_calls  # (measured: 0.45)


def test_a_group_hands_each_frame_of_its_chaos_link_to_the_agent_it_names_and_counts_the_rest():
    """Its agents' one chaos link: each frame of a datagram goes to the agent its array_id
    names, whose endpoint checks it; what is for none of them, or not a whole frame, is
    counted by what it is, and a flood of random and mangled datagrams is all counted."""
    from chaoslink.protocol import chaos_rx
    from sitl.medium import MEDIUM_SYSID

    scenario = load_scenario("static-five", {"coupling": "sampled", "exchange_period": 0.05})
    agents = [Agent(scenario, i, lockstep=False) for i in (0, 1)]
    group = AgentGroup(agents)
    medium = Endpoint(MEDIUM_SYSID, 1)

    def rx(i, r):
        return medium.encode(chaos_rx(i, 0.0, r))

    peer = ("127.0.0.1", 5)
    group.on_datagram("medium", rx(0, 0.25) + rx(1, 0.5), peer, 0.0)
    assert agents[0].signal[0][0] == 0.25 and agents[1].signal[0][0] == 0.5
    heartbeat = medium.encode(ardupilotmega.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    bad_crc = bytearray(rx(0, 0.75))
    bad_crc[-1] ^= 0xFF
    for data in (rx(3, 0.75), heartbeat, b"\x00garbage", rx(1, 0.75)[:-3], b"\xfd" * 3000,
                 bytes(bad_crc)):
        group.on_datagram("medium", data, peer, 0.0)
    assert dict(group.drops) == {"not_ours": 2, "garbage": 1, "truncated": 1, "oversized": 1}
    assert sum(agents[0].medium_link.drops.values()) == 1  # the bad CRC: its endpoint's
    assert agents[0].signal[0][0] == 0.25 and agents[1].signal[0][0] == 0.5

    rng = np.random.default_rng(7)
    whole = [rx(int(rng.integers(0, 4)), 0.1) for _ in range(50)]
    before = sum(group.drops.values()) + sum(
        sum(a.medium_link.drops.values()) + a.medium_link.received for a in agents)
    count = 3000
    for _ in range(count):
        kind = rng.integers(0, 3)
        if kind == 0:
            data = rng.bytes(int(rng.integers(0, 300)))
        else:
            data = bytearray(b"".join(whole[:int(rng.integers(1, 4))]))
            for at in rng.integers(0, len(data), size=int(rng.integers(1, 4))):
                data[at] = int(rng.integers(0, 256))
            data = bytes(data[:int(rng.integers(1, len(data) + 1))]) if kind == 2 else \
                bytes(data)
        group.on_datagram("medium", data, peer, 0.0)
    after = sum(group.drops.values()) + sum(
        sum(a.medium_link.drops.values()) + a.medium_link.received for a in agents)
    assert after - before >= count  # each datagram counted at least once somewhere
    assert all(np.isfinite(r) for a in agents for r, _ in a.signal.values())


@pytest.mark.parametrize("name", ["five-robots", "formation"])
def test_lost_datagrams_are_asked_for_again_and_change_nothing(name):
    """Every 17th datagram lost, on every link and in both directions: the retries (CL_TX
    repeated, CL_RX resent, setpoints repeated, positions and scans requested) fill the
    gaps, and the run is still the in-process sampled run, bit for bit."""
    scenario = load_scenario(name, {"duration": 5.0, "coupling": "sampled",
                                    "exchange_period": 0.05, "record_interval": 0.5})
    seen = collections.Counter()

    def lossy(src, dst, data):
        seen["all"] += 1
        if seen["all"] % 17:
            return True
        seen[(src[0].rstrip("0123456789"), dst[0].rstrip("0123456789"))] += 1
        return False

    _, _, medium, agents = _swarm(scenario, "ardupilot", tap=lossy)
    trace = simulate(scenario)
    assert medium.finished and all(a.done() for a in agents)
    for path in [("agent", "medium"), ("medium", "agent"), ("agent", "plant"),
                 ("plant", "agent"), ("plant", "medium")]:
        assert seen[path] > 0, path  # every kind of link lost some
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    sigma = np.array([a.samples.sigma for a in agents]).T
    assert np.array_equal(x, trace.x) and np.array_equal(sigma, trace.sigma)


@pytest.mark.parametrize("cut", ["comes up late", "its first requests lost"])
@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_an_emulator_that_comes_up_after_the_clock_started_gets_every_position_streamed(
        personality, cut):
    """The emulator's process can start after the plant's clock has run its first periods
    (in lockstep the vehicles' motion runs ahead of the chaos), or its first requests can
    reach a plant not yet listening. Both stalled the run for good before (a CI run, at
    period 1): a position came to the emulator unasked (PX4 streams to any peer), so it
    no longer asked for the stream, and the periods it missed were kept nowhere. Now the
    plant keeps every period's GLOBAL_POSITION_INT and the emulator asks for the stream
    until the vehicle acknowledges it: the run is the in-process one, with the positions
    streamed, not asked for one period at a time (101 requests a vehicle, with ArduPilot,
    when only the plant kept them)."""
    scenario = load_scenario("static-five", {"duration": 5.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus = Bus()
    parser = ardupilotmega.MAVLink(None)
    asked = collections.Counter()

    def late(src, dst, data):
        if cut == "comes up late" and "medium" in (src[0], dst[0]) and \
                bus.services["plant"].tick < 2:
            return False  # not up yet: the plant is two periods on (as far as it can go)
        if cut == "its first requests lost" and (src[0], dst[0]) == ("medium", "plant") and \
                bus.now < 1.2:
            return False  # (one hello after another, and the requests for period 0)
        if src[0] == "medium" and dst[0] == "plant":
            for message in parser.parse_buffer(data) or []:
                if message.get_type() == "COMMAND_LONG" and \
                        message.command == ardupilotmega.MAV_CMD_REQUEST_MESSAGE:
                    asked[dst[1]] += 1
        return True

    _, plant, medium, agents = _swarm(scenario, personality, tap=late, bus=bus, max_time=60)
    assert medium.finished and all(a.done() for a in agents) and plant.tick == 100
    trace = simulate(scenario)
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    sigma = np.array([a.samples.sigma for a in agents]).T
    assert np.array_equal(x, trace.x) and np.array_equal(sigma, trace.sigma)
    assert len(asked) == 5 and max(asked.values()) <= 10, asked  # the periods it missed
    assert medium.subscribed == [2] * 5  # both requests acknowledged by every vehicle


def test_an_agent_asks_for_its_telemetry_stream_until_the_vehicle_acknowledges_it():
    """PX4 streams telemetry to any peer at its defaults (10 Hz), so an agent whose
    request for telemetry every period was lost still gets telemetry, and used to fly on
    with every other period asked for one by one: this run took 14.25 virtual seconds
    instead of 1.75. Now it asks until the vehicle acknowledges, and the run is the
    in-process one at the usual pace."""
    scenario = load_scenario("static-five", {"duration": 5.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus = Bus()
    parser = ardupilotmega.MAVLink(None)
    lost = collections.Counter()

    def lossy(src, dst, data):  # agent 2's requests for its telemetry, for half a second
        if src[0] == "agent2" and dst[0] == "plant" and bus.now < 0.5:
            for message in parser.parse_buffer(data) or []:
                if message.get_type() == "COMMAND_LONG" and \
                        message.command == ardupilotmega.MAV_CMD_SET_MESSAGE_INTERVAL and \
                        message.param1 == ardupilotmega.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                    lost["requests"] += 1
                    return False
        return True

    _, _, medium, agents = _swarm(scenario, "px4", tap=lossy, bus=bus, max_time=60)
    assert lost["requests"] >= 2 and medium.finished and all(a.done() for a in agents)
    assert bus.now < 3.0 and [a.streams_set for a in agents] == [2] * 5
    trace = simulate(scenario)
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    assert np.array_equal(x, trace.x)


def test_a_lockstep_period_that_waits_long_says_what_for(caplog):
    """The launcher's stall timeout names only the period; the emulator's log says which
    agents' samples and which vehicles' positions it still waits for, once."""
    scenario = load_scenario("static-five", {"duration": 5.0, "coupling": "sampled",
                                             "exchange_period": 0.05})

    def cut(src, dst, data):  # vehicle 3 never reaches the emulator
        return not (src == ("plant", "vehicle-3") and dst[0] == "medium")

    with caplog.at_level("WARNING", logger="sitl.medium"):
        _, _, medium, _ = _swarm(scenario, tap=cut, max_time=12)
    assert not medium.finished and medium.tick == 0
    said = [r.getMessage() for r in caplog.records if "has waited" in r.getMessage()]
    assert len(said) == 1 and "period 0 has waited 5 s" in said[0], said
    assert "samples missing from agents none, positions from vehicles [3]" in said[0]


@pytest.mark.parametrize("name", ["five-robots", "formation"])
def test_stock_pymavlink_decodes_every_datagram_the_services_send(name):
    """Every datagram of a run through the dialect mavutil switches to on MAVLink 2 frames
    (ardupilotmega v2.0), strict: no robust parsing, any bad frame raises."""
    scenario = load_scenario(name, {"duration": 2.0, "coupling": "sampled",
                                    "exchange_period": 0.05})
    kinds = collections.Counter()

    def tap(src, dst, data):
        parser = ardupilotmega.MAVLink(None)
        messages = parser.parse_buffer(data)
        assert messages and parser.buf_len() == 0
        for m in messages:
            assert m.get_type() != "BAD_DATA" and m.get_msgbuf() == m.get_msgbuf()
            kinds[(src[0].rstrip("0123456789"), m.get_type())] += 1
        return True

    _swarm(scenario, tap=tap)
    assert kinds[("agent", "DEBUG_FLOAT_ARRAY")] >= scenario.n_agents * 40
    assert kinds[("medium", "DEBUG_FLOAT_ARRAY")] >= scenario.n_agents * 40
    for kind in ("HEARTBEAT", "COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED"):
        assert kinds[("agent", kind)] > 0
    for kind in ("HEARTBEAT", "COMMAND_ACK", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                 "SYS_STATUS", "EXTENDED_SYS_STATE"):  # HOME_POSITION: tests/test_interop.py
        assert kinds[("plant", kind)] > 0
    if name == "five-robots":
        assert kinds[("plant", "OBSTACLE_DISTANCE")] > 0


def test_agents_wait_for_the_position_estimate_then_fly_an_ardupilot_rover_in_guided_15():
    """Vehicles without a position estimate for 3 s (set no home, refuse to arm): no agent
    asks to arm before, every one arms after, and the run is still the in-process one."""
    scenario = load_scenario("five-robots", {"duration": 5.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus, arms = Bus(), []
    codec = ardupilotmega.MAVLink(None)

    def watch(src, dst, data):
        message = codec.decode(bytearray(data))
        if message.get_type() == "COMMAND_LONG" and message.command == 400 and message.param1:
            arms.append((bus.now, message.target_system))
        return True

    _, plant, medium, agents = _swarm(scenario, "ardupilot", tap=watch, bus=bus,
                                      frame="rover", position_delay=3.0)
    assert medium.finished and all(a.done() for a in agents)
    assert {a.adapter.name for a in agents} == {"ardupilot-rover"}
    assert {v.mode for v in plant.vehicles} == {15}
    assert min(t for t, _ in arms) >= 3.0 and {i for _, i in arms} == {1, 2, 3, 4, 5}
    assert plant.arming_refused == 0  # they waited; nothing to refuse
    trace = simulate(scenario)
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    assert np.array_equal(x, trace.x)


def test_a_rotated_scaled_site_flies_the_same_workspace_run():
    """[site] heading 30°, 2.5 m per unit: every vehicle reports and takes NED metres of
    that frame (and scans on its sectors); the agents map them back, so the workspace run
    is the in-process one up to the float32 rounding of the rotated fields."""
    from chaoslink.wire import Site, from_global

    base = load_scenario("five-robots", {"duration": 5.0, "coupling": "sampled",
                                         "exchange_period": 0.05, "record_interval": 0.5})
    site = Site(origin=(46.017, 7.750, 1673.0), heading=30.0, scale=2.5)
    scenario = dataclasses.replace(base, site=site)
    seen = {}
    codec = ardupilotmega.MAVLink(None)

    def watch(src, dst, data):
        message = codec.decode(bytearray(data))
        seen[message.get_type()] = seen.get(message.get_type(), 0) + 1
        if message.get_type() == "GLOBAL_POSITION_INT" and message.get_srcSystem() == 1:
            seen["global-1"] = message
        return True

    _, plant, medium, agents = _swarm(scenario, "ardupilot", tap=watch)
    assert medium.finished and all(a.done() for a in agents) and seen["OBSTACLE_DISTANCE"] > 10
    assert sum(a.vehicle_link.drops["scan_layout"] for a in agents) == 0
    trace = simulate(scenario)
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    sigma = np.array([a.samples.sigma for a in agents]).T
    assert np.max(np.abs(x - trace.x)) < 1e-4 and np.max(np.abs(sigma - trace.sigma)) < 1e-4
    last = seen["global-1"]
    (y, z), = from_global(np.array([last.lat]), np.array([last.lon]), np.array([last.alt]), site)
    assert last.time_boot_ms == 5000  # the end of the run, where the plant left it
    assert np.hypot(y - plant.p[0][0], z - plant.p[0][1]) < 0.01  # 1e-7 deg ≈ 1 cm
    east, north = site.to_en(np.array([1.0, 0.0]))
    assert (east, north) == pytest.approx((2.5 * np.sin(np.radians(30)), 2.5 * np.cos(np.radians(30))))


def test_vehicles_with_their_own_local_origins_are_placed_on_the_site():
    """Autopilots put LOCAL_POSITION_NED around where they booted, each its own origin.
    The agents find each origin from GLOBAL_POSITION_INT and fly the same workspace run
    (up to the float32 rounding of other numbers on the wire); with the site's origin
    (the default) they find none, and the run is bit for bit (the tests above)."""
    scenario = load_scenario("five-robots", {"duration": 5.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    _, plant, medium, agents = _swarm(scenario, "px4", local_origin="boot")
    assert medium.finished and all(a.done() for a in agents)
    origins = np.array([a.origin[0] for a in agents])
    assert np.max(np.abs(origins - plant.home)) < 0.02  # where each booted, to ~1 cm
    trace = simulate(scenario)
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    assert np.max(np.abs(x - trace.x)) < 1e-3
    assert np.max(np.abs(plant.p - trace.p[-1])) < 0.05


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_copters_on_the_ground_take_off_where_their_autopilot_takes_it_then_fly(personality):
    """SITL copters that start on the ground: each agent takes off to the site's altitude
    (PX4 once armed, then OFFBOARD; ArduCopter in GUIDED, with no setpoint during the
    climb) and only then flies; the run is still the in-process one bit for bit."""
    from chaoslink.wire import Site

    base = load_scenario("five-robots", {"duration": 3.0, "coupling": "sampled",
                                         "exchange_period": 0.05, "record_interval": 0.5})
    scenario = dataclasses.replace(base, site=Site(altitude=4.0))
    codec, log = ardupilotmega.MAVLink(None), collections.defaultdict(list)
    bus = Bus()

    def watch(src, dst, data):
        message = codec.decode(bytearray(data))
        if src[0] == "agent0" and src[1] == "vehicle":
            kind = message.get_type()
            if kind == "COMMAND_LONG":
                kind = {22: "takeoff", 176: "set_mode", 400: "arm"}.get(message.command, kind)
            vehicle = bus.services["plant"].vehicles[0]
            log[kind].append((bus.now, vehicle.mode, vehicle.height, message))
            flying = kind == "SET_POSITION_TARGET_LOCAL_NED" and message.time_boot_ms > 0
            log["sent"].append(("flying setpoint" if flying else kind, bus.now))
        return True

    _, plant, medium, agents = _swarm(scenario, personality, tap=watch, bus=bus,
                                      on_ground=True)
    assert medium.finished and all(a.done() for a in agents)
    assert all(v.height == 4.0 and not v.grounded for v in plant.vehicles)
    takeoffs = log["takeoff"]
    assert takeoffs and takeoffs[0][3].param7 == (1504.0 if personality == "px4" else 4.0)
    t_takeoff = takeoffs[0][0]
    flying = [t for t, _, height, m in log["SET_POSITION_TARGET_LOCAL_NED"]
              if m.time_boot_ms > 0]
    climb = 4.0 * 0.95 / (1.5 if personality == "px4" else 2.5)  # s to 95 % of 4 m
    assert flying and min(flying) > t_takeoff + climb
    follow = agents[0].adapter.follow_mode
    if personality == "ardupilot":  # in GUIDED, and nothing streamed while it climbs
        assert takeoffs[0][1] == follow
        order = [kind for kind, *_ in log["sent"]]  # what agent 0 sent, in order
        first = order.index("takeoff")
        climbing = order[first:order.index("flying setpoint")]
        assert "SET_POSITION_TARGET_LOCAL_NED" not in climbing
    else:  # armed, not yet OFFBOARD; OFFBOARD asked for only after the climb
        assert takeoffs[0][1] != follow
        assert min(t for t, *_ in log["set_mode"]) > t_takeoff
    trace = simulate(scenario)
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    assert np.array_equal(x, trace.x)


def test_the_emulator_ends_once_every_agent_said_bye_and_lingers_when_a_bye_is_lost():
    """An agent with its last r says CL_BYE; with every bye in, nobody is left to ask for
    a lost reply again and the emulator ends at once instead of lingering LINGER s. A
    lost bye costs only the linger."""
    from sitl.medium import LINGER

    scenario = load_scenario("static-five", {"duration": 2.0, "coupling": "sampled",
                                             "exchange_period": 0.05})
    bus, _, medium, _ = _swarm(scenario)
    bus.run(medium.done, max_time=bus.now + 10)
    assert medium.byes == set(range(5))
    assert medium.done() and bus.now - medium.finished_at < 0.01

    def lose_a_bye(src, dst, data):
        return not (src == ("agent3", "medium") and b"CL_BYE" in data)

    bus, _, medium, agents = _swarm(scenario, tap=lose_a_bye)
    assert all(a.done() for a in agents) and medium.finished and not medium.done()
    bus.run(medium.done, max_time=bus.now + 10)
    assert medium.byes == {0, 1, 2, 4}
    assert medium.done() and bus.now - medium.finished_at > LINGER


@pytest.mark.parametrize("where, value, ok", [
    ("x", 3.0, True), ("x", -1e6, True), ("x", 1.0000001e6, False), ("x", np.nan, False),
    ("x", -np.inf, False), ("m", np.nan, False), ("m", 1e300, True), ("n", np.inf, False)])
def test_an_agents_state_check_catches_every_kind_of_divergence(where, value, ok):
    """The per-period check that stops a diverged agent by name (Python floats, not NumPy
    reductions: it runs every period): NaN and inf anywhere, |x| beyond CHAOS_LIMIT."""
    from chaoslink.agent import _bounded

    state = {"x": np.array([[0.5, -2.0, 0.1]]), "m": np.array([32.0]), "n": np.array([1.0])}
    state[where].flat[-1] = value
    assert _bounded(state["x"], state["m"], state["n"]) is ok


def test_a_hovering_vehicle_is_held_at_the_sites_altitude_by_the_vertical_setpoint():
    from pymavlink.dialects.v20 import common as mavlink

    scenario = load_scenario("five-robots", {"coupling": "sampled", "exchange_period": 0.05})
    agent = Agent(scenario, 0)
    agent.state = "flying"
    agent.heartbeat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, 12, 0, 0, 0, 3)
    agent.height, agent.climb_rate = 10.0, 0.0  # at the site's altitude (10 m), at rest
    assert agent._hold_altitude() == 0.0 and not np.signbit(agent._hold_altitude())
    agent.height = 9.5
    assert agent._hold_altitude() == pytest.approx(-0.5)  # NED: up is negative
    agent.height, agent.climb_rate = 10.0, 0.5
    assert agent._hold_altitude() == pytest.approx(0.7)  # rising: brake
    agent.height = 5.0
    assert agent._hold_altitude() == -1.0  # clipped to the acceleration limit
    agent.heartbeat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GROUND_ROVER, 12, 0, 0, 0, 3)
    assert agent._hold_altitude() == 0.0  # a rover has no altitude to hold


class Deaf:
    """A bus tap: from the emulator's period ``after`` on, it hears no agent for
    ``seconds`` of the bus's clock (an overloaded machine, a paused process)."""

    def __init__(self, bus: Bus, after: int = 20, seconds: float = 4.0) -> None:
        self.bus, self.after, self.seconds = bus, after, seconds
        self.since: float | None = None  # when it stopped hearing them

    def __call__(self, src, dst, data) -> bool:
        if dst != ("medium", "agents") or self.bus.services["medium"].tick < self.after:
            return True
        if self.since is None:
            self.since = self.bus.now
        return not self.since <= self.bus.now < self.since + self.seconds


def test_a_real_time_emulator_left_far_behind_skips_to_the_agents_and_goes_on():
    """The emulator hears nothing for 4 s (80 periods: an overloaded machine, a paused
    process) while the agents fly on their clock. Their samples are then more than
    WINDOW periods ahead of it; rather than dropping them for ever (a stalled swarm), it
    skips to their period, counts what it skipped, and relays again to the end."""
    from sitl.medium import WINDOW

    scenario = load_scenario("static-five", {"duration": 12.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus = Bus()
    deaf = Deaf(bus)
    bus, _, medium, agents = _swarm(scenario, "px4", lockstep=False, max_time=120.0,
                                    step=0.01, tap=deaf, bus=bus)
    assert medium.finished and all(a.done() for a in agents)
    assert WINDOW < medium.skipped_periods <= 80
    assert medium.summary()["skipped_periods"] == medium.skipped_periods
    resumed = deaf.since + deaf.seconds
    assert all(a.last_r_wall > resumed + 1.0 for a in agents)  # r again, after the gap


def test_periods_an_emulator_skipped_are_a_gap_in_the_merged_recording(tmp_path):
    """The far-behind case with every part recording: the channel has no samples for the
    periods it skipped, which merging with ``gaps`` (as the launcher does when the
    emulator reports skipped periods) keeps whole and marks; without it the parts do
    not line up (the 20-vehicle, 100 Hz benchmark failed so before)."""
    import uuid

    from chaoslink.errors import RecordingError
    from chaoslink.recording import (
        AgentPart,
        ChannelPart,
        PlantPart,
        RunInfo,
        merge_parts,
    )
    from chaoslink.recording import read as read_recording

    scenario = load_scenario("static-five", {"duration": 12.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    rid = str(uuid.uuid4())
    parts = tmp_path / "parts"
    parts.mkdir()
    plant = Plant(scenario, lockstep=False, clock_start=0.0)
    plant.recorder = PlantPart(parts / "plant.rrd", rid, indices=plant.hosted)
    medium = Medium(scenario, lockstep=False, recorder=ChannelPart(parts / "medium.rrd", rid,
                                                                    stats=STATS))
    agents = [Agent(scenario, i, lockstep=False, part=AgentPart(parts / f"agent-{i}.rrd", rid, i))
              for i in range(5)]
    bus = Bus()
    bus.tap = Deaf(bus)
    bus.swarm(plant, medium, agents)
    bus.run(lambda: all(a.done() for a in agents) and medium.finished, max_time=120.0,
            step=0.01)
    assert medium.skipped_periods > 0
    for part in [plant.recorder, medium.recorder, *(a.part for a in agents)]:
        part.close()
    files = sorted(parts.glob("*.rrd"))
    info = RunInfo("static-five", "", {}, "realtime", "test")
    with pytest.raises(RecordingError, match="is not sampled like"):
        merge_parts(tmp_path / "whole.rrd", rid, scenario, files, info)
    merge_parts(tmp_path / "run.rrd", rid, scenario, files, info, gaps=True)
    run = read_recording(tmp_path / "run.rrd")
    [gap] = [g for g in json.loads(run.properties["gaps"]) if g["signal"] == "channel"]
    skipped = medium.skipped_periods * 0.05
    assert gap["to"] - gap["from"] == pytest.approx(skipped, abs=1.0)
    assert np.all(np.isfinite(run.samples.sigma)) and run.samples.t[-1] >= 11.0


def test_one_agent_far_ahead_cannot_move_the_emulators_clock_more_than_half_can():
    from chaoslink.protocol import Endpoint, chaos_tx
    from sitl.medium import WINDOW

    scenario = load_scenario("static-five", {"duration": 60.0, "coupling": "sampled",
                                             "exchange_period": 0.05})
    medium = Medium(scenario, lockstep=False)
    links = [Endpoint(i + 1, 191) for i in range(5)]

    def sample(i, tick):
        data = links[i].encode(chaos_tx(i, tick * 0.05, 0.5, 1.0))
        medium.on_datagram("agents", data, ("127.0.0.1", 9000 + i), 1.0)

    for i in range(5):
        sample(i, 0)
    far = WINDOW + 10
    sample(2, far)  # a stray stamp (or a forged one): dropped, the clock stays
    sample(3, far + 1)
    assert medium.tick == 0 and medium.agents_endpoint.drops["out_of_window"] == 2
    sample(4, far + 2)  # three of five far ahead: the emulator is the one behind
    assert medium.tick == far and medium.skipped_periods == far


def test_real_time_runs_on_the_swarms_clock_not_on_a_vehicle_booted_long_ago():
    """Autopilots stamp telemetry with time since their boot. Vehicles booted ten minutes
    before the run must not make an agent think it is ten minutes late: every period
    runs on time, on the clock the medium starts for everyone."""
    scenario = load_scenario("static-five", {"duration": 4.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus, plant, medium, agents = _swarm(scenario, "px4", lockstep=False, max_time=60.0,
                                        step=0.01, uptime=600.0)
    assert medium.finished and all(a.done() for a in agents)
    assert [a.tick for a in agents] == [80] * 5
    assert sum(a.overruns for a in agents) == 0 and sum(a.missed for a in agents) == 0
    starts = [a.started_wall for a in agents]
    assert max(starts) - min(starts) < 0.02  # one clock for the whole swarm
    assert bus.now < 20.0  # the 4 s of simulation took about 4 s (of the bus's clock)


def _decoded(data: bytes):
    from chaoslink.protocol import Endpoint

    [message] = Endpoint(250, 1).receive(data)
    return message


class Calls:
    """A service whose every call's answer is kept, in order."""

    def __init__(self, inner) -> None:
        self.inner, self.answers = inner, []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def on_datagram(self, link, data, peer, now):
        out = list(self.inner.on_datagram(link, data, peer, now))
        self.answers.append(out)
        return out

    def on_timer(self, now):
        out = list(self.inner.on_timer(now))
        self.answers.append(out)
        return out


def test_in_real_time_a_periods_sample_goes_out_alone_and_first_changing_no_number(
        monkeypatch):
    """In real time every agent's sample is due at the same t_k, and the emulator waits
    for the last of them: an agent computes its chaos half when r_k comes (ahead of t_k)
    and at t_k sends the sample alone, before the period's record and setpoint. The run
    is the same, number for number, as one whose agents compute it all at t_k."""
    scenario = load_scenario("five-robots", {"duration": 3.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.1})

    def run(ahead: bool):
        bus = Bus()
        kept = {}
        add = bus.add

        def wrapped(name, service):
            if name.startswith("agent"):
                service = kept.setdefault(name, Calls(service))
            add(name, service)

        bus.add = wrapped
        with monkeypatch.context() as patch:
            if not ahead:
                patch.setattr(Agent, "_compute_ahead", lambda self, k, r: None)
            _, plant, medium, agents = _swarm(scenario, "px4", lockstep=False, max_time=60.0,
                                              step=0.01, bus=bus)
        assert medium.finished and all(a.done() for a in agents)
        return agents, plant, kept

    from chaoslink.protocol import TX as chaos_tx_name
    from chaoslink.protocol import chaos_name

    agents, plant, kept = run(ahead=True)
    reference, reference_plant, _ = run(ahead=False)
    for a, b in zip(agents, reference):
        assert np.array_equal(np.array(a.samples.x), np.array(b.samples.x))
        assert a.samples.sigma == b.samples.sigma and a.samples.rho == b.samples.rho
        assert a.missed == b.missed and a.tick == b.tick
    assert np.array_equal(plant.p, reference_plant.p)
    for calls in kept.values():
        sending = [out for out in calls.answers
                   if any(link == "medium" and chaos_name(_decoded(data)) == chaos_tx_name
                          for link, data, _ in out)]
        alone = [out for out in sending if len(out) == 1]
        assert len(alone) >= 0.9 * len(sending) > 50  # every period whose r was in time


class Pilot:
    """A ground station on one vehicle's port that reboots it at ``at`` (bus seconds),
    armed and flying: a brown-out, by ArduPilot's force code."""

    def __init__(self, sysid: int, at: float) -> None:
        from chaoslink.protocol import Endpoint

        self.endpoint, self.sysid, self.at = Endpoint(255, 190), sysid, at
        self.sent, self.acks = False, []

    def deadline(self) -> float:
        return float("inf") if self.sent else self.at

    def on_timer(self, now: float):
        from pymavlink.dialects.v20 import common as mavlink

        from sitl.plant import FORCE_REBOOT

        if self.sent or now < self.at:
            return []
        self.sent = True
        reboot = mavlink.MAVLink_command_long_message(
            self.sysid, 1, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 1, 0, 0, 0, 0,
            FORCE_REBOOT, 0)
        return [("vehicle", self.endpoint.encode(reboot), None)]

    def on_datagram(self, link, data, peer, now):
        self.acks += [m.result for m in self.endpoint.receive(data)
                      if m.get_type() == "COMMAND_ACK"]
        return []


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_vehicle_that_reboots_in_flight_is_asked_for_its_streams_and_frame_again(
        personality):
    """Real time: vehicle 1 reboots mid-run (silent 1 s, then disarmed, its stream
    settings forgotten, time_boot_ms from 0, a new EKF origin where it is). The agent and
    the emulator see it (its clock went back; with ArduPilot, which streams nothing
    unasked, first its telemetry going quiet) and ask for their streams again until
    acknowledged; the agent finds the new origin, so its telemetry is back in the site's
    frame; the mode it lost stays lost (the pilot's to give back); the others fly on."""
    from pymavlink.dialects.v20 import common as mavlink

    scenario = load_scenario("three-ellipses", {"duration": 12.0, "coupling": "sampled",
                                                "exchange_period": 0.05,
                                                "record_interval": 0.5})
    scenario = dataclasses.replace(  # 25 m a unit: a vehicle moves metres before its reboot
        scenario, site=Site(scale=25.0))
    bus = Bus()
    pilot = Pilot(2, at=7.0)
    bus.add("pilot", pilot)
    bus.connect(("pilot", "vehicle"), ("plant", "vehicle-1"))
    _, plant, medium, agents = _swarm(scenario, personality, lockstep=False, max_time=120.0,
                                      step=0.01, bus=bus, local_origin="boot")
    assert medium.finished and all(a.done() for a in agents)
    assert pilot.acks == [mavlink.MAV_RESULT_ACCEPTED]
    vehicle, agent = plant.vehicles[1], agents[1]
    assert agent.vehicle_reboots == 1 and medium.vehicle_reboots == 1
    assert agent.mode_losses == 1 and agent.released and not vehicle.armed
    assert 4.0 * 1e3 < vehicle.clock_ms  # (the reboot came after the clock had started)
    # asked again and acknowledged: the plant holds each part's intervals once more
    period = scenario.exchange_period
    assert vehicle.peers[("agent1", "vehicle")].intervals[
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == pytest.approx(period)
    assert vehicle.peers[("medium", "vehicle-1")].intervals[
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] == pytest.approx(period)
    assert agent.streams_set == 2 and medium.subscribed[1] == 2
    # the new origin found: the last telemetry is where the plant has the vehicle
    assert not agent.relocating
    moved = float(np.hypot(*(plant.local_origin[1] - plant.home[1]))) * plant.site.scale
    assert moved > 1.0  # metres from where it booted first: not the old frame
    assert np.allclose(agent.origin[0], plant.local_origin[1], atol=0.01)
    assert np.allclose(agent.last_local[1] + agent.origin[0], plant.p[1], atol=0.01)
    assert [a.vehicle_reboots for a in agents] == [0, 1, 0]
    assert [a.mode_losses for a in agents] == [0, 1, 0]


class _Rows:
    """A recording part that keeps what the emulator records (its positions)."""

    def __init__(self) -> None:
        self.p = {}

    def warm(self, *row) -> None:
        pass

    def add(self, t, p, a, stats) -> None:
        self.p[round(t, 9)] = np.array(p)

    def idle(self) -> None:
        pass


def _asked_interval(medium) -> float:
    """The interval (µs) the emulator's first request asks vehicle 0 for positions at."""
    decoder = ardupilotmega.MAVLink(None)
    for link, data, _ in medium._hello():
        message = decoder.parse_char(bytearray(data))
        if link == "vehicle-0" and message.get_type() == "COMMAND_LONG":
            assert message.param1 == ardupilotmega.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
            return message.param2
    raise AssertionError("no position request")


def test_a_real_time_emulator_asks_positions_at_its_rate_and_dead_reckons_them_to_r():
    """Real time at 100 Hz: positions are asked for at 20 Hz (lockstep: every period) and
    each fix is carried on by its velocity to when r is computed, at most two intervals.
    A vehicle flying at (3, -4) m/s, its fix 40 ms old when r is computed: the fix as it
    is would be 20 cm off, carried on it is within the GLOBAL_POSITION_INT resolution."""
    from chaoslink.exchange import site_of
    from chaoslink.protocol import chaos_tx
    from chaoslink.wire import from_global, to_global

    scenario = load_scenario("static-five", {"duration": 10.0, "coupling": "sampled",
                                             "exchange_period": 0.01, "record_interval": 0.01})
    assert _asked_interval(Medium(scenario)) == pytest.approx(0.01 * 1e6)  # lockstep
    assert _asked_interval(Medium(scenario, lockstep=False)) == pytest.approx(0.05 * 1e6)
    assert _asked_interval(Medium(scenario, lockstep=False, position_rate=500.0)) == \
        pytest.approx(0.01 * 1e6)  # never faster than the exchange
    with pytest.raises(ValueError, match="position rate"):
        Medium(scenario, lockstep=False, position_rate=float("nan"))
    for scale in (1.0, 2.0):  # the vehicles' clock runs time_scale times the wall's
        medium = Medium(scenario, lockstep=False, time_scale=scale, recorder=_Rows())
        site = site_of(scenario)
        start = np.array([[100.0 + 10 * i, 200.0] for i in range(5)])
        velocity = np.array([3.0, -4.0])  # workspace (y, z) per second: identity site
        vehicles = [Endpoint(i + 1, 1) for i in range(5)]
        agents = [Endpoint(i + 1, 191) for i in range(5)]

        def fix(i, came):
            lat, lon, alt = (int(c[i]) for c in to_global(start, site))
            vn, ve = velocity[1] * 100, velocity[0] * 100  # cm/s, north and east
            message = ardupilotmega.MAVLink_global_position_int_message(
                0, lat, lon, alt, 10_000, int(vn), int(ve), 0, 65535)
            medium.on_datagram(f"vehicle-{i}", vehicles[i].encode(message), None, came)

        def relay(tick, now):
            for i in range(5):
                data = agents[i].encode(chaos_tx(i, tick * 0.01, 0.5, 1.0))
                medium.on_datagram("agents", data, ("127.0.0.1", 9000 + i), now)
            return medium.recorder.p[round(tick * 0.01, 9)]

        for i in range(5):
            fix(i, came=10.0)
        exact = from_global(*to_global(start, site), site)  # the fix as the medium reads it
        age = 0.04 / scale  # wall s
        p = relay(0, 10.0 + age)
        assert np.abs(exact + velocity * 0.04 - p).max() < 2e-3  # carried on
        assert np.linalg.norm(exact - p, axis=1).min() > 0.19  # the fix alone: 5 m/s × 40 ms
        p = relay(1, 10.0 + 5.0)  # five seconds without a fix: carried on two intervals
        assert np.abs(exact + velocity * 0.1 - p).max() < 2e-3


@pytest.mark.parametrize("rate", ["0", "-5", "nan", "inf"])
def test_the_emulator_refuses_a_position_rate_that_is_not_a_positive_number(rate, capsys):
    from sitl.medium import main

    with pytest.raises(SystemExit) as exit_:
        main(["--scenario", "static-five", "--realtime", "--position-rate", rate])
    assert exit_.value.code == 2
    assert "--position-rate" in capsys.readouterr().err


def test_a_real_time_agent_flies_on_telemetry_at_its_rate_dead_reckoned_to_each_period(
        monkeypatch):
    """Real time at 100 Hz: an agent asks for its telemetry at 20 Hz (the plant streams
    it so) and flies period k on the latest, carried on to t_k by its velocity and the
    accelerations it commanded since. Against the plant's own state at each t_k, the
    carried-on telemetry is within float32's rounding; the latest as it is, tens of
    times further off. (A vehicle whose reported velocity is the formation kind's is not
    dead-reckoned: its telemetry comes every period.)"""
    scenario = load_scenario("five-robots", {"duration": 2.0, "coupling": "sampled",
                                             "exchange_period": 0.01, "record_interval": 0.1})
    truth, used, raw = {}, [], []
    record, reckoned = Plant._record, Agent._reckoned

    def plant_record(self, t):
        truth[round(t / 0.01)] = (self.p.copy(), self.v.copy())
        return record(self, t)

    def agent_reckoned(self, telem, k, fix_wall):
        memo, self.reckoning = self.reckoning, None
        whole = reckoned(self, telem, k, fix_wall)  # the whole way from the fix, to compare
        self.reckoning = memo
        out = reckoned(self, telem, k, fix_wall)  # on from where the last call left it
        # the same but for rounding (a fix right at a period's start: one step or two)
        assert np.abs(out.p - whole.p).max() < 1e-12 and np.abs(out.v - whole.v).max() < 1e-12
        used.append((self.i, k, out))
        raw.append((self.i, k, telem))
        return out

    monkeypatch.setattr(Plant, "_record", plant_record)
    monkeypatch.setattr(Agent, "_reckoned", agent_reckoned)
    _, _, medium, agents = _swarm(scenario, "px4", lockstep=False, max_time=60.0,
                                  step=0.002)
    assert medium.finished and all(a.done() for a in agents)
    assert {a.telemetry_interval for a in agents} == {0.05}

    def errors(seen):
        p_err, v_err = [], []
        for i, k, telem in seen:
            if k in truth and k > 10:
                p, v = truth[k]
                p_err.append(np.abs(telem.p[0] - p[i]).max())
                v_err.append(np.abs(telem.v[0] - v[i]).max())
        return np.array(p_err), np.array(v_err)

    p_used, v_used = errors(used)
    p_raw, v_raw = errors(raw)
    # every agent's periods that fly on it (a setpoint's: one in five) after the first
    assert len(p_used) > 5 * 150 // 5 and all(k % 5 == 0 for _, k, _ in used)
    print(f"position error: carried on {np.median(p_used):.2e} (max {p_used.max():.2e}), "
          f"as it came {np.median(p_raw):.2e}; velocity {np.median(v_used):.2e} and "
          f"{np.median(v_raw):.2e}")
    assert p_used.max() < 1e-4 and v_used.max() < 1e-4
    assert np.median(p_raw) > 20 * np.median(p_used)
    formation = load_scenario("formation", {"coupling": "sampled", "exchange_period": 0.01})
    assert Agent(formation, 0, lockstep=False).telemetry_interval == 0.01
    assert Medium(formation, lockstep=False).position_interval == 0.01


@pytest.mark.parametrize("lockstep", [False, True])
def test_the_vehicles_telemetry_is_spread_over_the_periods_of_its_interval(lockstep):
    """Real time at 100 Hz, telemetry at 20 Hz: each period carries one vehicle's
    LOCAL_POSITION_NED and GLOBAL_POSITION_INT of five-robots' five, each vehicle's
    every fifth period (from period i mod 5 on), not all five vehicles' in one period
    of every five. Lockstep: every vehicle's every period, as before."""
    scenario = load_scenario("five-robots", {"duration": 1.0, "coupling": "sampled",
                                             "exchange_period": 0.01, "record_interval": 0.1})
    bus, parser = Bus(), ardupilotmega.MAVLink(None)
    parser.robust_parsing = True
    sent = collections.defaultdict(list)  # (message, vehicle) -> periods it left the plant

    def watch(src, dst, data):
        plant = bus.services.get("plant")
        if src[0] == "plant" and plant is not None and plant.started:
            for message in parser.parse_buffer(data) or []:
                kind = message.get_type()
                if kind in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
                    sent[kind, message.get_srcSystem() - 1].append(round(plant.sim / 0.01))

    _, _, medium, agents = _swarm(scenario, "px4", tap=watch, bus=bus, lockstep=lockstep,
                                  max_time=60.0, step=0.002)
    assert medium.finished and all(a.done() for a in agents)
    for kind in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
        for i in range(5):
            periods = sorted(set(sent[kind, i]))
            assert len(periods) >= (90 if lockstep else 18)
            if lockstep:
                assert np.all(np.diff(periods) == 1)
            else:
                assert periods[0] == i and np.all(np.diff(periods) == 5)


def test_a_real_time_agent_streams_its_setpoints_at_its_rate_each_flown_until_the_next(
        monkeypatch):
    """Real time at 100 Hz: an agent sends a setpoint every fifth period at 20 Hz (each
    for the five periods it is flown), and its vehicle flies within millimetres of where
    one every period takes it (five-robots: a leader followed, obstacles pushing away).
    Lockstep, the formation law and tracks keep every period's."""
    scenario = load_scenario("five-robots", {"duration": 2.0, "coupling": "sampled",
                                             "exchange_period": 0.01, "record_interval": 0.1})
    setpoint, init = Plant._setpoint, Agent.__init__
    flown = {}
    for rate in (100.0, 20.0):
        stamps = []

        def counted(self, vehicle, sp, now, stamps=stamps):
            if sp.time_boot_ms > 0:  # in flight (the hold setpoints before it: stamped 0)
                stamps.append((vehicle.index, sp.time_boot_ms))
            return setpoint(self, vehicle, sp, now)

        def at_rate(self, *args, rate=rate, **kwargs):
            init(self, *args, setpoint_rate=rate, **kwargs)

        monkeypatch.setattr(Plant, "_setpoint", counted)
        monkeypatch.setattr(Agent, "__init__", at_rate)
        _, plant, medium, agents = _swarm(scenario, "px4", lockstep=False, max_time=60.0,
                                          step=0.002)
        assert medium.finished and all(a.done() for a in agents)
        every = round(100.0 / rate)
        assert {a.setpoint_every for a in agents} == {every}
        for i in range(scenario.n_agents):
            ms = np.array([m for j, m in stamps if j == i])
            assert len(ms) == 200 // every and np.all(np.diff(ms) == 10 * every)
        flown[rate] = plant.p.copy()
    monkeypatch.undo()
    start = Plant(scenario, lockstep=False, clock_start=0.0).p
    moved = np.linalg.norm(flown[100.0] - start, axis=1)
    apart = np.linalg.norm(flown[20.0] - flown[100.0], axis=1)
    print(f"moved {moved.round(4)} m; 20 Hz from 100 Hz: {apart.round(5)} m")
    assert moved.max() > 0.04 and np.all(apart < 0.05 * moved.max())
    assert ex.setpoint_every("leader", 0.01, False, 30.0) == 3
    assert ex.setpoint_every("leader", 0.01, False, 500.0) == 1  # at most one a period
    assert ex.setpoint_every("leader", 0.01, True, 20.0) == 1
    for kind in ("formation", "tracks"):
        assert ex.setpoint_every(kind, 0.01, False, 20.0) == 1
    with pytest.raises(ValueError, match="setpoint rate must be a positive"):
        Agent(scenario, 0, lockstep=False, setpoint_rate=0.0)


def test_in_real_time_the_recording_goes_out_between_the_exchanges_not_in_them(
        tmp_path, monkeypatch):
    """A real-time agent sends its recording only once its period's r is in and its rest
    done, with half a period or more to its next sample; the emulator only with no
    period collecting samples. (A send takes 0.3-4 ms of wall time in a loaded swarm;
    one that ran into the next sample held up every agent's period.) Rows come due by
    their age, at any wake-up; they wait for the next quiet one, a period at most."""
    import time

    from chaoslink import recording
    from chaoslink.recording import AgentPart, ChannelPart

    bus = Bus()
    monkeypatch.setattr(time, "monotonic", lambda: bus.now)  # the parts' clock: the bus's
    monkeypatch.setattr(recording, "OVERDUE", 1e9)  # (quiet or nothing: never overdue)
    scenario = load_scenario("static-five", {"duration": 4.0, "coupling": "sampled",
                                             "exchange_period": 0.05,
                                             "record_interval": 0.1})
    age = 0.23  # s, max_age: not a multiple of the period, so rows fall due anywhere
    plant = Plant(scenario, lockstep=False, clock_start=0.0)
    medium = Medium(scenario, lockstep=False,
                    recorder=ChannelPart(tmp_path / "medium.rrd", "rid", stats=STATS,
                                         max_age=age))
    agents = [Agent(scenario, i, lockstep=False,
                    part=AgentPart(tmp_path / f"agent-{i}.rrd", "rid", i, max_age=age))
              for i in range(scenario.n_agents)]
    seen = {"agent": [], "medium": []}
    waited = {"agent": [], "medium": []}

    def watch(kind, part, quiet):
        send_one, batch = part._send_one, part._batch

        def sending(**kw):
            seen[kind].append(quiet())
            send_one(**kw)

        def batching():
            if part.rows:
                waited[kind].append(bus.now - part.oldest)
            batch()
        part._send_one, part._batch = sending, batching

    agent = agents[2]
    watch("agent", agent.part, lambda: (
        agent.state != "flying" or agent.started_wall is None or
        (agent.tick in agent.signal and agent.rest is None
         and agent._wall_of(agent.tick) - bus.now >= agent.grace)))
    watch("medium", medium.recorder, lambda: not medium.first_arrival)
    def idle_after(service, name):  # idle after every call, as serve calls it
        inner = getattr(service, name)

        def after(*args):
            out = inner(*args)
            service.idle()
            return out
        setattr(service, name, after)

    for service in [medium, *agents]:
        idle_after(service, "on_datagram")
        idle_after(service, "on_timer")
    bus.swarm(plant, medium, agents)
    bus.run(lambda: all(a.done() for a in agents) and medium.finished, max_time=60.0,
            step=0.01)
    assert len(seen["agent"]) >= 10 and all(seen["agent"])
    assert len(seen["medium"]) >= 10 and all(seen["medium"])
    for kind, ages in waited.items():  # due at max_age; sent at the first quiet wake-up
        assert max(ages) <= age + 2 * 0.05 + 0.01 + 1e-9, kind
