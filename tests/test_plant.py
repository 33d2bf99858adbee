"""The SITL plant as an autopilot, driven sans-I/O the way a ground station drives it."""

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from chaoslink import load
from chaoslink.protocol import Endpoint
from chaoslink.simulate import prepare
from chaoslink.vehicle import ARDUPILOT_ROVER, ARMED, PX4, VELOCITY_ONLY, adapter_for
from chaoslink.wire import Site
from sitl.plant import POSITION_FIELDS, Plant, Streams

ACCEPTED, DENIED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED


class Gcs:
    """One peer of one vehicle port: sends commands, keeps what the plant sends it."""

    def __init__(self, plant, name="gcs", index=0):
        self.plant, self.name, self.link = plant, name, f"vehicle-{index}"
        self.endpoint = Endpoint(255, 190)
        self.inbox = []

    def send(self, message, now):
        self._take(self.plant.on_datagram(self.link, self.endpoint.encode(message), self.name,
                                          now))

    def tick(self, now):
        self._take(self.plant.on_timer(now))

    def _take(self, out):
        for link, data, peer in out:
            if link == self.link and peer in (None, self.name):
                self.inbox.extend(self.endpoint.receive(data))

    def command(self, command, *params, now=0.0):
        params = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *params), now)
        acks = [m for m in self.inbox if m.get_type() == "COMMAND_ACK" and m.command == command]
        return acks[-1].result

    def velocity(self, north, east, now):
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            int(now * 1e3), 1, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, 0, 0, 0,
            north, east, 0, 0, 0, 0, 0, 0), now)

    def last(self, kind):
        found = [m for m in self.inbox if m.get_type() == kind]
        return found[-1] if found else None

    def count(self, kind):
        return sum(m.get_type() == kind for m in self.inbox)


def _plant(personality="px4", scenario="five-robots", **options):
    return Plant(load(scenario), personality=personality, lockstep=False, free_run=True,
                 **options)


def _fly(gcs, t0, t1, north=1.0, east=0.0, rate=10.0):
    """Stream velocity setpoints at ``rate`` Hz from t0 to t1, with the plant's timers."""
    t = t0
    while t < t1:
        gcs.velocity(north, east, t)
        gcs.tick(t)
        t = round(t + 1.0 / rate, 9)
    return t


def _offboard(gcs, now):
    return gcs.command(mavlink.MAV_CMD_DO_SET_MODE, *PX4.set_mode(), now=now)


@pytest.mark.parametrize("personality, autopilot", [
    ("px4", mavlink.MAV_AUTOPILOT_PX4), ("ardupilot", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)])
def test_heartbeat_carries_the_personality(personality, autopilot):
    plant = _plant(personality)
    gcs = Gcs(plant)
    gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0.0)
    gcs.tick(0.0)
    hb = gcs.last("HEARTBEAT")
    assert hb.autopilot == autopilot and hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert not hb.base_mode & ARMED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == ACCEPTED
    assert gcs.last("HEARTBEAT").base_mode & ARMED  # announced at once, not a second later


def test_px4_offboard_is_refused_until_setpoints_have_streamed_for_a_second():
    plant = _plant("px4")
    gcs = Gcs(plant)
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, now=0.0) == ACCEPTED
    assert _offboard(gcs, 0.0) == DENIED
    t = _fly(gcs, 0.0, 0.5)
    assert _offboard(gcs, t) == DENIED
    t = _fly(gcs, t, 1.2)
    assert _offboard(gcs, t) == ACCEPTED
    assert gcs.last("HEARTBEAT").custom_mode == PX4.follow_mode


