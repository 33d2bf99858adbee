"""Peers nobody here wrote fly the SITL plant: MAVProxy, MAVSDK, stock pymavlink.

Each test starts the plant on its own (``python -m sitl.plant --free-run``: real time
from launch, as an autopilot's physics would run) on loopback ports of its own.
"""

import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from chaoslink import load
from chaoslink.exchange import site_of
from chaoslink.simulate import prepare
from chaoslink.wire import to_global

PORTS = iter(range(41000, 42000, 100))


@pytest.fixture
def plant():
    """A free-running five-robots plant (PX4 copters); yields its base port."""
    yield from _plant_process()


@pytest.fixture
def rover_plant():
    """The same plant as ArduPilot rovers (streams off until asked, GUIDED is 15)."""
    yield from _plant_process("--personality", "ardupilot", "--frame", "rover")


def _plant_process(*options: str):
    base = next(PORTS)
    process = subprocess.Popen([sys.executable, "-m", "sitl.plant", "--scenario", "five-robots",
                                "--free-run", "--base-port", str(base), *options],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while _free(base + 40) and time.monotonic() < deadline:  # the last vehicle's port bound
        assert process.poll() is None, process.stderr.read().decode()
        time.sleep(0.1)
    yield base
    process.terminate()
    _, stderr = process.communicate(timeout=10)
    assert process.returncode == 0 and b"Traceback" not in stderr, stderr.decode()[-2000:]


def _heartbeats(port: int, seconds: float = 2.5) -> list:
    """The HEARTBEATs a vehicle sends a new ground station for ``seconds``."""
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=254)
    gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                           0, 0, 0)
    beats, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if m is not None:
            beats.append(m)
    gcs.close()
    return beats


def _free(port: int) -> bool:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        probe.close()


def _mavproxy() -> list[str]:
    exe = Path(sys.executable).parent / "mavproxy.py"
    if not exe.exists():
        pytest.fail("MAVProxy is not installed: pip install --no-deps MAVProxy (README, tests)")
    return [sys.executable, str(exe)]


def test_mavproxy_headless_sees_and_arms_a_sitl_vehicle(plant, tmp_path):
    output = tmp_path / "mavproxy.out"
    with open(output, "wb") as sink:
        proxy = subprocess.Popen([*_mavproxy(), f"--master=udpout:127.0.0.1:{plant}",
                                  "--daemon", "--non-interactive", "--cmd=arm throttle"],
                                 cwd=tmp_path, stdout=sink, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL)
        try:  # --daemon runs until stopped
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and b"ARMED" not in output.read_bytes():
                time.sleep(0.2)
            time.sleep(1.5)  # a few more heartbeats into its tlog
        finally:
            proxy.terminate()
            proxy.wait(15)
    text = output.read_text(errors="replace")
    assert "Detected vehicle 1:1" in text and "online system 1" in text, text[-2000:]
    assert "COMPONENT_ARM_DISARM: ACCEPTED" in text and "ARMED" in text
    log = mavutil.mavlink_connection(str(tmp_path / "mav.tlog"))
    beats = []
    while (m := log.recv_match(type="HEARTBEAT")) is not None:
        if m.get_srcSystem() == 1:
            beats.append(m)
    log.close()
    assert beats and beats[0].autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
    assert beats[-1].base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_stock_pymavlink_reboots_a_sitl_vehicle_and_it_boots_afresh(plant):
    """mavutil's own reboot_autopilot(), over UDP to a plant process: acknowledged, the
    vehicle silent for a second, then back with time_boot_ms counting from its boot."""
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{plant}", source_system=253)
    gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                           0, 0, 0)
    gcs.wait_heartbeat(timeout=10)
    time.sleep(1.5)  # up a while: its clock well past the second a reboot goes back by
    before, until = None, time.monotonic() + 0.5
    while time.monotonic() < until:  # what queued meanwhile: keep the latest position
        m = gcs.recv_match(blocking=True, timeout=0.1)
        before = m if m is not None and m.get_type() == "LOCAL_POSITION_NED" else before
    gcs.reboot_autopilot()
    ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
    assert ack.command == mavutil.mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
    assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
    acked, heard = time.monotonic(), []
    while time.monotonic() < acked + 0.8:  # down: nothing from it (past the first 0.2 s,
        m = gcs.recv_match(blocking=True, timeout=0.1)  # what was on its way)
        if m is not None and m.get_srcSystem() == 1:
            heard.append(time.monotonic() - acked)
    assert not [t for t in heard if t > 0.2], heard
    after, deadline = None, time.monotonic() + 10
    while after is None and time.monotonic() < deadline:  # back: a ground station again
        gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                               mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        after = gcs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.5)
    gcs.close()
    assert before is not None and after is not None
    assert after.time_boot_ms < before.time_boot_ms - 1000


