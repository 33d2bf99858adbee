"""The SITL plant: N double-integrator vehicles, each a MAVLink vehicle endpoint.

Theory of operation
-------------------
One process hosts every simulated vehicle of a swarm as arrays (the same plant step
the in-process sampled mode uses, :mod:`chaoslink.exchange`). Vehicle i listens on its
own UDP port (``base + 10 i``, system id i + 1, component 1) and talks to every peer
that sends to it — its agent, the channel emulator, a ground station. Towards them it
behaves like an autopilot:

* HEARTBEAT at 1 Hz with the personality's autopilot id and custom-mode encoding
  (``px4``: OFFBOARD is main mode 6, hold AUTO_LOITER; ``ardupilot``: GUIDED 4, LOITER 5
  on a copter frame, GUIDED 15, HOLD 4 on a rover) and the frame's type;
  SYS_STATUS, EXTENDED_SYS_STATE and HOME_POSITION on the wall clock;
* a position estimate ``position_delay`` s after boot (an EKF waiting for GPS): before
  it no HOME_POSITION (home is set on it) and arming is refused (COMMAND_ACK FAILED and
  the autopilot's STATUSTEXT, ArduPilot's "PreArm: Need Position Estimate"); position
  telemetry streams from boot, as the AHRS's does;
* LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE and OBSTACLE_DISTANCE (the range
  finder, 72 sectors) on the simulation clock, each at an interval a peer can set with
  MAV_CMD_SET_MESSAGE_INTERVAL, or once with MAV_CMD_REQUEST_MESSAGE (in lockstep, param3 = 1
  asks for the one stamped param2 = time_boot_ms, kept for the last periods: the plant
  may have flown on before an emulator finds it lost a position); in real time the
  vehicles' streams of one interval spread over the periods it spans (vehicle i's from
  period i mod their number), as autopilots booted at their own times send theirs;
* COMMAND_LONG arm/disarm, DO_SET_MODE, SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, answered
  with COMMAND_ACK; PX4's OFFBOARD is refused until setpoints have streamed for 1 s;
* MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (param1 = 1, real time only): the vehicle is silent
  for ``REBOOT_S``, then comes back as an autopilot does from a reboot: disarmed, in its
  first mode, ``time_boot_ms`` from 0 again, every peer's stream settings forgotten and
  (``local_origin="boot"``) its local NED origin where it is now.
  Armed, it refuses unless param6 is ArduPilot's force code 20190226 (a brown-out in
  flight, for tests of what the agent and the emulator do about it);
* SET_POSITION_TARGET_LOCAL_NED (acceleration, velocity, or position with velocity)
  followed only while armed in GUIDED/OFFBOARD; without a new setpoint for the
  personality's timeout (ArduPilot GUID_TIMEOUT 3 s, PX4 offboard loss 0.5 s of
  simulation time) the vehicle holds (brakes to a stop; PX4 also leaves OFFBOARD).

**Clocks.** In lockstep (the default) simulation time advances one exchange period
when every vehicle has received its command for that period: the setpoint whose
``time_boot_ms`` is the period's end t_{k+1} (so the hold setpoints an agent streams
before OFFBOARD, stamped 0, never count; an older stamp than the one held is dropped as
stale). The channel emulator paces the agents, the agents pace the plant, so a run is
deterministic. Before the clock starts, position telemetry streams at 4 Hz of wall
time with time stamp 0, as an autopilot's does while it waits on the ground. With
``--realtime`` the physics follows the wall clock times ``time_scale`` and holds the
last setpoint (zero-order hold); ``uptime`` then adds that many seconds to every
``time_boot_ms``, as an autopilot booted that long before the run reports them.

**Take-off.** By default a SITL copter already hovers at the site's flight altitude.
With ``on_ground`` copters start on the ground (EXTENDED_SYS_STATE ON_GROUND, height 0)
and follow no setpoint until MAV_CMD_NAV_TAKEOFF has lifted them to their altitude, on
the wall clock at the autopilot's climb rate: ArduPilot takes it in GUIDED only, param7
metres above home (WPNAV_SPEED_UP 2.5 m/s); PX4 takes it armed in any mode, param7 metres
above mean sea level, NaN for MIS_TAKEOFF_ALT (2.5 m), climbs in AUTO_TAKEOFF (1.5 m/s,
MPC_TKO_SPEED) and then loiters.

**Hosting part of a swarm.** ``hosted`` lists the vehicle indices this plant simulates
(default: all); the others are someone else's (a second plant, or real vehicles of a
hybrid swarm). Each hosted vehicle keeps its index: its system id, its port and its
start are the scenario's vehicle ``index``'s.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from chaoslink import exchange as ex
from chaoslink import kernel as K
from chaoslink.protocol import (
    Attitude,
    Endpoint,
    GlobalPositionInt,
    LocalPositionNed,
    ObstacleDistance,
    plausible,
    signing_for,
)
from chaoslink.runs import load_scenario
from chaoslink.simulate import prepare
from chaoslink.vehicle import (
    ARMED,
    CUSTOM,
    FRAMES,
    IGNORE_ACCEL,
    IGNORE_POSITION,
    IGNORE_VELOCITY,
    Adapter,
    personality_adapter,
    px4_mode,
)
from chaoslink.wire import SECTORS, ranges_to_cm, scan_offset, sector_of_ray, to_global

log = logging.getLogger("sitl.plant")
TAU_V = 0.5  # s, the velocity loop of velocity setpoints and of braking to a hold
HISTORY = 32  # lockstep: streamed messages kept per vehicle, for requests of a past one
# lockstep: kept every period, streamed to anyone or not: the emulator's input, which it
# asks for period by period, and it may have subscribed only after the clock started
ALWAYS_KEPT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
LOCKSTEP_AHEAD = 2  # lockstep: periods ahead of the clock a setpoint may be stamped for
REBOOT_S = 1.0  # s of wall time a rebooting vehicle is silent
FORCE_REBOOT = 20190226  # param6 of ArduPilot's reboot: even armed
IDLE_STREAM = 0.25  # s of wall time between position reports before the clock starts
WALL_STREAMS = {mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
                mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
                mavlink.MAVLINK_MSG_ID_HOME_POSITION: 5.0}
SIM_STREAMS = {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
               mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
               mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.1,
               mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE: 0.1}

PERSONALITIES = ("px4", "ardupilot")
LAND_MODE = {"px4": (4 << 16) | (6 << 24), "ardupilot": 9}  # PX4 AUTO_LAND, ArduCopter LAND
# REQUEST_DATA_STREAM groups, as ArduPilot fills them (of what the plant streams)
DATA_STREAMS = {mavlink.MAV_DATA_STREAM_POSITION: (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                                   mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT),
                mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
                mavlink.MAV_DATA_STREAM_EXTRA3: (mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE,)}
# what each autopilot says when it refuses to arm without a position estimate (ArduPilot's
# pre-arm text; PX4's commander words it its own way, this is close)
NO_POSITION = {"ardupilot": "PreArm: Need Position Estimate",
               "px4": "Arming denied: no valid position estimate"}
# sent only once the estimate is good (ArduPilot sets home on it): what the agent waits for
POSITION_MESSAGES = {mavlink.MAVLINK_MSG_ID_HOME_POSITION}

CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
FLIGHT_SW_VERSION = (1 << 24) | (0 << 16) | (0 << 8) | 0xFF  # 1.0.0 release
ANSWERABLE = {*SIM_STREAMS, *WALL_STREAMS, mavlink.MAVLINK_MSG_ID_HEARTBEAT,
              mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}


class _Fields(NamedTuple):
    """What the position messages of a period carry (:meth:`Plant._fields`)."""

    en: dict  # row → ([east, north], [v_east, v_north]), metres and m/s of the site
    geodetic: tuple  # (lat, lon, alt) of every row, GLOBAL_POSITION_INT's integers


POSITION_FIELDS = frozenset((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                             mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                             mavlink.MAVLINK_MSG_ID_ATTITUDE))


def port_of(base: int, index: int) -> int:
    """Vehicle ``index``'s UDP port: ArduPilot's multi-vehicle stride of 10."""
    return base + 10 * index


@dataclass
class Streams:
    """What one peer has asked a vehicle for: intervals (s; None = off) and one-shots.

    Each peer of a vehicle port is its own link, as each of ArduPilot's serial ports
    has its own stream rates: the agent and the channel emulator get what each asked.
    """

    intervals: dict = field(default_factory=dict)
    next_due: dict = field(default_factory=dict)
    once: set = field(default_factory=set)
    past: dict = field(default_factory=dict)  # msg_id → the time_boot_ms asked for


@dataclass
class Vehicle:
    """The autopilot state of one vehicle (its physics lives in the plant's arrays)."""

    index: int       # the swarm's vehicle index: system id index + 1, its port
    row: int         # its row in the plant's arrays (hosting part of a swarm: not index)
    endpoint: Endpoint
    adapter: Adapter
    armed: bool = False
    mode: int = 0
    setpoint: tuple | None = None   # (type_mask, position (2,), velocity (2,), accel (2,))
    setpoint_sim: float = -math.inf
    setpoint_tick: int | None = None
    streamed: tuple | None = None   # the last setpoint received while not following
    stream_since: float | None = None
    stream_count: int = 0
    last_stream: float = -math.inf
    peers: dict = field(default_factory=dict)   # peer → its Streams
    next_wall: dict = field(default_factory=dict)
    holding: bool = False
    history: dict = field(default_factory=dict)  # (msg_id, time_boot_ms) → message sent
    schedule: list | None = None  # its streams as Plant._streams takes them (None: anew)
    height: float = 0.0        # m above home (set by the plant: its flight altitude)
    grounded: bool = False     # on the ground until a take-off (on_ground copters)
    climb: tuple | None = None  # (wall start, from height, to height, m/s) of a take-off
    back_at: float | None = None  # rebooting: silent until this wall time
    clock_ms: int = 0          # the plant's boot clock at this vehicle's (last) boot

    @property
    def following(self) -> bool:
        return self.armed and self.mode == self.adapter.follow_mode and not self.grounded


class Plant:
    """The sans-I/O plant: see the module docstring."""

    def __init__(self, scenario, *, personality: str = "px4", lockstep: bool = True,
                 time_scale: float = 1.0, clock_start: float = 0.0,
                 recorder=None, free_run: bool = False, frame: str = "copter",
                 position_delay: float = 0.0, local_origin: str = "site",
                 hosted: list[int] | None = None, uptime: float = 0.0,
                 on_ground: bool = False, key: bytes | None = None, clock=None) -> None:
        self.sc = scenario
        self.setup = prepare(scenario)
        self.site = ex.site_of(scenario)
        self.kind = self.setup.kind
        self.lockstep = lockstep
        self.time_scale = time_scale
        self.hosted = list(range(scenario.n_agents)) if hosted is None else list(hosted)
        if not self.hosted or len(set(self.hosted)) != len(self.hosted) or \
                not all(0 <= i < scenario.n_agents for i in self.hosted):
            raise ValueError(f"hosted vehicles {self.hosted}: distinct indices of the "
                             f"scenario's {scenario.n_agents} vehicles")
        if uptime and lockstep:
            raise ValueError("uptime needs the real-time clock: lockstep time stamps are "
                             "the simulation's periods")
        if not (math.isfinite(uptime) and uptime >= 0):
            raise ValueError(f"uptime {uptime!r}: seconds since boot, >= 0")
        self.boot_ms = int(round(uptime * 1e3))
        init = self.setup.initial
        rows = np.array(self.hosted)
        self.p, self.v = init.p[rows].copy(), init.v[rows].copy()
        self.home = self.p.copy()
        if local_origin not in ("site", "boot"):
            raise ValueError(f"local_origin {local_origin!r}: 'site' or 'boot'")
        # local NED around the site's origin, or (as autopilots do) around where each
        # vehicle booted: its EKF origin, a different one per vehicle
        self.local_origin = self.home.copy() if local_origin == "boot" else None
        self.k_ex = max(1, self.setup.exchange_every or scenario.exchange_steps or 1)
        self.period = self.k_ex * scenario.dt
        self.tick = 0
        self.started = False
        self.wall_start: float | None = None
        self.sim = 0.0
        self.steps = 0  # real time: dt steps since the clock started
        self.done_flag = False
        self.recorder = recorder
        self.last_recorded = -math.inf
        self.next_idle = clock_start
        self.global_cache = None
        self.scan_cache = None
        self.requests_pending = False
        self.default_streams = personality == "px4"  # ArduPilot: streams off until asked
        if personality not in PERSONALITIES:
            raise ValueError(f"personality {personality!r}: one of {', '.join(PERSONALITIES)}")
        if frame not in FRAMES:
            raise ValueError(f"frame {frame!r}: one of {', '.join(FRAMES)}")
        adapter = personality_adapter(personality, frame)
        self.personality, self.frame = personality, frame
        # the estimator (EKF) has a good position this long after boot; before it, no
        # home, and arming is refused (as ArduPilot and PX4 refuse it)
        self.position_at = clock_start + position_delay
        self.wall_due = -math.inf  # the next wall-clock stream message (_wall_streams)
        self.arming_refused = 0
        self.notices: list[tuple[Vehicle, str]] = []  # STATUSTEXT owed to a command's sender
        self.unanswered = 0  # past messages asked for that were not kept
        self.rebooting: set[int] = set()  # indices of the vehicles down in a reboot
        self.climbing: set[int] = set()  # rows of the vehicles taking off (_climbs)
        if on_ground and frame != "copter":
            raise ValueError(f"on_ground: only a copter takes off (frame {frame!r} is on the "
                             "ground already)")
        self.setpoint_ticks: dict[int, int] = {}  # tick → vehicles whose setpoint is its
        self.vehicles = [Vehicle(i, row, Endpoint(i + 1, 1, signing=signing_for(key, 0, clock)),
                                 adapter) for row, i in enumerate(self.hosted)]
        self.by_link = {self.link(vehicle.index): vehicle for vehicle in self.vehicles}
        self.links = frozenset(self.by_link)
        self.sim_streams = [m for m in SIM_STREAMS  # the range finder: where obstacles are
                            if m != mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE
                            or self.kind == "leader"]
        self.on_ground = on_ground
        self.first_mode = adapter.hold_mode if personality == "px4" else 0
        for vehicle in self.vehicles:  # on the ground: PX4 in HOLD, ArduPilot in STABILIZE
            # (Copter) or MANUAL (Rover), both mode 0
            vehicle.mode = self.first_mode
            vehicle.grounded = on_ground
            vehicle.height = 0.0 if on_ground else float(self.site.altitude)
        self.next_heartbeat = clock_start
        self.form = self._formation_array()
        if recorder is not None:
            recorder.warm(0.0, self.p.copy(), ex.leader_of(scenario, 0.0))
        if self.kind != "static":
            K.warm(self.setup, chaos=False, channel=False, control=False)
        self.ticks_total = self.setup.n_steps // self.k_ex
        if free_run:  # a plant on its own (a ground station flies it): physics from launch
            if lockstep:
                raise ValueError("free_run needs the real-time clock (lockstep=False)")
            self.started, self.wall_start = True, clock_start

    # ------------------------------------------------------------------ service API

    def link(self, index: int) -> str:
        return f"vehicle-{index}"

    def deadline(self) -> float:
        if not self.started:
            return min(self.next_heartbeat, self.next_idle)
        if self.lockstep:
            return self.next_heartbeat
        return min(self.next_heartbeat, self._next_physics_wall())

    def done(self) -> bool:
        return self.done_flag

    def passive(self) -> frozenset[str]:
        """Real time, once the clock runs: no vehicle link wakes the plant. It steps on
        its clock, and each datagram, read then, applies from when it came
        (chaoslink.transport), as it would have awake."""
        return self.links if self.started and not self.lockstep else frozenset()

    def on_datagram(self, link: str, data: bytes, peer, now: float):
        vehicle = self.by_link[link]
        self._reboots(now)
        if vehicle.back_at is not None:
            vehicle.endpoint.drops["rebooting"] += 1
            return []
        out = self._climbs(now)
        if self.started and not self.lockstep:  # what arrives now applies from now on
            out.extend(self._advance_realtime(now))
        for message in vehicle.endpoint.receive(data):
            out.extend(self._handle(vehicle, message, peer, now))
        if self.lockstep and self.started and vehicle.setpoint_tick == self.tick:
            out.extend(self._advance_lockstep(now))  # (else: the clock waits on this one)
        elif not self.started:
            out.extend(self._maybe_start(now))
        out.extend(self._requested())
        return out

    def _requested(self):
        """Messages asked for with MAV_CMD_REQUEST_MESSAGE, sent right away to the asker."""
        if not self.requests_pending:
            return []
        self.requests_pending = False
        out = []
        for vehicle in self.vehicles:
            for peer, streams in vehicle.peers.items():
                for msg_id in sorted(streams.once):
                    if msg_id != mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE or self.kind == "leader":
                        out.append(self._send(vehicle, self._message(vehicle, msg_id), peer))
                for msg_id, t_ms in streams.past.items():
                    past = vehicle.history.get((msg_id, t_ms))
                    if past is not None:
                        out.append(self._send(vehicle, past, peer))
                    elif self.lockstep and self.started and \
                            t_ms <= round(self.sim * 1e3):  # (else: not yet)
                        self.unanswered += 1
                        log.warning("vehicle %d: message %d of t = %d ms asked for, but "
                                    "not kept (sent to nobody then, or too long ago)",
                                    vehicle.index + 1, msg_id, t_ms) \
                            if self.unanswered <= 3 else None
                streams.once.clear()
                streams.past.clear()
        return out

    def idle(self) -> None:
        """Everything due is sent: write out a batch of the recording now."""
        if self.recorder is not None:
            self.recorder.idle()

    def on_timer(self, now: float):
        self._reboots(now)
        out = self._climbs(now)
        if now >= self.next_heartbeat:
            self.next_heartbeat = now + 1.0
            for vehicle in self.vehicles:
                if vehicle.back_at is None:
                    out.append(self._send(vehicle, self._heartbeat(vehicle)))
        if now >= self.wall_due:
            out.extend(self._wall_streams(now))
        if self.started and not self.lockstep:
            out.extend(self._advance_realtime(now))
        elif not self.started and now >= self.next_idle:
            self.next_idle = now + IDLE_STREAM
            for vehicle in self.vehicles:
                for msg_id in self.sim_streams:
                    wanted = [peer for peer, streams in vehicle.peers.items()
                              if self._interval(streams, msg_id) is not None]
                    if wanted:
                        data = self._send(vehicle, self._message(vehicle, msg_id))[1]
                        out.extend((self.link(vehicle.index), data, peer) for peer in wanted)
        return out

    def _wall_streams(self, now: float):
        """The wall-clock streams due now, and when the next one is (``wall_due``: the
        loop over every vehicle runs once a second, not on every wake-up)."""
        out, due = [], math.inf
        for vehicle in self.vehicles:
            if vehicle.back_at is not None:
                continue  # rebooting
            for msg_id, interval in WALL_STREAMS.items():
                at = vehicle.next_wall.get(msg_id, 0.0)
                if msg_id in POSITION_MESSAGES:  # not before the estimate is good
                    at = max(at, self.position_at)
                if now >= at:
                    vehicle.next_wall[msg_id] = at = now + interval
                    out.append(self._send(vehicle, self._message(vehicle, msg_id)))
                due = min(due, at)
        self.wall_due = due
        return out

    # ------------------------------------------------------------------ messages in

    def _handle(self, vehicle: Vehicle, message, peer, now: float):
        kind = message.get_type()
        streams = vehicle.peers.get(peer)
        if streams is None:  # a new peer hears who it talks to now, not up to 1 s later
            vehicle.schedule = None  # (its streams: _schedule)
            streams = vehicle.peers[peer] = Streams()
            streams.once.add(mavlink.MAVLINK_MSG_ID_HEARTBEAT)
            self.requests_pending = True
        if kind == "COMMAND_LONG" and message.target_system in (0, vehicle.index + 1):
            vehicle.schedule = None  # (a stream's interval may change)
            out = [self._send(vehicle, self._command(vehicle, message, now, streams), peer)]
            for _vehicle, text in self.notices:  # why it was refused, as autopilots say it
                out.append(self._send(vehicle, mavlink.MAVLink_statustext_message(
                    mavlink.MAV_SEVERITY_CRITICAL, text.encode()), peer))
            self.notices.clear()
            return out
        if kind == "REQUEST_DATA_STREAM" and message.target_system in (0, vehicle.index + 1) \
                and not vehicle.adapter.px4:  # ArduPilot's stream groups (MAVProxy asks so)
            vehicle.schedule = None
            self._data_stream(streams, message)
            return []
        if kind == "SET_POSITION_TARGET_LOCAL_NED" and \
                message.target_system in (0, vehicle.index + 1):
            self._setpoint(vehicle, message, now)
        return []

    def _command(self, vehicle: Vehicle, cmd, now: float, streams: Streams):
        before = (vehicle.armed, vehicle.mode)
        ack = self._command_ack(vehicle, cmd, now, streams)
        if (vehicle.armed, vehicle.mode) != before:  # state changes are announced at once
            streams.once.add(mavlink.MAVLINK_MSG_ID_HEARTBEAT)
            self.requests_pending = True
        return ack

    def _command_ack(self, vehicle: Vehicle, cmd, now: float, streams: Streams):
        result = mavlink.MAV_RESULT_ACCEPTED
        c = cmd.command
        bad = _bad_params(cmd)
        if bad is not None:  # NaN where a number is needed, an id that is not one, ...
            vehicle.endpoint.drops["bad_command"] += 1
            log.warning("vehicle %d: command %d refused: %s", vehicle.index + 1, c, bad) \
                if vehicle.endpoint.drops["bad_command"] <= 3 else None
            return mavlink.MAVLink_command_ack_message(c, mavlink.MAV_RESULT_DENIED, 0, 0,
                                                       cmd.get_srcSystem(),
                                                       cmd.get_srcComponent())
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if cmd.param1 >= 0.5 and not vehicle.armed and not self.has_position(now):
                self.arming_refused += 1
                self.notices.append((vehicle, NO_POSITION[self.personality]))
                result = mavlink.MAV_RESULT_FAILED
            else:
                vehicle.armed = cmd.param1 >= 0.5
                if not vehicle.armed:
                    vehicle.setpoint = None
        elif c == mavlink.MAV_CMD_NAV_TAKEOFF:
            result = self._takeoff(vehicle, cmd, now)
        elif c == mavlink.MAV_CMD_NAV_LAND:
            if vehicle.adapter.name == "ardupilot-rover":
                result = mavlink.MAV_RESULT_UNSUPPORTED  # a rover has no LAND: HOLD it
            else:  # on the ground at once (the plant has no descent): landed, disarmed
                vehicle.mode = LAND_MODE[vehicle.adapter.name]
                vehicle.armed, vehicle.setpoint = False, None
                vehicle.height, vehicle.grounded, vehicle.climb = 0.0, True, None
        elif c == mavlink.MAV_CMD_DO_SET_MODE:
            mode = vehicle.adapter.mode_from_command(cmd.param1, cmd.param2, cmd.param3)
            if mode is None:
                result = mavlink.MAV_RESULT_DENIED
            elif mode == vehicle.adapter.follow_mode and vehicle.adapter.prestream > 0 and \
                    not self._prestreamed(vehicle, now):
                result = mavlink.MAV_RESULT_DENIED  # PX4: no offboard without a setpoint stream
            else:
                if vehicle.climb is not None and vehicle.adapter.px4:  # PX4: a new mode
                    vehicle.climb, vehicle.grounded = None, False  # ends AUTO_TAKEOFF there
                if mode == vehicle.adapter.follow_mode and not vehicle.following:
                    vehicle.setpoint = vehicle.streamed  # PX4: the stream; ArduPilot: hold
                    vehicle.setpoint_sim = self.sim      # the timeout counts from here
                vehicle.mode, vehicle.holding = mode, False
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = int(cmd.param1), cmd.param2
            if not math.isfinite(interval):
                result = mavlink.MAV_RESULT_DENIED
            elif interval < 0:
                streams.intervals[msg_id] = None
            elif interval == 0:
                streams.intervals.pop(msg_id, None)
            else:
                streams.intervals[msg_id] = interval / 1e6
            streams.next_due.pop(msg_id, None)
        elif c == mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            result = self._reboot(vehicle, cmd, now)
        elif c == mavlink.MAV_CMD_REQUEST_MESSAGE:
            if int(cmd.param1) in POSITION_MESSAGES and not self.has_position(now):
                result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # no estimate yet
            elif int(cmd.param1) in ANSWERABLE:
                if cmd.param3 == 1 and int(cmd.param1) in SIM_STREAMS:
                    streams.past[int(cmd.param1)] = int(cmd.param2)  # one already sent
                else:
                    streams.once.add(int(cmd.param1))
                self.requests_pending = True
            else:
                result = mavlink.MAV_RESULT_UNSUPPORTED
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        return mavlink.MAVLink_command_ack_message(c, result, 0, 0, cmd.get_srcSystem(),
                                                   cmd.get_srcComponent())

    def _reboot(self, vehicle: Vehicle, cmd, now: float) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: the autopilot goes down now (after its ack)
        and is back ``REBOOT_S`` later (:meth:`_reboots`)."""
        if cmd.param1 != 1:
            return mavlink.MAV_RESULT_UNSUPPORTED  # only the autopilot's own reboot
        if self.lockstep:  # time_boot_ms is the lockstep clock: it would start over
            return mavlink.MAV_RESULT_DENIED
        if vehicle.armed and cmd.param6 != FORCE_REBOOT:
            self.notices.append((vehicle, "Disarm before reboot"))
            return mavlink.MAV_RESULT_DENIED
        log.warning("vehicle %d: rebooting (back in %g s)", vehicle.index + 1, REBOOT_S)
        vehicle.back_at = now + REBOOT_S
        self.rebooting.add(vehicle.index)
        vehicle.armed, vehicle.setpoint, vehicle.holding = False, None, False
        return mavlink.MAV_RESULT_ACCEPTED

    def _reboots(self, now: float) -> None:
        """Vehicles back from a reboot: as autopilots boot, with nothing of before kept
        but where they are (disarmed, the first mode, no peer's stream settings, the boot
        clock from 0)."""
        if not self.rebooting:  # (every datagram and timer call: no loop over the vehicles)
            return
        for vehicle in self.vehicles:
            if vehicle.back_at is not None and now >= vehicle.back_at:
                vehicle.back_at = None
                self.rebooting.discard(vehicle.index)
                vehicle.mode, vehicle.streamed, vehicle.stream_since = self.first_mode, None, None
                vehicle.stream_count, vehicle.climb = 0, None
                vehicle.peers.clear()
                vehicle.schedule = None
                vehicle.next_wall.clear()
                vehicle.history.clear()
                vehicle.clock_ms = round(self.sim * 1e3) + self.boot_ms
                if self.local_origin is not None:  # a new EKF origin: where it booted
                    self.local_origin[vehicle.row] = self.p[vehicle.row]
                log.warning("vehicle %d: back from its reboot", vehicle.index + 1)

    def _takeoff(self, vehicle: Vehicle, cmd, now: float) -> int:
        """MAV_CMD_NAV_TAKEOFF, as each autopilot takes it (module docstring)."""
        adapter = vehicle.adapter
        if self.frame != "copter":
            return mavlink.MAV_RESULT_UNSUPPORTED
        if not vehicle.armed or not vehicle.grounded or vehicle.climb is not None:
            return mavlink.MAV_RESULT_FAILED  # not armed, or flying already
        if adapter.px4:
            target = 2.5 if not math.isfinite(cmd.param7) else \
                cmd.param7 - self.site.origin[2]  # AMSL; home is at the site's altitude
            rate = 1.5
            vehicle.mode = px4_mode(4, 2)  # AUTO_TAKEOFF
        else:
            if vehicle.mode != adapter.follow_mode:
                return mavlink.MAV_RESULT_FAILED  # ArduCopter takes off in GUIDED only
            target, rate = cmd.param7, 2.5
        if not (math.isfinite(target) and 0.5 <= target <= 500.0):
            return mavlink.MAV_RESULT_DENIED
        vehicle.climb = (now, vehicle.height, float(target), rate)
        self.climbing.add(vehicle.row)
        return mavlink.MAV_RESULT_ACCEPTED

    def _climbs(self, now: float):
        """Take-offs under way, on the wall clock; a vehicle at its altitude is airborne."""
        out = []
        if not self.climbing:  # (every datagram and timer call: no loop over the vehicles)
            return out
        for vehicle in [self.vehicles[row] for row in sorted(self.climbing)]:
            if vehicle.climb is None:  # (landed, or rebooted, meanwhile)
                self.climbing.discard(vehicle.row)
                continue
            t0, h0, target, rate = vehicle.climb
            vehicle.height = min(target, h0 + rate * (now - t0))
            if vehicle.height >= target:
                vehicle.climb, vehicle.grounded = None, False
                self.climbing.discard(vehicle.row)
                if vehicle.adapter.px4:
                    vehicle.mode = vehicle.adapter.hold_mode  # AUTO_TAKEOFF ends in LOITER
                log.info("vehicle %d: took off to %.1f m", vehicle.index + 1, target)
                out.append(self._send(vehicle, self._heartbeat(vehicle)))
                if not self.started:
                    out.extend(self._maybe_start(now))
        return out

    @staticmethod
    def _data_stream(streams: Streams, request) -> None:
        """REQUEST_DATA_STREAM: a group of streams at a rate in Hz (0 or stop: off), as
        ArduPilot's SRx_ groups (POSITION: the positions; EXTRA1: ATTITUDE)."""
        group = DATA_STREAMS.get(int(request.req_stream_id), ())
        if int(request.req_stream_id) == mavlink.MAV_DATA_STREAM_ALL:
            group = tuple(SIM_STREAMS)
        rate = float(request.req_message_rate)
        for msg_id in group:
            if request.start_stop and rate > 0:
                streams.intervals[msg_id] = 1.0 / rate
            else:
                streams.intervals[msg_id] = None
            streams.next_due.pop(msg_id, None)

    def has_position(self, now: float) -> bool:
        """The estimator has a position (``position_delay`` after boot)."""
        return now >= self.position_at

    def _prestreamed(self, vehicle: Vehicle, now: float) -> bool:
        if vehicle.stream_since is None:
            return False
        span = now - vehicle.stream_since
        return span >= vehicle.adapter.prestream and vehicle.stream_count >= 2 * span

    def _setpoint(self, vehicle: Vehicle, sp, now: float) -> None:
        if not plausible(sp.x, sp.y, sp.z, limit=1e7) or \
                not plausible(sp.vx, sp.vy, sp.vz, sp.afx, sp.afy, sp.afz, limit=1e4):
            vehicle.endpoint.drops["bad_setpoint"] += 1  # NaN, inf, 1e38: never flown
            return
        if now - vehicle.last_stream > 0.5:  # a gap ends a stream (PX4 needs > 2 Hz)
            vehicle.stream_since, vehicle.stream_count = now, 0
        vehicle.last_stream = now
        vehicle.stream_count += 1
        mask = sp.type_mask
        site = self.site  # NED (north, east) metres of the site's frame → workspace (y, z)
        position = None if mask & IGNORE_POSITION == IGNORE_POSITION else \
            site.from_en(np.array([sp.y, sp.x], dtype=float))
        if position is not None and self.local_origin is not None:
            position = position + self.local_origin[vehicle.row]
        velocity = None if mask & IGNORE_VELOCITY == IGNORE_VELOCITY else \
            site.from_en(np.array([sp.vy, sp.vx], dtype=float))
        accel = None if mask & IGNORE_ACCEL == IGNORE_ACCEL else \
            site.from_en(np.array([sp.afy, sp.afx], dtype=float))
        if not vehicle.following:
            # PX4 flies the stream it already has when OFFBOARD starts; ArduPilot ignores
            # setpoints outside GUIDED
            vehicle.streamed = (mask, position, velocity, accel) if \
                vehicle.adapter.prestream > 0 else None
            return
        tick = round(sp.time_boot_ms / (self.period * 1e3)) - 1
        if self.lockstep and vehicle.setpoint_tick is not None and tick < vehicle.setpoint_tick:
            vehicle.endpoint.drops["stale_setpoint"] += 1
            return  # an older command overtaken by the current one
        if self.lockstep and tick > self.tick + LOCKSTEP_AHEAD:
            vehicle.endpoint.drops["out_of_window"] += 1  # stamped for a period far ahead:
            return  # held, it would stop the clock (every later setpoint "stale")
        vehicle.setpoint = (mask, position, velocity, accel)
        vehicle.setpoint_sim = self.sim
        vehicle.holding = False
        counts = self.setpoint_ticks
        if vehicle.setpoint_tick is not None:
            if (left := counts[vehicle.setpoint_tick] - 1):
                counts[vehicle.setpoint_tick] = left
            else:
                del counts[vehicle.setpoint_tick]
        counts[tick] = counts.get(tick, 0) + 1
        vehicle.setpoint_tick = tick

    # ------------------------------------------------------------------ the clock

    def _maybe_start(self, now: float):
        if self.started or not all(v.following for v in self.vehicles):
            return []
        self.started, self.wall_start = True, now
        log.info("all %d vehicles follow setpoints: simulation clock starts", len(self.vehicles))
        self._record(0.0)
        out = self._streams(now)
        if self.lockstep:
            out.extend(self._advance_lockstep(now))
        return out

    def _advance_lockstep(self, now: float):
        out = []
        while self.tick < self.ticks_total and \
                self.setpoint_ticks.get(self.tick) == len(self.vehicles):
            self._step(self.tick * self.period, self.k_ex)
            self.tick += 1
            self.sim = self.tick * self.period
            self._record(self.sim)
            out.extend(self._streams(now))
        return out

    def _next_physics_wall(self) -> float:
        return self.wall_start + (self.sim + self.sc.dt) / self.time_scale

    def _advance_realtime(self, now: float):
        out = []
        target = (now - self.wall_start) * self.time_scale
        while (self.steps + 1) * self.sc.dt <= target + 1e-12:
            self._step(self.sim, 1)
            self.steps += 1
            self.sim = self.steps * self.sc.dt   # counted, not summed: no drift
            if self.steps % self.k_ex == 0 and self.steps <= self.setup.n_steps:
                self._record(self.sim)   # the run's samples; the physics goes on after
            out.extend(self._streams(now))
        return out

    def _step(self, t0: float, steps: int) -> None:
        """Fly every vehicle ``steps`` of dt on its current setpoint (or hold)."""
        accel = np.zeros_like(self.p)
        for vehicle in self.vehicles:
            i = vehicle.row
            sp = vehicle.setpoint
            timed_out = self.sim - vehicle.setpoint_sim > vehicle.adapter.setpoint_timeout
            if sp is None or not vehicle.following or timed_out:
                if timed_out and vehicle.following and not vehicle.holding:
                    vehicle.holding = True
                    log.warning("vehicle %d: no setpoint for %.1f s: holding", vehicle.index + 1,
                                vehicle.adapter.setpoint_timeout)
                    if vehicle.adapter.px4:
                        vehicle.mode = vehicle.adapter.hold_mode
                accel[i] = -self.v[i] / TAU_V if self.kind != "static" else 0.0
                continue
            _mask, position, velocity, acc = sp
            if position is not None:
                self.p[i] = position
                self.v[i] = velocity if velocity is not None else 0.0
                continue
            if acc is not None:
                accel[i] = acc
            elif velocity is not None:
                accel[i] = (velocity - self.v[i]) / TAU_V
        if self.kind == "static":
            return
        moving = np.array([not (v.setpoint is not None and v.setpoint[1] is not None
                                and v.following) for v in self.vehicles])
        if moving.any():
            p, v = self.p[moving].copy(), self.v[moving].copy()
            kind = K.FORMATION if self.kind == "formation" else K.LEADER
            K.plant_steps(self.sc.dt, kind, p, v, np.ascontiguousarray(accel[moving]), t0,
                          steps, self.form[moving] if self.kind == "formation" else self.form)
            self.p[moving], self.v[moving] = p, v

    def _formation_array(self) -> np.ndarray:
        if self.kind != "formation":
            return np.zeros((1, 6))
        return K._formation_array(self.sc)[np.array(self.hosted)]  # the hosted rows

    # ------------------------------------------------------------------ messages out

    def _interval(self, streams: Streams, msg_id: int) -> float | None:
        """A peer's interval for ``msg_id``: its own, else the personality's default."""
        if msg_id in streams.intervals:
            return streams.intervals[msg_id]
        return SIM_STREAMS[msg_id] if self.default_streams else None

    def _streams(self, now: float):
        """Every message due at the current simulation time, each to the peers it is due to.

        A message goes out encoded once (one sequence number on the vehicle's port).
        """
        out = []
        sim = self.sim
        due_by = sim + 1e-9
        t_ms = int(round(sim * 1e3)) if self.lockstep else None  # the history's key
        fields = None  # every vehicle's, once: on the first position message due
        for vehicle in self.vehicles:
            if vehicle.back_at is not None:
                continue  # rebooting
            link = self.link(vehicle.index)
            schedule = vehicle.schedule
            if schedule is None:
                schedule = vehicle.schedule = self._schedule(vehicle)
            for msg_id, wanted in schedule:
                due_to = []
                for peer, streams, interval in wanted:
                    due = streams.next_due.get(msg_id)
                    if due is None:  # (its first)
                        due = streams.next_due[msg_id] = self._first_due(vehicle, interval)
                    if due_by >= due:
                        streams.next_due[msg_id] = sim + interval
                        due_to.append(peer)
                if due_to or (msg_id == ALWAYS_KEPT and t_ms is not None):
                    if fields is None and msg_id in POSITION_FIELDS:
                        fields = self._fields()
                    message = self._message(vehicle, msg_id, fields)
                    if due_to:
                        data = vehicle.endpoint.encode(message)
                        for peer in due_to:
                            out.append((link, data, peer))
                    if t_ms is not None:
                        history = vehicle.history
                        history[(msg_id, t_ms)] = message
                        while len(history) > HISTORY:
                            del history[next(iter(history))]
        return out

    def _schedule(self, vehicle: Vehicle) -> list:
        """A vehicle's streams as :meth:`_streams` goes through them every period: the
        messages some peer has an interval for (and, in lockstep, ALWAYS_KEPT), each
        with those peers and intervals, in the order of ``sim_streams`` and the peers.
        Worked out again after anything that may change them (``Vehicle.schedule`` set
        to None: a new peer, a command, a stream request, a reboot), not every period:
        of a vehicle's four streams for two peers, two are on in a lockstep run."""
        schedule = []
        for msg_id in self.sim_streams:
            default = SIM_STREAMS[msg_id] if self.default_streams else None
            wanted = [(peer, streams, interval) for peer, streams in vehicle.peers.items()
                      if (interval := streams.intervals.get(msg_id, default)) is not None]
            if wanted or (msg_id == ALWAYS_KEPT and self.lockstep):
                schedule.append((msg_id, wanted))
        return schedule

    def _first_due(self, vehicle: Vehicle, interval: float) -> float:
        """When a stream's first message is due: at once in lockstep; in real time the
        vehicles' streams of one interval are spread over the periods it spans (vehicle
        i's from period i mod their number on), as a fleet's autopilots, booted at their
        own times, send theirs. All at once, every vehicle's telemetry came in one
        period of every few: at 20 Hz and 100 Hz, each fifth period began with forty
        datagrams from the plant, twenty agents and the emulator each decoding theirs
        before the period's samples went out."""
        if self.lockstep:
            return 0.0
        slots = max(1, int(interval / self.period + 1e-9))
        return self.sim + (vehicle.index % slots) * self.period

    def _send(self, vehicle: Vehicle, message, peer=None):
        return (self.link(vehicle.index), vehicle.endpoint.encode(message), peer)

    def _heartbeat(self, vehicle: Vehicle):
        base = CUSTOM | (ARMED if vehicle.armed else 0)
        if vehicle.following:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        state = mavlink.MAV_STATE_ACTIVE if vehicle.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(FRAMES[self.frame],
                                                 vehicle.adapter.autopilot, base, vehicle.mode,
                                                 state, 3)

    def _message(self, vehicle: Vehicle, msg_id: int, fields: _Fields | None = None):
        """Vehicle's message ``msg_id`` now; ``fields``: every vehicle's state as the
        position messages carry it (:meth:`_fields`), worked out once for a period's
        streams, else for this one message."""
        i = vehicle.row
        t_ms = int(round(self.sim * 1e3)) + self.boot_ms - vehicle.clock_ms
        if msg_id in POSITION_FIELDS:
            fields = fields or self._fields(i)
            (east, north), (ve, vn) = fields.en[i]
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return LocalPositionNed(
                t_ms, north, east, -vehicle.height, vn, ve, 0.0)
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = fields.geodetic
            heading = int(round(math.degrees(math.atan2(ve, vn)) % 360 * 100)) \
                if math.hypot(ve, vn) > 1e-3 else 65535
            lift = int(round((vehicle.height - self.site.altitude) * 1e3))  # 0 at altitude
            return GlobalPositionInt(
                t_ms, lat[i], lon[i], alt[i] + lift, int(round(vehicle.height * 1e3)),
                _cm(vn), _cm(ve), 0, heading)
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            yaw = math.atan2(ve, vn) if math.hypot(ve, vn) > 1e-3 else 0.0
            return Attitude(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)
        if msg_id == mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE:
            return self._obstacle_distance(i, t_ms)
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | mavlink.MAV_SYS_STATUS_SENSOR_GPS)
            health = sensors | mavlink.MAV_SYS_STATUS_GEOFENCE  # health bit: no fence breach
            return mavlink.MAVLink_sys_status_message(sensors, sensors, health, 100, 12600, -1,
                                                      100, 0, 0, 0, 0, 0, 0)
        if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed = mavlink.MAV_LANDED_STATE_TAKEOFF if vehicle.climb is not None else \
                mavlink.MAV_LANDED_STATE_ON_GROUND if vehicle.grounded else \
                mavlink.MAV_LANDED_STATE_IN_AIR if vehicle.armed else \
                mavlink.MAV_LANDED_STATE_ON_GROUND
            return mavlink.MAVLink_extended_sys_state_message(0, landed)
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon, alt = to_global(self.home[i][None, :], self.site)
            east, north = self.site.to_en(self._local(i, self.home[i])).tolist()
            # home is where it armed: on the ground, for a copter that took off
            up = 0.0 if self.on_ground else float(self.site.altitude)
            ground = int(round((up - self.site.altitude) * 1e3))
            return mavlink.MAVLink_home_position_message(
                int(lat[0]), int(lon[0]), int(alt[0]) + ground, north, east, -up,
                [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self._heartbeat(vehicle)
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return mavlink.MAVLink_autopilot_version_message(
                CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                vehicle.index + 1)
        raise ValueError(f"message {msg_id} is not one the plant sends")

    def _fields(self, row: int | None = None) -> _Fields:
        """The vehicles' positions and velocities in the site's (east, north) metres,
        Python floats, and their GLOBAL_POSITION_INT fields: of every vehicle (a
        period's streams: one conversion for all, not one a message), or of ``row``
        alone (``en`` then holds that row only)."""
        p, v = self.p, self.v
        if self.local_origin is not None:
            p = p - self.local_origin  # (row by row, as self._local: the same floats)
        if self.site.identity and row is None:  # Python floats of all rows at once
            en = dict(enumerate(zip(p.tolist(), v.tolist())))
        else:  # the site's one frame, in metres, one vehicle at a time as ever
            to_en = self.site.to_en
            en = {i: (to_en(p[i]).tolist(), to_en(v[i]).tolist())
                  for i in (range(len(self.vehicles)) if row is None else (row,))}
        return _Fields(en, self._global())

    def _local(self, i: int, point: np.ndarray) -> np.ndarray:
        """A workspace point relative to vehicle ``i``'s local NED origin."""
        return point if self.local_origin is None else point - self.local_origin[i]

    def _global(self):
        """Every vehicle's GLOBAL_POSITION_INT fields, converted once for all of them
        (vectorized, as the in-process sampled mode converts them) and again only when a
        position has changed: fixed nodes are converted once."""
        if self.global_cache is None or self.global_cache[0] != self.p.tobytes():
            self.global_cache = (self.p.tobytes(), tuple(column.tolist()  # int64 already
                                                 for column in to_global(self.p, self.site)))
        return self.global_cache[1]

    def _obstacle_distance(self, i: int, t_ms: int):
        motion = self.sc.motion
        cm = self._scans()[i]
        distances = np.full(SECTORS, 65535, dtype=np.int64)  # 65535: a sector we do not scan
        distances[sector_of_ray(np.arange(len(cm)))] = cm
        return ObstacleDistance(
            t_ms * 1000, mavlink.MAV_DISTANCE_SENSOR_LASER, distances.tolist(), 5, 1,
            int(round(motion.sensor.max_range * 100)), 5.0, scan_offset(self.site),
            mavlink.MAV_FRAME_GLOBAL)

    def _scans(self) -> np.ndarray:
        """Every vehicle's range-finder sweep in cm, swept once per simulation time (all
        vehicles at once, as the in-process simulator sweeps them)."""
        if self.scan_cache is None or self.scan_cache[0] != self.sim:
            sensor = self.sc.motion.sensor
            ranges, _ = K.scan(self.p, self.v, sensor, self.sc.obstacles)
            self.scan_cache = (self.sim, ranges_to_cm(ranges[:, :SECTORS], sensor.max_range))
        return self.scan_cache[1]

    def _record(self, t: float) -> None:
        """Positions at the record times, to this process's part of the recording."""
        k = t / self.sc.record_interval
        if self.recorder is not None and abs(k - round(k)) < 1e-6 and t > self.last_recorded:
            self.last_recorded = t
            self.recorder.add(t, self.p.copy(), ex.leader_of(self.sc, t))


def _bad_params(cmd) -> str | None:
    """Why a COMMAND_LONG's parameters make no sense for its command, or None."""
    c = cmd.command
    def whole(v: float) -> bool:
        return math.isfinite(v) and v == int(v) and 0 <= v < 2**32
    if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and cmd.param1 not in (0.0, 1.0):
        return f"param1 {cmd.param1!r} is neither 0 (disarm) nor 1 (arm)"
    if c == mavlink.MAV_CMD_DO_SET_MODE and not all(map(whole, (cmd.param1, cmd.param2,
                                                                cmd.param3))):
        return "mode params must be whole numbers"
    if c in (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE) and \
            not whole(cmd.param1):
        return f"param1 {cmd.param1!r} is not a message id"
    if c == mavlink.MAV_CMD_REQUEST_MESSAGE and cmd.param3 == 1 and not whole(cmd.param2):
        return f"param2 {cmd.param2!r} is not a time_boot_ms"
    return None


def _indices(text: str) -> list[int]:
    """``0,2,5-7`` → [0, 2, 5, 6, 7] (argparse type of ``--vehicles``)."""
    out: list[int] = []
    try:
        for part in text.split(","):
            first, _, last = part.strip().partition("-")
            out.extend(range(int(first), int(last or first) + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: vehicle indices like 0,2,5-7") from None
    return out


def _cm(value: float) -> int:
    return max(-32767, min(32767, round(value * 100)))


# --------------------------------------------------------------------------- the process


def main(argv: list[str] | None = None) -> int:
    from chaoslink.recording import PlantPart
    from chaoslink.transport import (
        Stalls,
        UdpTransport,
        add_signing_arguments,
        parse,
        serve_process,
        signing_key,
    )

    parser = argparse.ArgumentParser(prog="chaoslink plant", description="chaoslink SITL plant")
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--overrides", default="{}")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--base-port", type=int, default=14560)
    parser.add_argument("--personality", choices=PERSONALITIES, default="px4")
    parser.add_argument("--frame", choices=sorted(FRAMES), default="copter",
                        help="HEARTBEAT type; an ardupilot rover numbers GUIDED 15")
    parser.add_argument("--local-origin", choices=("site", "boot"), default="site",
                        help="local NED around the site's origin, or around where each "
                             "vehicle booted (its own EKF origin, as autopilots do)")
    parser.add_argument("--position-delay", type=float, default=0.0, metavar="S",
                        help="s after boot before the vehicle has a position estimate "
                             "(until then no HOME_POSITION and arming is refused)")
    parser.add_argument("--realtime", action="store_true")
    parser.add_argument("--time-scale", type=float, default=1.0)
    parser.add_argument("--free-run", action="store_true",
                        help="real time from launch, without waiting for every vehicle to "
                             "follow setpoints (a plant flown by a ground station or MAVSDK)")
    parser.add_argument("--vehicles", type=_indices, metavar="I,J,K-L",
                        help="host only these vehicles of the scenario (default: all); each "
                             "keeps its index's port and system id")
    parser.add_argument("--uptime", type=float, default=0.0, metavar="S",
                        help="real time: time_boot_ms as if booted S s before the run")
    parser.add_argument("--on-ground", action="store_true",
                        help="copters start on the ground and need MAV_CMD_NAV_TAKEOFF")
    parser.add_argument("--record", help="write positions to this .rrd part")
    parser.add_argument("--recording-id", default="")
    parser.add_argument("--stats", help="write what each vehicle's link dropped, by reason, "
                                        "and in real time the loop's stalls, to this JSON "
                                        "file when it ends")
    add_signing_arguments(parser)
    args = parser.parse_args(argv)
    key = signing_key(parser, args)
    logging.basicConfig(level=logging.INFO,
                        format="%(asctime)s plant %(levelname)s %(message)s")
    scenario = load_scenario(args.scenario, json.loads(args.overrides))
    realtime = args.realtime or args.free_run
    try:
        plant = Plant(scenario, personality=args.personality, lockstep=not realtime,
                      time_scale=args.time_scale, clock_start=time.monotonic(),
                      free_run=args.free_run, frame=args.frame,
                      position_delay=args.position_delay, local_origin=args.local_origin,
                      hosted=args.vehicles, uptime=args.uptime, on_ground=args.on_ground,
                      key=key, clock=time.time)
    except ValueError as exc:
        parser.error(str(exc))
    if args.record:
        plant.recorder = PlantPart(args.record, args.recording_id, indices=plant.hosted)
        plant.recorder.warm(0.0, plant.p.copy(), ex.leader_of(scenario, 0.0))
    recorder = plant.recorder
    transports = {plant.link(i): UdpTransport(parse(f"udpin:{args.host}:"
                                                    f"{port_of(args.base_port, i)}"))
                  for i in plant.hosted}
    stalls = Stalls() if realtime else None
    try:
        serve_process(plant, transports, stamps=realtime, stalls=stalls)
    finally:
        if recorder is not None:
            recorder.close()
        if args.stats:
            figures = {"drops": {str(v.index): dict(v.endpoint.drops) for v in plant.vehicles}}
            if stalls is not None:
                figures["stalls"] = stalls.figures()
            with open(args.stats, "w", encoding="utf-8") as handle:
                json.dump(figures, handle, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