def test_setpoints_move_the_vehicle_only_when_armed_in_the_follow_mode():
    plant = _plant("px4")
    gcs = Gcs(plant)
    start = plant.p[0].copy()
    t = _fly(gcs, 0.0, 1.5)
    assert np.allclose(plant.p[0], start)  # disarmed: streamed but not followed
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, now=t)
    t = _fly(gcs, t, 2.5)
    assert np.allclose(plant.p[0], start)  # armed but not in OFFBOARD
    assert _offboard(gcs, t) == ACCEPTED
    _fly(gcs, t, t + 4.0, north=1.0)
    moved = plant.p[0] - start
    assert moved[1] > 2.5 and abs(moved[0]) < 1e-9  # north is the workspace's z
    assert plant.v[0][1] == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("personality, timeout", [("px4", 0.5), ("ardupilot", 3.0)])
def test_setpoint_timeout_holds_the_vehicle(personality, timeout):
    plant = _plant(personality)
    gcs = Gcs(plant)
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, now=0.0)
    t = _fly(gcs, 0.0, 1.2)
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, *plant.vehicles[0].adapter.set_mode(),
                       now=t) == ACCEPTED
    t = _fly(gcs, t, t + 3.0)
    assert plant.v[0][1] > 0.9
    quiet = t + 0.8 * timeout
    gcs.tick(quiet)
    assert not plant.vehicles[0].holding and plant.v[0][1] > 0.5 * math.exp(-0.8 * timeout / 0.5)
    gcs.tick(t + timeout + 4.0)
    assert plant.vehicles[0].holding and abs(plant.v[0][1]) < 0.01
    follow = plant.vehicles[0].adapter.follow_mode
    assert (plant.vehicles[0].mode != follow) == (personality == "px4")  # PX4 leaves OFFBOARD


def test_streams_are_per_peer_and_ardupilot_streams_nothing_until_asked():
    plant = _plant("ardupilot")
    agent, medium = Gcs(plant, "agent"), Gcs(plant, "medium")
    for peer in (agent, medium):
        peer.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0.0)
    for k in range(20):
        agent.tick(k * 0.1)
    assert agent.count("LOCAL_POSITION_NED") == 0 and agent.count("GLOBAL_POSITION_INT") == 0
    assert agent.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                         mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 200_000, now=2.0) == ACCEPTED
    assert agent.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                         mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, math.inf, now=2.0) == DENIED
    for k in range(21, 61):
        agent.tick(k * 0.1)
        medium.tick(k * 0.1)
    assert 18 <= agent.count("LOCAL_POSITION_NED") <= 22
    assert medium.count("LOCAL_POSITION_NED") == 0 and agent.count("GLOBAL_POSITION_INT") == 0
    assert medium.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                          mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now=6.0) == ACCEPTED
    version = medium.last("AUTOPILOT_VERSION")
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert agent.last("AUTOPILOT_VERSION") is None
    assert medium.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 12345, now=6.0) == \
        mavlink.MAV_RESULT_UNSUPPORTED


def test_a_stream_turned_off_and_back_to_its_default_mid_flight_is_so_at_once():
    """What a peer asks changes what is streamed from the next message on (the plant
    works out its streams again after a command or a new peer, not every period), and
    only for it; a peer that comes mid-flight is streamed to from then on."""
    plant = _plant("px4")  # PX4: its default streams, 10 Hz, to any peer
    agent, medium = Gcs(plant, "agent"), Gcs(plant, "medium")
    for peer in (agent, medium):
        peer.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0.0)

    def both(out):  # what the plant sends, to whichever of the two it is for
        agent._take(out)
        medium._take(out)

    def interval(microseconds, now):  # the agent's ask for LOCAL_POSITION_NED, acked
        ask = mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, microseconds, 0, 0, 0, 0, 0)
        both(plant.on_datagram(agent.link, agent.endpoint.encode(ask), agent.name, now))
        assert agent.last("COMMAND_ACK").result == ACCEPTED

    def fly(first, last):  # 0.1 s ticks: how many LOCAL_POSITION_NED each peer got
        before = agent.count("LOCAL_POSITION_NED"), medium.count("LOCAL_POSITION_NED")
        for k in range(first, last):
            both(plant.on_timer(k * 0.1 + 0.05))  # (between its 0.1 s streams' times)
        return (agent.count("LOCAL_POSITION_NED") - before[0],
                medium.count("LOCAL_POSITION_NED") - before[1])

    # 2 s at 10 Hz each time (± the one due as a phase begins or ends)
    got = fly(1, 21)
    assert 19 <= got[0] <= 21 and abs(got[0] - got[1]) <= 1
    interval(-1, 2.1)  # off
    got = fly(21, 41)
    assert got[0] == 0 and 19 <= got[1] <= 21
    interval(0, 4.1)  # back to the default
    got = fly(41, 61)
    assert 19 <= got[0] <= 21 and abs(got[0] - got[1]) <= 1
    late = Gcs(plant, "late")  # a peer that comes mid-flight has the defaults at once
    late.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 6.1)
    for k in range(61, 81):
        late._take(plant.on_timer(k * 0.1 + 0.05))
    assert 19 <= late.count("LOCAL_POSITION_NED") <= 21