@pytest.mark.parametrize("fixture, mode", [("plant", (6 << 16)), ("rover_plant", 15)])
def test_mavsdk_discovers_reads_arms_and_flies_offboard(fixture, mode, request):
    """MAVSDK flies a PX4 copter in OFFBOARD and an ArduPilot rover in GUIDED (15): its
    offboard plugin picks the mode from the vehicle's HEARTBEAT, as our agent does."""
    plant = request.getfixturevalue(fixture)
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, VelocityNedYaw
    from mavsdk.plugins.telemetry import Telemetry

    scenario = load("five-robots")
    home = prepare(scenario).initial.p[2]
    lat, lon, _ = to_global(home[None, :], site_of(scenario))
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpout://127.0.0.1:{plant + 20}")  # vehicle 2
        system = sdk.first_autopilot(15.0)
        assert system is not None and system.get_system_id() == 3
        telemetry = Telemetry(system)
        telemetry.set_rate_position(10.0)  # ArduPilot streams nothing until asked
        telemetry.set_rate_position_velocity_ned(10.0)
        deadline = time.monotonic() + 10
        while (math.isnan(telemetry.position().latitude_deg)  # both streams in: asked
               or math.isnan(telemetry.position_velocity_ned().position.north_m)) \
                and time.monotonic() < deadline:                 # one after the other
            time.sleep(0.1)
        position = telemetry.position()
        assert position.latitude_deg == pytest.approx(lat[0] / 1e7, abs=2e-7)
        assert position.longitude_deg == pytest.approx(lon[0] / 1e7, abs=2e-7)
        start = telemetry.position_velocity_ned().position
        assert (start.north_m, start.east_m) == pytest.approx((home[1], home[0]), abs=0.01)
        Action(system).arm()
        offboard = Offboard(system)
        offboard.set_velocity_ned(VelocityNedYaw(0.0, 2.0, 0.0, 90.0))
        time.sleep(1.5)  # PX4 wants the setpoint stream before OFFBOARD; MAVSDK resends it
        offboard.start()
        time.sleep(3.0)
        assert telemetry.armed() and offboard.is_active()
        moved = telemetry.position_velocity_ned()
        assert moved.position.east_m - start.east_m > 3.0  # it really flew east
        assert abs(moved.position.north_m - start.north_m) < 0.05
        assert moved.velocity.east_m_s == pytest.approx(2.0, abs=0.1)
        beats = _heartbeats(plant + 20)  # a second ground station joins meanwhile
        assert beats and {b.custom_mode for b in beats} == {mode}  # the follow mode
    finally:
        sdk.destroy()


def test_stock_pymavlink_decodes_every_message_the_plant_sends(plant):
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{plant}", source_system=255,
                                     source_component=190)
    gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                           0, 0, 0)
    for msg_id in (mavutil.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                   mavutil.mavlink.MAVLINK_MSG_ID_HOME_POSITION):
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, msg_id,
                                  0, 0, 0, 0, 0, 0)
    kinds, bad = set(), 0
    deadline, beat = time.monotonic() + 6, time.monotonic()
    while time.monotonic() < deadline:
        if time.monotonic() > beat + 1.0:  # a ground station's 1 Hz heartbeat
            beat = time.monotonic()
            gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                   mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = gcs.recv_match(blocking=True, timeout=0.5)
        if m is None:
            continue
        if m.get_type() == "BAD_DATA":
            bad += 1
        else:
            kinds.add(m.get_type())
    gcs.close()
    assert bad == 0
    assert {"HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "ATTITUDE",
            "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "OBSTACLE_DISTANCE", "COMMAND_ACK",
            "AUTOPILOT_VERSION"} <= kinds
