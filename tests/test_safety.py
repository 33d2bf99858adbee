"""Safety limits between the controller and the vehicle: fence, speed, acceleration."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from pymavlink import mavutil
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
    held over 0.05, blows the oscillators up. The swarm says so (as simulate does) — the
    emulator when r leaves what a link may carry, or an agent whose state did — rather than
    going on with values every receiver drops."""
    base = load_scenario("five-robots", {"duration": 150.0, "coupling": "sampled",
                                         "exchange_period": 0.05, "record_interval": 0.5})
    scenario = dataclasses.replace(base, safety=Safety(fence=(-50.0, -50.0, 60.0, 250.0)))
    with pytest.raises(SimulationError, match=r"agent \d became non-finite by t = |"
                       r"the channel gave agent \d r = .* at t = "):
        _swarm(scenario, "ardupilot", max_time=1e4)


def test_a_real_time_agent_whose_state_diverges_ahead_stops_by_name_at_its_period(
        monkeypatch):
    """Real time computes a period's chaos half ahead, when r comes. A state that leaves
    its bounds there is not sent: at t_k the period is computed again and the agent stops
    by name, as in lockstep (here agent 2's state at t_40 is made infinite, just before
    its period 40 is computed ahead)."""
    from chaoslink.agent import Agent

    scenario = load_scenario("five-robots", {"duration": 2.0, "coupling": "sampled",
                                             "exchange_period": 0.01, "record_interval": 0.1})
    compute_ahead, sample_ahead = Agent._compute_ahead, Agent._sample_ahead
    sent = []

    def ahead(self, k, r):
        if self.i == 2 and k == 40:
            self.x[0, 0] = np.inf
        return compute_ahead(self, k, r)

    def sample(self, k, computed, now):
        sent.append((self.i, k))
        return sample_ahead(self, k, computed, now)

    monkeypatch.setattr(Agent, "_compute_ahead", ahead)
    monkeypatch.setattr(Agent, "_sample_ahead", sample)
    with pytest.raises(SimulationError, match=r"agent 2 became non-finite by t = 0\.41 "):
        _swarm(scenario, "px4", lockstep=False, max_time=60.0, step=0.002)
    assert (2, 39) in sent and (2, 40) not in sent  # sent ahead until then, never the bad one
    assert {(i, 39) for i in range(5)} <= set(sent)