def _local_from_fix(lat_e7, lon_e7, origin):
    """North/east of a fix from the origin, WGS84 radii of curvature (independent of pymap3d)."""
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    phi = math.radians(origin[0])
    meridian = a * (1 - e2) / (1 - e2 * math.sin(phi) ** 2) ** 1.5
    normal = a / math.sqrt(1 - e2 * math.sin(phi) ** 2)
    north = math.radians(lat_e7 / 1e7 - origin[0]) * meridian
    east = math.radians(lon_e7 / 1e7 - origin[1]) * normal * math.cos(phi)
    return north, east


def test_global_position_is_the_workspace_position_on_the_scenario_site():
    scenario = load("five-robots")
    plant = Plant(scenario, personality="px4", lockstep=False, free_run=True)
    gcs = Gcs(plant, index=3)
    gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0.0)
    for k in range(3):
        gcs.tick(k * 0.1)
    fix = gcs.last("GLOBAL_POSITION_INT")
    local = gcs.last("LOCAL_POSITION_NED")
    north, east = _local_from_fix(fix.lat, fix.lon, plant.site.origin)
    y, z = plant.p[3]
    assert north == pytest.approx(z, abs=0.03) and east == pytest.approx(y, abs=0.03)
    assert (local.x, local.y) == pytest.approx((z, y), abs=1e-4)
    assert fix.relative_alt == round(plant.site.altitude * 1e3)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_entering_the_follow_mode_flies_the_stream_on_px4_and_holds_on_ardupilot(personality):
    plant = _plant(personality)
    gcs = Gcs(plant)
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, now=0.0)
    t = _fly(gcs, 0.0, 1.2, north=1.0)
    mode = plant.vehicles[0].adapter.set_mode()
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, *mode, now=t) == ACCEPTED
    gcs.tick(t + 0.3)  # no new setpoint yet, inside the timeout
    assert not plant.vehicles[0].holding
    assert (plant.v[0][1] > 0.3) == (personality == "px4")


@pytest.mark.parametrize("personality, text", [
    ("ardupilot", "PreArm: Need Position Estimate"),
    ("px4", "Arming denied: no valid position estimate")])
def test_arming_is_refused_until_the_position_estimate_and_accepted_after(personality, text):
    plant = _plant(personality, position_delay=20.0)
    gcs = Gcs(plant)
    gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0.0)
    for t in (0.0, 5.0, 10.0):
        gcs.tick(t)
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, now=10.0) == \
        mavlink.MAV_RESULT_FAILED
    said = [bytes(m.text).decode() if not isinstance(m.text, str) else m.text
            for m in gcs.inbox if m.get_type() == "STATUSTEXT"]
    assert said == [text] and not gcs.last("HEARTBEAT").base_mode & ARMED
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                       mavlink.MAVLINK_MSG_ID_HOME_POSITION, now=10.0) == \
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert gcs.count("HOME_POSITION") == 0  # home is set on the estimate
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                       mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, now=10.0) == ACCEPTED
    assert gcs.count("LOCAL_POSITION_NED") >= 1  # the AHRS's position streams from boot
    gcs.tick(20.0)
    assert gcs.count("HOME_POSITION") == 1
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, now=20.0) == ACCEPTED
    assert gcs.last("HEARTBEAT").base_mode & ARMED and plant.arming_refused == 1


def test_an_ardupilot_rover_says_so_and_follows_in_guided_15():
    plant = _plant("ardupilot", frame="rover")
    gcs = Gcs(plant)
    gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0.0)
    gcs.tick(0.0)
    hb = gcs.last("HEARTBEAT")
    assert hb.type == mavlink.MAV_TYPE_GROUND_ROVER and adapter_for(hb) is ARDUPILOT_ROVER
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, now=0.0) == ACCEPTED
    custom = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, custom, 4.0, now=0.0) == ACCEPTED
    assert not plant.vehicles[0].following  # 4 is HOLD on a rover, GUIDED on a copter
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, *ARDUPILOT_ROVER.set_mode(), now=0.0) \
        == ACCEPTED
    assert gcs.last("HEARTBEAT").custom_mode == 15 and plant.vehicles[0].following
    before = plant.p[0].copy()
    _fly(gcs, 0.0, 2.0, north=1.0)
    assert plant.p[0][1] - before[1] > 0.5  # it drove north


@pytest.mark.parametrize("autopilot, kind, name", [
    (mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_TYPE_GROUND_ROVER, "px4"),
    (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_QUADROTOR, "ardupilot"),
    (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_HEXAROTOR, "ardupilot"),
    (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_GROUND_ROVER, "ardupilot-rover"),
    (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_SURFACE_BOAT, "ardupilot-rover"),
    (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_FIXED_WING, "ardupilot-plane")])
def test_the_adapter_follows_the_autopilot_and_the_vehicle_type(autopilot, kind, name):
    adapter = adapter_for(mavlink.MAVLink_heartbeat_message(kind, autopilot, 0, 0, 0, 3))
    assert adapter.name == name
    assert adapter.follow_mode == {"px4": PX4.follow_mode, "ardupilot": 4}.get(name, 15)


@pytest.mark.parametrize("personality, streams", [("ardupilot", True), ("px4", False)])
def test_request_data_stream_starts_ardupilots_position_group(personality, streams):
    """ArduPilot streams by group at a rate (what MAVProxy asks for); PX4 ignores it."""
    plant = _plant(personality)
    gcs = Gcs(plant)
    gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0.0)
    for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                   mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
        gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1.0, now=0.0)  # all off
    gcs.send(mavlink.MAVLink_request_data_stream_message(
        1, 1, mavlink.MAV_DATA_STREAM_POSITION, 5, 1), 0.0)
    t = 0.0
    while t < 2.0:
        gcs.tick(t)
        t = round(t + 0.01, 9)
    assert (gcs.count("GLOBAL_POSITION_INT") >= 9) == streams  # 5 Hz for 2 s
    assert (gcs.count("LOCAL_POSITION_NED") >= 9) == streams
    gcs.send(mavlink.MAVLink_request_data_stream_message(
        1, 1, mavlink.MAV_DATA_STREAM_POSITION, 5, 0), t)
    before = gcs.count("GLOBAL_POSITION_INT")
    for k in range(100):
        gcs.tick(t + 0.01 * k)
    assert gcs.count("GLOBAL_POSITION_INT") == before  # stopped