def test_dry_run_is_a_preflight_that_checks_the_vehicle_and_the_chaos_link(tmp_path):
    """Real plant (an ArduPilot rover, 4 s without a position estimate), medium and agent
    processes over UDP. --dry-run waits for the estimate, sends five probes through the
    medium and reports; it exits 0 and never arms. Without a medium, or without a
    vehicle, the check that cannot pass fails and it exits 6."""
    port = 23_500
    cli = [sys.executable, "-m", "chaoslink.cli"]
    plant = subprocess.Popen([*cli, "plant", "--scenario", "static-five", "--free-run",
                              "--base-port", str(port), "--personality", "ardupilot",
                              "--frame", "rover", "--position-delay", "4.0"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    medium = subprocess.Popen([*cli, "medium", "--scenario", "static-five", "--realtime",
                               "--base-port", str(port), "--listen",
                               f"udpin:127.0.0.1:{port + 50}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def dry_run(vehicle, medium_port, *extra):
        return subprocess.run([*cli, "agent", "--scenario", "static-five", "--id", "0",
                               "--vehicle", f"udpout:127.0.0.1:{vehicle}",
                               "--medium", f"udpout:127.0.0.1:{medium_port}", *extra,
                               "--dry-run"], capture_output=True, text=True, timeout=60,
                              check=False)

    try:
        out = dry_run(port, port + 50, "--tlog", str(tmp_path / "vehicle-0.tlog"))
        no_medium = dry_run(port, port + 70)
        no_vehicle = dry_run(port + 80, port + 50, "--preflight-timeout", "2")
    finally:
        for process in (plant, medium):
            process.terminate()
            process.communicate(timeout=30)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["ok"] and all(report["checks"].values())
    assert report["chaos_link"]["returned"] == report["chaos_link"]["intact"] == 5
    assert 0 < report["chaos_link"]["round_trip_ms_median"] < 100
    assert report["other_autopilots"] == []  # a vehicle port carries its own vehicle only
    assert no_medium.returncode == 6, no_medium.stderr
    failed = json.loads(no_medium.stdout)
    assert not failed["ok"] and failed["checks"] == {"reachable": True, "unique_sysid": True,
                                                     "position_estimate": True,
                                                     "chaos_link": False}
    assert failed["chaos_link"]["probes"] == 5 and failed["chaos_link"]["returned"] == 0
    assert no_vehicle.returncode == 6, no_vehicle.stderr
    lost = json.loads(no_vehicle.stdout)
    assert not lost["checks"]["reachable"] and lost["stopped_in"] == "waiting"
    assert report["autopilot"] == "ardupilot-rover" and report["armed"] is False
    assert any("custom_mode 15" in step for step in report["would"])
    assert report["home"][0] != 0  # it waited for the estimate
    log = mavutil.mavlink_connection(str(tmp_path / "vehicle-0.tlog"))
    commands, refused = [], 0
    while (m := log.recv_match()) is not None:
        if m.get_type() == "COMMAND_LONG":
            commands.append(int(m.command))
        if m.get_type() == "COMMAND_ACK" and m.command == 512:
            refused += m.result == mavutil.mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    log.close()
    assert mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE in commands and refused >= 1  # no home yet
    assert mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in commands


def test_a_lost_chaos_link_puts_the_vehicle_in_hold_and_it_follows_again_after():
    """Real time on a virtual clock: every r from the emulator is lost between 6 s and
    10 s. Each agent puts its vehicle in the hold mode once the link has been silent for
    link_timeout (2 s), streams zero setpoints meanwhile, and has it follow again once r
    is back; the run completes."""
    from bus import Bus

    scenario = load_scenario("five-robots", {"duration": 16.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus = Bus()
    codec, modes = ardupilotmega.MAVLink(None), []

    def lossy(src, dst, data):
        if src[0] == "plant":
            message = codec.decode(bytearray(data))
            if message.get_type() == "HEARTBEAT" and message.get_srcSystem() == 1:
                modes.append((bus.now, int(message.custom_mode)))
        return not (src[0] == "medium" and dst[0].startswith("agent") and 6.0 <= bus.now < 10.0)

    _, _, _, agents = _swarm(scenario, "px4", tap=lossy, bus=bus, lockstep=False,
                             max_time=60.0, step=0.01)
    assert all(a.done() for a in agents) and [a.holds for a in agents] == [1] * 5
    follow, hold = agents[0].adapter.follow_mode, agents[0].adapter.hold_mode
    held = [t for t, mode in modes if mode == hold and t > 6.0]
    back = [t for t, mode in modes if mode == follow and held and t > held[0]]
    assert held and 7.9 <= held[0] < 8.5  # 2 s after the last r (relayed just before 6 s)
    assert back and back[0] < 12.0        # r is back at 10 s; PX4 wants a second of stream
    assert not any(a.held for a in agents)


@pytest.mark.parametrize("personality, frame, on_exit, armed, mode", [
    ("px4", "copter", "disarm", False, None), ("ardupilot", "copter", "hold", True, 5),
    ("px4", "copter", "land", False, (4 << 16) | (6 << 24)), ("ardupilot", "copter", "land", False, 9),
    ("ardupilot", "rover", "land", True, 15),   # a rover has no LAND: refused, still GUIDED
    ("px4", "copter", "none", True, 6 << 16)])  # the autopilot's own timeout will hold it
def test_on_exit_leaves_the_vehicle_as_the_scenario_asks(personality, frame, on_exit, armed, mode):
    base = load_scenario("five-robots", {"duration": 2.0, "coupling": "sampled",
                                         "exchange_period": 0.05, "record_interval": 0.5})
    scenario = dataclasses.replace(base, safety=Safety(on_exit=on_exit))
    bus, plant, medium, agents = _swarm(scenario, personality, frame=frame)
    assert medium.finished and all(a.done() for a in agents)
    bus.run(lambda: not bus.queue, max_time=bus.now + 1.0)  # what the agents said last
    assert all(v.armed == armed for v in plant.vehicles)
    if mode is not None:
        assert {v.mode for v in plant.vehicles} == {mode}
    with pytest.raises(ScenarioError, match="on_exit"):
        Safety(on_exit="crash")


def test_two_autopilots_on_one_system_id_fail_the_preflight_and_the_medium_ignores_strangers():
    from chaoslink.agent import Agent
    from chaoslink.protocol import Endpoint
    from sitl.medium import Medium

    scenario = load_scenario("static-five", {"coupling": "sampled", "exchange_period": 0.05})
    agent = Agent(scenario, 0, lockstep=False, dry_run=True, preflight_timeout=1.0)
    mav = ardupilotmega
    for autopilot, kind in ((mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_QUADROTOR),
                            (mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_GROUND_ROVER)):
        beat = mav.MAVLink_heartbeat_message(kind, autopilot, 0, 0, 3, 3)
        agent.on_datagram("vehicle", Endpoint(1, 1).encode(beat), None, 0.1)
    for t in (0.2, 0.5, 1.0, 1.5):
        agent.on_timer(t)
    report = agent.report
    assert agent.done() and not report["ok"] and not report["checks"]["unique_sysid"]
    assert len(report["sysid_conflict"]) == 2

    medium = Medium(scenario, lockstep=False)
    stranger = Endpoint(3, 1)  # vehicle 2's autopilot, heard on vehicle 0's link
    medium.on_datagram("vehicle-0", stranger.encode(mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)), None, 0.0)
    medium.on_datagram("vehicle-0", stranger.encode(mav.MAVLink_global_position_int_message(
        0, 350842000, -1066504000, 1510000, 10000, 0, 0, 0, 0)), None, 0.0)
    assert medium.vehicle_endpoints[0].drops["other_sysid"] == 2
    assert 0 not in medium.latest_position and medium.strangers[0] == {3}


def test_a_vehicle_that_leaves_offboard_is_not_taken_back():
    """PX4's offboard loss: agent 0's setpoints are lost for a second (real time, virtual
    clock); its vehicle leaves OFFBOARD for AUTO_LOITER. The agent sees it in HEARTBEAT,
    counts it and never sets OFFBOARD again (a failsafe's or a pilot's call); the run
    goes on, the other vehicles fly on."""
    from bus import Bus

    scenario = load_scenario("five-robots", {"duration": 12.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus, codec, set_modes = Bus(), ardupilotmega.MAVLink(None), []

    def cut(src, dst, data):
        if src == ("agent0", "vehicle"):
            message = codec.decode(bytearray(data))
            if message.get_type() == "COMMAND_LONG" and message.command == 176:
                set_modes.append(bus.now)
            return not 6.0 <= bus.now < 7.0
        return True

    _, plant, _, agents = _swarm(scenario, "px4", tap=cut, bus=bus, lockstep=False,
                                 max_time=60.0, step=0.01)
    assert all(a.done() for a in agents)
    assert [a.mode_losses for a in agents] == [1, 0, 0, 0, 0]
    assert plant.vehicles[0].mode == agents[0].adapter.hold_mode
    assert {v.mode for v in plant.vehicles[1:]} == {agents[0].adapter.follow_mode}
    assert set_modes and max(set_modes) < 6.0  # none after the loss


def test_a_lost_vehicle_link_is_noticed_and_nothing_is_flown_on_a_stale_position():
    """Real time, virtual clock: agent 0 hears nothing from its vehicle from 6 s to 10 s.
    It notices after link_timeout (2 s), sends only zero setpoints while it is lost, and
    flies on when the telemetry is back; the autopilot's own timeout holds the vehicle."""
    from bus import Bus

    scenario = load_scenario("five-robots", {"duration": 14.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus, codec, setpoints = Bus(), ardupilotmega.MAVLink(None), []

    def cut(src, dst, data):
        if src == ("agent0", "vehicle"):
            m = codec.decode(bytearray(data))
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.time_boot_ms > 0:
                setpoints.append((bus.now, m.afx, m.afy))
        return not (src[0] == "plant" and dst[0] == "agent0" and 6.0 <= bus.now < 10.0)

    _, _, _, agents = _swarm(scenario, "ardupilot", tap=cut, bus=bus, lockstep=False,
                             max_time=60.0, step=0.01)
    assert all(a.done() for a in agents)
    assert [a.vehicle_losses for a in agents] == [1, 0, 0, 0, 0]
    during = [(ax, ay) for t, ax, ay in setpoints if 8.1 <= t < 10.0]
    before = [(ax, ay) for t, ax, ay in setpoints if 3.0 <= t < 6.0]
    assert during and all(a == (0.0, 0.0) for a in during)
    assert any(a != (0.0, 0.0) for a in before)
    assert not agents[0].vehicle_lost  # back