def _height(gcs, now=0.0):
    gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                now=now)
    return -gcs.last("LOCAL_POSITION_NED").z


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_copter_on_the_ground_follows_nothing_until_it_has_taken_off(personality):
    plant = _plant(personality, on_ground=True)
    gcs = Gcs(plant)
    takeoff = mavlink.MAV_CMD_NAV_TAKEOFF
    gcs.tick(0.0)
    assert _height(gcs) == 0.0
    assert gcs.command(takeoff, 0, 0, 0, math.nan, 0, 0, 5.0, now=0.0) == \
        mavlink.MAV_RESULT_FAILED  # not armed
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, now=0.0) == ACCEPTED
    adapter = plant.vehicles[0].adapter
    if personality == "ardupilot":  # GUIDED first: ArduCopter takes off in GUIDED only
        assert gcs.command(takeoff, 0, 0, 0, math.nan, 0, 0, 5.0, now=0.0) == \
            mavlink.MAV_RESULT_FAILED
        assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, *adapter.set_mode(), now=0.0) == ACCEPTED
        assert not plant.vehicles[0].following  # in GUIDED, but on the ground
        param7 = 5.0  # above home
    else:
        param7 = 1500.0 + 5.0  # PX4: above mean sea level (the site's origin is at 1500 m)
    assert gcs.command(takeoff, 0, 0, 0, math.nan, 0, 0, param7, now=0.0) == ACCEPTED
    rate = 1.5 if personality == "px4" else 2.5
    gcs.tick(1.0)
    assert _height(gcs, 1.0) == pytest.approx(rate)
    gcs.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                  mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                                                  0, 0, 0, 0, 0, 0), 1.0)
    assert gcs.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF
    gcs.tick(5.0)
    assert _height(gcs, 5.0) == pytest.approx(5.0)
    gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                now=5.0)
    fix = gcs.last("GLOBAL_POSITION_INT")
    assert fix.relative_alt == 5000 and fix.alt == 1_505_000
    if personality == "px4":  # AUTO_TAKEOFF ends in AUTO_LOITER; then OFFBOARD as ever
        assert gcs.last("HEARTBEAT").custom_mode == adapter.hold_mode
        _fly(gcs, 5.0, 6.5, north=0.0)
        assert _offboard(gcs, 6.5) == ACCEPTED
    assert plant.vehicles[0].following
    assert gcs.command(takeoff, 0, 0, 0, math.nan, 0, 0, param7, now=7.0) == \
        mavlink.MAV_RESULT_FAILED  # flying already


def test_a_rover_takes_no_takeoff_and_on_ground_is_for_copters():
    plant = _plant("ardupilot", frame="rover")
    gcs = Gcs(plant)
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == \
        mavlink.MAV_RESULT_UNSUPPORTED
    with pytest.raises(ValueError, match="only a copter"):
        _plant("ardupilot", frame="rover", on_ground=True)


def test_a_plant_hosting_part_of_a_swarm_keeps_each_vehicles_index():
    scenario = load("five-robots")
    plant = _plant("px4", hosted=[3, 4])
    assert [v.index for v in plant.vehicles] == [3, 4] and plant.p.shape == (2, 2)
    gcs = Gcs(plant, index=4)
    gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0.0)
    gcs.tick(0.0)
    hb = [m for m in gcs.inbox if m.get_type() == "HEARTBEAT"]
    assert hb and {m.get_srcSystem() for m in hb} == {5}
    gcs.send(mavlink.MAVLink_command_long_message(5, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                  mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                                  0, 0, 0, 0, 0, 0), 0.0)
    local = gcs.last("LOCAL_POSITION_NED")
    start = prepare(scenario).initial.p[4]  # vehicle 4's start, as the whole swarm's plant
    assert (local.y, local.x) == pytest.approx(tuple(start), abs=1e-4)  # east y, north z
    with pytest.raises(ValueError, match="distinct indices"):
        _plant("px4", hosted=[1, 1])
    with pytest.raises(ValueError, match="distinct indices"):
        _plant("px4", hosted=[5])


def test_uptime_shifts_time_boot_ms_in_real_time_only():
    plant = _plant("px4", uptime=600.0)
    gcs = Gcs(plant)
    gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0.0)
    gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert gcs.last("LOCAL_POSITION_NED").time_boot_ms >= 600_000
    with pytest.raises(ValueError, match="uptime needs the real-time clock"):
        Plant(load("five-robots"), lockstep=True, uptime=600.0)


def test_a_reboot_silences_the_vehicle_then_it_boots_afresh():
    """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, as autopilots take it: refused armed (unless
    forced, ArduPilot's 20190226) and in lockstep (time_boot_ms is its clock); accepted,
    the vehicle hears and says nothing for REBOOT_S, then is back disarmed, in its first
    mode, with time_boot_ms from 0 and the peer's stream settings forgotten."""
    from sitl.plant import FORCE_REBOOT, REBOOT_S

    reboot = mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
    lockstep = Gcs(Plant(load("five-robots"), lockstep=True))
    assert lockstep.command(reboot, 1) == DENIED
    plant = _plant("ardupilot", uptime=100.0)
    gcs = Gcs(plant)
    gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1e5,
                now=0.5)
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, now=1.0)
    assert gcs.command(reboot, 1, now=2.0) == DENIED
    assert gcs.last("STATUSTEXT").text == "Disarm before reboot"
    assert gcs.command(reboot, 0, now=2.0) == mavlink.MAV_RESULT_UNSUPPORTED  # (no shutdown)
    assert gcs.command(reboot, 1, 0, 0, 0, 0, FORCE_REBOOT, now=3.0) == ACCEPTED
    before = len(gcs.inbox)
    gcs.tick(3.0 + REBOOT_S / 2)
    gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 3.0 + REBOOT_S / 2)
    assert len(gcs.inbox) == before  # down: nothing out, nothing heard
    assert plant.vehicles[0].endpoint.drops["rebooting"] == 1
    back = 3.0 + REBOOT_S + 0.1
    gcs.tick(back)
    gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), back)
    beat = gcs.last("HEARTBEAT")
    assert not beat.base_mode & ARMED and beat.custom_mode == 0
    assert not plant.vehicles[0].peers[gcs.name].intervals  # forgotten
    gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                now=back)
    assert gcs.last("LOCAL_POSITION_NED").time_boot_ms < 1000  # counting from its boot


@pytest.mark.parametrize("site", [None, Site(heading=30.0, scale=2.5)])
@pytest.mark.parametrize("local_origin", ["site", "boot"])
def test_a_period_s_streamed_positions_are_each_vehicle_s_own_as_a_request_answers(
        site, local_origin):
    """The streams work out every vehicle's position fields at once, a request one
    vehicle's alone: both give each vehicle its own, to the bit, on any site and origin
    (moved vehicles, so that no two rows are alike)."""
    sc = load("five-robots")
    if site is not None:
        sc = dataclasses.replace(sc, site=site)
    plant = Plant(sc, lockstep=False, free_run=True, local_origin=local_origin)
    rng = np.random.default_rng(7)
    plant.p += rng.normal(0.0, 3.0, plant.p.shape)
    plant.v[:] = rng.normal(0.0, 1.0, plant.v.shape)
    streamed = {vehicle.row: {} for vehicle in plant.vehicles}
    for vehicle in plant.vehicles:  # a peer asking for every position stream, due now
        streams = vehicle.peers.setdefault("gcs", Streams())
        for msg_id in POSITION_FIELDS:
            streams.intervals[msg_id], streams.next_due[msg_id] = 0.1, 0.0
    decoder = Endpoint(255, 190)
    for link, data, _peer in plant._streams(0.0):
        for message in decoder.receive(data):
            streamed[plant.by_link[link].row][message.get_msgId()] = bytes(message.get_payload())
    assert all(POSITION_FIELDS <= set(kept) for kept in streamed.values())
    for vehicle in plant.vehicles:
        for msg_id in POSITION_FIELDS:
            alone = decoder.receive(vehicle.endpoint.encode(plant._message(vehicle, msg_id)))
            assert bytes(alone[0].get_payload()) == streamed[vehicle.row][msg_id]
    assert len({kept[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
                for kept in streamed.values()}) == len(plant.vehicles)
