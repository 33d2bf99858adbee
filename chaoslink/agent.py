"""The agent: one vehicle's oscillator, estimator and controller, with two MAVLink links.

Theory of operation
-------------------
The agent flies its vehicle exactly as it would a real autopilot (through
:mod:`chaoslink.vehicle`'s adapter, chosen from the vehicle's HEARTBEAT):

    waiting   → heartbeat seen       → configuring (ask LOCAL_POSITION_NED every period
                                        or, in real time, at the telemetry rate, and, with
                                        a range finder, OBSTACLE_DISTANCE; ask
                                        HOME_POSITION)
    configuring → a position and home → arming (MAV_CMD_COMPONENT_ARM_DISARM, repeated
                                        until accepted: autopilots set home once their
                                        estimator has a position, and refuse to arm
                                        before — ArduPilot's "Need Position Estimate")
    arming    → HEARTBEAT armed      → prestreaming (PX4: setpoints for 1 s) → moding
    moding    → HEARTBEAT in GUIDED/OFFBOARD → flying

A copter on the ground (LOCAL_POSITION_NED below half the site's flight altitude) takes
off first, where its autopilot takes MAV_CMD_NAV_TAKEOFF: PX4 once armed (arming →
taking_off → prestreaming), ArduCopter in GUIDED (moding → taking_off → flying). The
command is repeated until acknowledged; the climb is done when the vehicle reports 95 %
of the altitude. In flight an acceleration setpoint's vertical part holds that altitude
(a damped spring on the reported height; zero at the altitude).

Each transition is confirmed from HEARTBEAT, not from a COMMAND_ACK (ArduPilot silently
ignores setpoints outside GUIDED). While flying, every exchange period t_k it needs
three things stamped t_k: its vehicle's position (and scan), and r_i from the medium.
With them it commands the vehicle (:func:`chaoslink.exchange.command`), integrates its
oscillator and estimator over the period with r held (the same compiled step as the
in-process sampled mode), records, and transmits H(x_i), σ_i for t_{k+1}. In lockstep
it waits for those inputs and repeats its own last messages if they do not come; in
real time a timer drives it and the last inputs are held. The real-time clock starts
when r for period 0 comes back: the medium relays period 0 once every agent's first
sample is in, so all agents start together, on no vehicle's clock (an autopilot's
time_boot_ms counts from its own boot, a different one per vehicle). Until then a
vehicle that already follows gets hold setpoints every period (PX4 leaves OFFBOARD
half a second without one).

A vehicle that leaves GUIDED/OFFBOARD while flying, not by the agent's hand (a pilot, a
failsafe), is never taken back: counted as a mode loss and logged. ``--dry-run`` is a
preflight: the vehicle checks above, then five CL_PROBE echoes through the medium, then
a report (``probing`` → ``done``), each check with a time limit.

The period has two halves that need different inputs: the *motion* (the setpoint for
[t_k, t_{k+1}]) needs the vehicle's telemetry, and r only where the command uses what
the medium relays (the formation law); the *chaos* (integrate, record, transmit) needs
only r. In lockstep they advance on their own, the motion at most ``LEAD`` periods
ahead: the vehicle flies period k while the medium computes r_k, so the swarm's clock
goes round two loops side by side (agent → plant → agent, agent → medium → agent)
rather than one chain through all three. Each half computes exactly what it did in
one chain; only the order of the datagrams changes.

In real time every agent's sample for t_(k+1) is due at the same t_k, and the emulator
relays r once the last of them is in: the sample goes out first. The chaos half of period
k is computed when r_k comes (before t_k, on copies of the state), and at t_k the agent
sends that sample alone; the period's record and setpoint follow on its loop's next
wake-up, the one r_(k+1) brings (or half a period after t_k, if r is that late). What is
computed is what it would be all at t_k (a late r_k is used at t_k, as before), from
the telemetry of t_k. At t_k itself only the sample goes out: the latest fix is taken
then and carried on to t_k with the rest (on the periods that fly on it: a setpoint's, a
scan's); telemetry that came while the agent waited is decoded after the sample
(``timer_first``: chaoslink.transport.serve), a fix that came before t_k still the
period's; the state's bounds are checked when it is computed ahead (a state beyond them
is computed again at t_k, which stops the run by name). On two cores with twenty agents,
each its own process, the difference is the emulator's wait for the last sample: twenty
agents' whole periods before, twenty sends now. (The rest on the loop's next turn at
once, as it was at first, kept each agent's wake-up at t_k as long as before: the
agents' samples went out spread over 2.5-3.8 ms of a period, median, most of their
latency: 20 agents at 100 Hz, read from their latencies of 20 s runs. Agents sharing a
process (:class:`AgentGroup`) send a period's samples as one datagram before any rest,
and do the rests at once.)

In real time an r that is late or lost is replaced by the latest one (zero-order hold)
for at most ``exchange.HOLD_TIME`` time units; beyond it the period has no r (r = 0):
the oscillator runs uncoupled and the adaptive law's σ = m/n stays where it was (m and
n then only decay, both at rate ν). Held on for longer, one stale r would drive σ to
mean(h)/r ≈ 0 while the emulator is down, and the swarm would have to learn σ anew
rather than only resynchronize when it is back.

In real time the telemetry comes at ``telemetry_rate`` (20 Hz by default, never faster
than the exchange: what a telemetry radio carries per vehicle, and a swarm of 50 on two
cores spent much of each period on telemetry every period). Period k flies on the latest,
carried on from when it came to t_k by its velocity and the accelerations the agent
commanded for the periods between (:meth:`Agent._reckoned`; a period commanded by
position or velocity: by the velocity alone), for at most two telemetry intervals; a
vehicle silent for longer is taken to be where that leaves it (the link watch holds it
after ``link_timeout``). Against the SITL plant's own state at t_k that is within
float32's rounding. The formation kind's SITL vehicles report a velocity that is not
their position's rate (the paper's drift): their telemetry comes every period, used as
it is.

In real time the setpoints go out at ``setpoint_rate`` at least (20 Hz by default: every
fifth period at 100 Hz), each computed for the periods until the next, which the vehicle
flies it on (the dead reckoning counts it so); a period without one computes no command.
An autopilot needs a few Hz (PX4's offboard mode more than 2), and a swarm of 50 sent 50
setpoint datagrams a period to one plant. Flown so, five-robots at 100 Hz ends 2 s
within 1.3 mm of where a setpoint every period takes it (of 5-7 cm flown). Lockstep, the
formation law (on each period's relay) and tracks (a position each period): every period.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import math
import struct
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from . import exchange as ex
from . import kernel as K
from .errors import SimulationError
from .estimator import sigma_one
from .motion import ray_directions
from .protocol import (
    CHAOS_LIMIT,
    PROBE,
    RX,
    TX,
    Endpoint,
    SetPositionTargetLocalNed,
    chaos_bye,
    chaos_name,
    chaos_target,
    finite_values,
    frames_of,
    interval_settled,
    plausible,
    probe,
    probe_intact,
    rebooted,
    signing_for,
    time_us,
    tx_values,
    within_limit,
)
from .runs import load_scenario
from .safety import Guard, Safety
from .simulate import prepare
from .topology import EventDetector
from .vehicle import ACCEL_ONLY, HOVERING_TYPES, POSITION_VELOCITY, Adapter, adapter_for
from .wire import (
    SECTOR_DEG,
    SECTORS,
    from_global,
    ranges_from_cm,
    scan_offset,
    sector_of_ray,
)

if TYPE_CHECKING:
    from .recording import GroupPart

log = logging.getLogger("chaoslink.agent")
RETRY = 0.25  # s between repeats of an unanswered command or message
ORIGIN_TOLERANCE = 0.5  # m: a vehicle's local origin this close to the site's is the site's
LEAD = 1  # lockstep: periods the motion may run ahead of the chaos (module docstring)
WINDOW = 64  # periods around ours an r may be stamped with (further: dropped, counted)
TLOG_EVERY = 0.05  # s between writes of the tlog (Agent.idle)
QUIET_ROOM = 1.0  # × grace (half a period): the least room to the next sample for a send
POSITION_LIMIT = 1e7  # m: a LOCAL_POSITION_NED further out is not a position
SPEED_LIMIT = 1e4     # m/s
TELEMETRY_RATE = ex.TELEMETRY_RATE  # Hz, real time's telemetry (the module docstring)
SETPOINT_RATE = ex.SETPOINT_RATE    # Hz, real time's setpoints (the module docstring)
COMPANION = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
VEHICLE_ONLY, NO_LINKS = frozenset({"vehicle"}), frozenset()  # (passive links)
MEDIUM_LINK = "medium"  # an AgentGroup's one chaos link, shared by its agents

STATES = ("waiting", "configuring", "arming", "taking_off", "prestreaming", "moding", "flying",
          "probing", "done")
PROBES = 5            # preflight: message-survival probes through the medium
PROBE_WAIT = 2.0      # s after the last probe for the echoes
TAKEOFF_BELOW = 0.5   # of the flight altitude: a hovering vehicle this low is on the ground
TAKEOFF_DONE = 0.95   # of the flight altitude: the climb is over
ALT_KP, ALT_KD = 1.0, 1.4  # altitude hold: 1/s², 1/s (damping ratio 0.7)


@dataclass
class Samples:
    """What the agent records, one row per record time."""

    t: list = field(default_factory=list)
    x: list = field(default_factory=list)
    sigma: list = field(default_factory=list)
    rho: list = field(default_factory=list)
    events: list = field(default_factory=list)


class Agent:
    """The sans-I/O agent of vehicle ``index`` (see the module docstring)."""

    # real time: on a wake-up by the clock alone, the period's sample goes out before the
    # telemetry that came meanwhile is decoded (chaoslink.transport.serve); a fix that
    # came before t_k is still the period's (_from_vehicle)
    timer_first = True

    def __init__(self, scenario, index: int, *, lockstep: bool = True, time_scale: float = 1.0,
                 adapter: Adapter | None = None, tlog=None, part=None,
                 dry_run: bool = False, preflight_timeout: float = 30.0,
                 key: bytes | None = None, clock=None, keep_samples: bool = True,
                 telemetry_rate: float = TELEMETRY_RATE,
                 setpoint_rate: float = SETPOINT_RATE) -> None:
        self.sc, self.i = scenario, index
        self.setup = prepare(scenario)
        init = self.setup.initial
        rows = slice(index, index + 1)
        self.x, self.m, self.n = init.x[rows].copy(), init.m[rows].copy(), init.n[rows].copy()
        self.offsets = self.setup.offsets[rows]
        self.prm = K._parameters(self.setup)
        self.k_ex = max(1, self.setup.exchange_every or 1)
        self.r_held = np.zeros(1)  # r_k held over period k: one array, written each period
        self.period = self.k_ex * scenario.dt
        self.ticks_total = self.setup.n_steps // self.k_ex
        self.rec_ticks = max(1, self.setup.record_every // self.k_ex)
        leader = self.setup.kind == "leader"
        self.scan_ticks = max(1, self.setup.scan_every // self.k_ex) if leader else 0
        self.lockstep, self.time_scale = lockstep, time_scale
        # real time: telemetry every telemetry interval, dead-reckoned to each t_k (the
        # module docstring)
        self.telemetry_interval, self.reckons = ex.fix_interval(
            self.setup.kind, self.period, lockstep, telemetry_rate)
        self.fix_wall: float | None = None  # real time: when the latest telemetry came
        self.accels: dict[int, list | None] = {}  # real time: period → accel commanded
        self.reckoning: tuple | None = None  # the latest telemetry as carried on (_reckoned)
        self.accels_kept = ex.RECKON_INTERVALS * round(self.telemetry_interval / self.period) + 1
        # real time: a setpoint every setpoint_every periods, flown until the next
        self.setpoint_every = ex.setpoint_every(self.setup.kind, self.period, lockstep,
                                                setpoint_rate)
        self.next_setpoint = 0  # the motion period whose setpoint goes out next
        self.sysid = index + 1
        self.site = ex.site_of(scenario)
        motion_accel = getattr(scenario.motion, "accel_max", 1.0)
        # real time: without r for link_timeout s the vehicle is put in its hold mode
        self.link_timeout = (scenario.safety or Safety()).link_timeout
        self.last_r_wall: float | None = None
        self.held = False     # in hold for a lost chaos link; back when r is back
        self.holds = 0
        self.released = False  # out of the follow mode, not by us (pilot, failsafe)
        self.joined_at: int | None = None  # real time: the period a restarted agent joined
        self.last_telemetry_wall: float | None = None  # real time: the vehicle link's watch
        self.vehicle_lost = False
        self.vehicle_losses = 0
        self.vehicle_reboots = 0  # seen in real time, by time_boot_ms going back
        self.mode_losses = 0
        self.next_resume = 0.0
        self.guard = Guard(scenario.safety, scale=self.site.scale,
                           fallback_accel=motion_accel) \
            if scenario.safety is not None else None
        # with a key both links are MAVLink 2 signed (link ids 0 and 1 of this system)
        self.vehicle_link = Endpoint(self.sysid, COMPANION, signing=signing_for(key, 0, clock))
        self.medium_link = Endpoint(self.sysid, COMPANION, signing=signing_for(key, 1, clock),
                                    lean=True)
        self.adapter = adapter
        self.forced_adapter = adapter is not None
        self.state = "waiting"
        self.heartbeat = None
        self.statustexts: set[str] = set()
        self.home = None  # the vehicle's HOME_POSITION: it has a position estimate
        self.origin: np.ndarray | None = None  # its local NED origin on the site, (1, 2)
        self.shifted = False  # that origin is not the site's (LOCAL_POSITION_NED is shifted)
        self.relocating = False  # rebooted: its origin is found again, zero setpoints till then
        self.last_local = None  # (time_boot_ms, position, velocity) in its local frame
        self.height, self.climb_rate = 0.0, 0.0  # m above its local origin, m/s up
        self.takeoff_to: float | None = None  # a take-off pending or climbing, to this height
        self.takeoff_acked = False
        self.streams_set = 0  # acknowledged by the vehicle (_stream_asks): 0, 1, 2
        self.dry_run = dry_run  # stop before arming, with what would happen in self.report
        self.preflight_timeout = preflight_timeout  # s: a check not passed by then fails
        self.preflight_deadline: float | None = None
        self.probes_sent: dict[int, float] = {}      # nonce → when
        self.probes_back: dict[int, tuple[float, bool]] = {}  # nonce → (round trip, intact)
        self.identities: set[tuple[int, int]] = set()  # (autopilot, type) seen on our sysid
        self.others: set[int] = set()  # other autopilots' sysids heard on the vehicle link
        self.farewell_sent = False
        self.report: dict | None = None
        self.tick = 0         # the chaos half: the period whose r is awaited
        self.motion_tick = 0  # the motion half: the period whose setpoint is next
        self.motion_needs_r = self.setup.kind == "formation"
        self.telemetry: dict[int, ex.Telemetry] = {}
        self.scans: dict[int, np.ndarray] = {}
        self.signal: dict[int, tuple[float, ex.Relay | None]] = {}
        self.push = np.zeros((1, 2))
        # what a resend repeats: the message, encoded anew (a signed link drops a repeated
        # frame as a replay: its timestamp was already seen)
        self.last_setpoint: mavlink.MAVLink_message | None = None
        self.last_tx: tuple | None = None  # our latest sample (encode_chaos's arguments)
        self.next_retry = 0.0
        self.next_keepalive = 0.0
        self.prestream_until: float | None = None
        self.started_wall: float | None = None
        self.sent_at: dict[int, float] = {}   # real time: tick → when our sample left
        self.latency = array("f")             # s from our sample out to r back, per period
        self.missed = 0                       # periods whose r was not in when due
        self.missed_ticks = array("l")        # which ones (tools/soak.py tells when)
        self.unheld = 0                       # of them, past HOLD_TIME: run without r
        self.hold_periods = ex.hold_periods(self.period)
        self.overruns = 0                     # periods computed later than one period late
        self.grace = 0.5 * self.period / time_scale  # s a period waits for its r
        # real time: the chaos half of period self.tick, computed when its r came (ahead of
        # t_k), and what is left of the period once its sample has gone out (module
        # docstring)
        self.ahead: tuple | None = None
        self.rest: tuple | None = None
        self.rest_waits = True  # for the loop's next wake-up (AgentGroup: False)
        self.samples = Samples()
        self.keep_samples = keep_samples  # a process writes them to its part instead
        K.warm(self.setup, plant=False, channel=False)
        self.detector = EventDetector(index, scenario.detector, scenario.record_interval)
        self.tlog = tlog
        self.tlog_written = 0.0  # when the tlog was last written out (time.monotonic)
        self.part = part
        if part is not None:
            part.warm(0.0, self.x[0].copy(), 1.0, 0.0)

    # ------------------------------------------------------------------ service API

    def deadline(self) -> float:
        if self.lockstep:  # (no rest to come, no clock to wait for)
            return self.next_retry
        if self.rest is not None and self.state == "flying":
            # the rest of a period whose sample just went out: on the next wake-up (r's),
            # half a period at the latest (module docstring); in a group, at once
            return self._wall_of(self.rest[0]) + self.grace if self.rest_waits else -math.inf
        if self.state == "flying" and not self.lockstep and self.started_wall is not None:
            due = self._wall_of(self.tick)
            return min(self.next_retry, due if self.tick in self.signal else due + self.grace)
        if self._waiting_for_clock():
            return min(self.next_retry, self.next_keepalive)
        return self.next_retry

    def _waiting_for_clock(self) -> bool:
        """Real time: following, but r_0 (the swarm's clock) not back yet."""
        return self.state == "flying" and not self.lockstep and self.started_wall is None

    def done(self) -> bool:
        return self.state == "done"

    def passive(self) -> frozenset[str]:
        """Real time, flying: the vehicle's telemetry need not wake the agent; the latest
        is what a period uses at t_k, read then (chaoslink.transport). Only r and the
        clock do."""
        return VEHICLE_ONLY if self.state == "flying" and not self.lockstep else NO_LINKS

    def on_datagram(self, link: str, data: bytes, peer, now: float):
        out = []
        if link == "vehicle":
            self._log(data)
            for message in self.vehicle_link.receive(data):
                out.extend(self._from_vehicle(message, now))
        else:
            for message in self.medium_link.receive(data):
                self._from_medium(message, now)
        if self.state == "flying" and not (link == "vehicle" and self.rest is not None
                                           and self.rest_waits):
            # (a period's rest waits for the loop's next wake-up: not at t_k, where the
            # telemetry is handed over after the sample went out)
            out.extend(self._lockstep(now) if self.lockstep else self._realtime(now))
        return self._logged(out)

    def quiet(self, now: float) -> bool:
        """Nothing of the exchange due for a while at ``now`` (the loop's clock): in
        lockstep (whose clock waits), before the real-time clock runs, and in real time
        once the period's r is in and its rest done, with half a period or more to the
        next sample: the moment to send the recording (:meth:`idle`). Not between a
        sample out and its r back, nor just before a sample."""
        return self.lockstep or self.state != "flying" or self.started_wall is None or \
            (self.rest is None and self.tick in self.signal
             and self._wall_of(self.tick) - now >= QUIET_ROOM * self.grace)

    def idle(self, *, batch: bool = True, now: float | None = None) -> bool:
        """Everything due is sent: write out the tlog if TLOG_EVERY s have passed, and if
        ``batch``, a send of the recording when one is due. True if it sent one.

        A killed agent so loses at most the last TLOG_EVERY s of its tlog (and a
        wake-up). Written on every wake-up, the tlogs cost a group of 25 agents 18 µs a
        wake-up, 9 this way (in memory, ``tools/bench_parts.py``): about 1 % of an agent
        process's CPU at 100 Hz (``tools/phases.py``). It is also written whenever the
        recording takes its rows, so the tlog is never behind the recording: a lockstep
        run goes through many periods in TLOG_EVERY s, and a kill between the two left
        the recording rows newer than anything in the tlog."""
        now = time.monotonic() if now is None else now
        if now < self.idle_due():
            return False  # nothing due, as most wake-ups find (one test, not five calls)
        part = self.part if batch and self.part is not None and \
            (self.quiet(now) or self.part.overdue(now)) else None
        if now - self.tlog_written >= TLOG_EVERY or part is not None and part.takes_rows(now):
            self.flush_tlog(now)
        return part is not None and part.idle(now)

    def flush_tlog(self, now: float) -> None:
        """Write the tlog out (:meth:`idle`; a group's shared recording part: before it
        takes its agents' rows)."""
        if self.tlog is not None:
            self.tlog.flush()
            self.tlog_written = now

    def idle_due(self) -> float:
        """When :meth:`idle` may next have something to do (its tlog's or its
        recording's time); until the agent is served again (its rows come then)."""
        due = self.tlog_written + TLOG_EVERY if self.tlog is not None else math.inf
        return due if self.part is None else min(due, self.part.due_at())

    def on_timer(self, now: float):
        if self.lockstep and now < self.next_retry and self.state == "flying":
            return []  # nothing of the below: every wake-up of a lockstep flight
        out = []
        if self.dry_run and self.state in ("waiting", "configuring"):
            out.extend(self._preflight(now))  # the timeout of the vehicle checks
        if self._waiting_for_clock() and now >= self.next_keepalive:
            # hold setpoints every period until the clock starts: the vehicle follows
            # already, and an autopilot leaves OFFBOARD without them (PX4 in 0.5 s)
            self.next_keepalive = now + self.period / self.time_scale
            out.append(self._setpoint(np.zeros((1, 2)), 0))
        if now >= self.next_retry:
            self.next_retry = now + RETRY
            out.extend(self._retry(now))
            if self.state not in ("waiting", "configuring", "done"):
                out.extend(self._stream_asks())  # (configuring: in _configure)
        if self.state == "flying" and not self.lockstep:
            out.extend(self._realtime(now))
        return self._logged(out)

    # ------------------------------------------------------------------ vehicle link

    def _from_vehicle(self, message, now: float):
        kind = message.get_type()
        if message.get_srcSystem() != self.sysid:
            if kind == "HEARTBEAT" and message.get_srcComponent() == 1 and \
                    message.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                self.others.add(message.get_srcSystem())
            return []
        if kind == "HEARTBEAT" and message.get_srcComponent() == 1:
            self.identities.add((int(message.autopilot), int(message.type)))
            self.heartbeat = message
            if not self.forced_adapter:
                self.adapter = adapter_for(message)
            return self._advance_state(now)
        if kind in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT") and \
                not self._plausible(kind, message):
            self.vehicle_link.drops["bad_values"] += 1  # NaN, inf, 1e38, off the Earth
            return []
        if kind == "LOCAL_POSITION_NED":
            tick = self._tick_of_ms(message.time_boot_ms)
            again = []
            if not self.lockstep:  # real time flies on the latest: an autopilot's
                self.telemetry.clear()  # time_boot_ms counts from its own boot
                if self.last_local is not None and \
                        rebooted(self.last_local[0], message.time_boot_ms):
                    again = self._vehicle_rebooted(message.time_boot_ms)
            # NED metres of the vehicle's frame → workspace (y, z): position, velocity
            if self.site.identity:  # two arrays, not one converted and cut in two: four
                local = np.array([[message.y, message.x]], dtype=float)  # numpy calls
                velocity = np.array([[message.vy, message.vx]], dtype=float)  # fewer
            else:
                both = self.site.from_en(np.array([[message.y, message.x],
                                                   [message.vy, message.vx]]))
                local, velocity = both[:1], both[1:]
            self.last_local = (int(message.time_boot_ms), local[0], velocity[0])
            self.height, self.climb_rate = -float(message.z), -float(message.vz)
            self.last_telemetry_wall = self.fix_wall = now
            if self.shifted:
                local = local + self.origin
            self.telemetry[tick] = telem = ex.Telemetry(local, velocity)
            if self._before_rest(now):  # the period's fix
                k, _, *rest = self.rest
                self.rest = (k, (telem, now), *rest)
            if self.state in ("configuring", "taking_off"):
                return again + self._advance_state(now)
            return again
        if kind == "GLOBAL_POSITION_INT" and (self.origin is None or self.relocating):
            return self._locate_origin(message, now)
        if kind == "HOME_POSITION":
            self.home = message
            if self.state == "configuring":
                return self._advance_state(now)
            return []
        if kind == "COMMAND_ACK" and message.command == mavlink.MAV_CMD_NAV_TAKEOFF:
            self.takeoff_acked = message.result == mavlink.MAV_RESULT_ACCEPTED
            return []
        if kind == "COMMAND_ACK" and interval_settled(message) and \
                message.target_component in (0, COMPANION):
            if self.streams_set < 2:
                self.streams_set += 1
                return self._stream_asks()  # the next ones at once (none after the last)
            return []
        if kind == "STATUSTEXT":  # why the autopilot refused something: said once
            text = message.text if isinstance(message.text, str) else \
                bytes(message.text).decode(errors="replace")
            if text not in self.statustexts:
                self.statustexts.add(text)
                log.warning("agent %d: vehicle %d says %r", self.i, self.sysid, text)
            return []
        if kind == "OBSTACLE_DISTANCE":
            increment = message.increment_f or message.increment  # the float one wins
            offset_error = (message.angle_offset - scan_offset(self.site) + 180.0) % 360.0 - 180.0
            if increment != SECTOR_DEG or abs(offset_error) > 0.01:
                self.vehicle_link.drops["scan_layout"] += 1  # sectors not where ours are
                return []
            if not self.lockstep:
                self.scans.clear()
            self.scans[self._tick_of_ms(message.time_usec / 1000.0)] = ranges = \
                self._ranges(message)
            if self._before_rest(now) and self._scan_due(self.rest[0]):  # the period's scan
                k, fix, _, *rest = self.rest
                self.rest = (k, fix, ranges, *rest)
        return []

    def _vehicle_rebooted(self, boot_ms: int):
        """Real time: the vehicle's clock went back, it rebooted and forgot the streams it
        was asked for: ask again, now (PX4 streams its defaults meanwhile, ArduPilot
        nothing). Its EKF may have a new origin: found again as before arming, the
        setpoints zero till then. Its mode is lost too: that is the pilot's to give back
        (_advance_state)."""
        self.vehicle_reboots += 1
        log.warning("agent %d: vehicle %d rebooted (time_boot_ms %d, then %d): asking for its "
                    "streams again", self.i, self.sysid, self.last_local[0], boot_ms)
        self.streams_set, self.relocating = 0, True
        return [*self._stream_asks(), self._ask_position()]

    def _ask_position(self):
        return self._command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                             mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)

    @staticmethod
    def _plausible(kind: str, message) -> bool:
        if kind == "LOCAL_POSITION_NED":
            return plausible(message.x, message.y, message.z, limit=POSITION_LIMIT) and \
                plausible(message.vx, message.vy, message.vz, limit=SPEED_LIMIT)
        return -900_000_000 <= message.lat <= 900_000_000 and \
            -1_800_000_000 <= message.lon <= 1_800_000_000

    def _ranges(self, message) -> np.ndarray:
        sensor = self.sc.motion.sensor
        cm = np.asarray(message.distances)[sector_of_ray(np.arange(min(sensor.n_rays, SECTORS)))]
        return ranges_from_cm(cm, sensor.max_range)[None, :]

    def _advance_state(self, now: float):
        """The handshake of the module docstring, driven by what HEARTBEAT says."""
        hb = self.heartbeat
        if self.state == "waiting" and hb is not None:
            self.state = "configuring"
            return self._configure()
        if self.state == "configuring" and self.telemetry and self.home is not None \
                and self.origin is not None:
            self.state = "arming"  # a position estimate: home is set on it
            altitude = float(self.site.altitude)
            if hb.type in HOVERING_TYPES and self.height < TAKEOFF_BELOW * altitude:
                self.takeoff_to = altitude  # on the ground: take off first
            if self.dry_run:  # the vehicle checks passed: now the chaos link's
                self.state = "probing"
                return self._preflight(now)
        if self.state == "arming" and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
            if self.takeoff_to is not None and not self.adapter.takeoff_in_follow_mode:
                self.state = "taking_off"  # PX4: NAV_TAKEOFF once armed, then OFFBOARD
                return self._retry(now)
            self.state = "prestreaming"
            self.prestream_until = now + self.adapter.prestream
        if self.state == "moding" and self.adapter.following(hb):
            if self.takeoff_to is not None:  # ArduCopter: NAV_TAKEOFF in GUIDED
                self.state = "taking_off"
                return self._retry(now)
            return self._start_flying(now)
        if self.state == "flying" and not self.released and not self.adapter.following(hb) \
                and (not self.held or hb.custom_mode != self.adapter.hold_mode):
            # out of GUIDED/OFFBOARD, not by us: a pilot or a failsafe (PX4's offboard
            # loss) has the vehicle. Never taken back: the setpoints go on (ignored by
            # the autopilot, and a stream PX4 needs if the pilot gives OFFBOARD back)
            self.released, self.held = True, False
            self.mode_losses += 1
            log.warning("agent %d: vehicle %d left %s (custom_mode %d): its pilot or failsafe "
                        "has it; not taking it back", self.i, self.sysid, self.adapter.name,
                        hb.custom_mode)
        elif self.state == "flying" and self.released and self.adapter.following(hb):
            self.released = False  # given back
            log.info("agent %d: vehicle %d follows again", self.i, self.sysid)
        if self.state == "taking_off" and self.height >= TAKEOFF_DONE * self.takeoff_to:
            log.info("agent %d: vehicle %d took off to %.1f m", self.i, self.sysid, self.height)
            self.takeoff_to = None
            if self.adapter.takeoff_in_follow_mode:
                return self._start_flying(now)
            self.state = "prestreaming"
            self.prestream_until = now + self.adapter.prestream
        return []

    def _start_flying(self, now: float):
        self.state = "flying"
        log.info("agent %d: vehicle %d follows setpoints (%s)", self.i, self.sysid,
                 self.adapter.name)
        if self.lockstep:
            self.started_wall = now
        return [self._tx(0, now)]  # real time: the clock starts when r_0 is back

    def _locate_origin(self, message, now: float):
        """The vehicle's local NED origin on the site, from a GLOBAL_POSITION_INT and the
        LOCAL_POSITION_NED of the same instant (or of a vehicle standing still).

        Autopilots put local NED around their own EKF origin, one per vehicle; the site's
        frame is everyone's. An origin within ORIGIN_TOLERANCE metres of the site's is
        the site's (the SITL plant's: what is left is the wire's 1e-7° rounding)."""
        if self.last_local is None:
            return []
        t_ms, local, velocity = self.last_local
        still = float(np.hypot(*velocity)) * self.site.scale < 0.2
        if abs(int(message.time_boot_ms) - t_ms) > 100 and not still:
            return []
        placed = from_global(np.array([message.lat]), np.array([message.lon]),
                             np.array([message.alt]), self.site)[0]
        offset = placed - local
        if float(np.hypot(*offset)) * self.site.scale < ORIGIN_TOLERANCE:
            offset = np.zeros(2)
        self.origin = offset[None, :]
        self.shifted = bool(offset.any())
        if self.shifted or self.relocating:
            log.info("agent %d: vehicle %d's local origin is at (%.2f, %.2f) on the site%s",
                     self.i, self.sysid, *offset, " (after its reboot)" if self.relocating
                     else "")
        self.relocating = False
        return self._advance_state(now) if self.state == "configuring" else []

    def farewell(self):
        """What ``[safety] on_exit`` asks of the vehicle when this agent ends (at the end of
        the run, or stopped): its hold mode, a landing, or disarming. Sent once, at once."""
        if self.farewell_sent or self.heartbeat is None or self.adapter is None:
            return []
        self.farewell_sent = True
        action = self.sc.safety.on_exit if self.sc.safety is not None else "none"
        if action == "hold":
            return [self._command(mavlink.MAV_CMD_DO_SET_MODE,
                                  *self.adapter.set_mode(self.adapter.hold_mode))]
        if action == "land":
            return [self._command(mavlink.MAV_CMD_NAV_LAND)]
        if action == "disarm":
            return [self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)]
        return []

    def _preflight(self, now: float):
        """``--dry-run``: probes through the medium, then the report; a check that has not
        passed by the preflight timeout fails, and the report says which."""
        if self.preflight_deadline is None:
            self.preflight_deadline = now + self.preflight_timeout
        if self.state == "probing":
            if len(self.probes_sent) < PROBES:
                nonce = 1 + len(self.probes_sent)
                self.probes_sent[nonce] = now
                return [("medium", self.medium_link.encode(probe(self.i, nonce)), None)]
            last = max(self.probes_sent.values())
            if len(self.probes_back) < PROBES and now < last + PROBE_WAIT:
                return []
        elif now < self.preflight_deadline:
            return []
        self.state, self.report = "done", self._dry_run_report()
        return []

    def _dry_run_report(self) -> dict:
        """What this agent found, and what it would do next (``--dry-run``)."""
        back = list(self.probes_back.values())
        checks = {
            "reachable": self.heartbeat is not None,
            "unique_sysid": len(self.identities) == 1,
            "position_estimate": self.home is not None and bool(self.telemetry)
            and self.origin is not None,
            "chaos_link": len(back) == PROBES and all(intact for _, intact in back)}
        chaos = {"probes": len(self.probes_sent), "returned": len(back),
                 "intact": sum(intact for _, intact in back),
                 "round_trip_ms_median": round(float(np.median([rtt for rtt, _ in back])) * 1e3,
                                               3) if back else None}
        head = {"vehicle": self.sysid, "ok": all(checks.values()), "checks": checks,
                "chaos_link": chaos, "other_autopilots": sorted(self.others)}
        if not checks["unique_sysid"] and self.identities:
            head["sysid_conflict"] = sorted(self.identities)  # two autopilots, one sysid
        if not (checks["reachable"] and checks["position_estimate"]):
            head["stopped_in"] = self.state  # what it was still waiting for
            return head
        telem = self.telemetry[max(self.telemetry)]
        mode = self.adapter.set_mode()
        kind = self.setup.kind
        return {
            **head, "autopilot": self.adapter.name,
            "type": int(self.heartbeat.type), "armed": bool(self.heartbeat.base_mode
                                                              & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
            "custom_mode": int(self.heartbeat.custom_mode),
            "position": [round(float(v), 3) for v in telem.p[0]],
            "local_origin": [round(float(v), 3) for v in self.origin[0]],
            "home": [int(self.home.latitude), int(self.home.longitude), int(self.home.altitude)],
            "height": round(self.height, 2),
            "would": [
                "arm (MAV_CMD_COMPONENT_ARM_DISARM), repeated until HEARTBEAT says armed",
                *([f"take off to {self.takeoff_to:g} m (MAV_CMD_NAV_TAKEOFF"
                   f"{', in GUIDED' if self.adapter.takeoff_in_follow_mode else ''}), "
                   f"done at {TAKEOFF_DONE * self.takeoff_to:g} m"]
                  if self.takeoff_to is not None else []),
                *([f"stream hold setpoints for {self.adapter.prestream:g} s"]
                  if self.adapter.prestream else []),
                (f"DO_SET_MODE {mode[0]:g}, {mode[1]:g}, {mode[2]:g} (follow mode "
                 f"custom_mode {self.adapter.follow_mode}) and wait for HEARTBEAT to show it"),
                (f"send {'position + velocity' if kind == 'tracks' else 'acceleration'} "
                 f"setpoints every {self.period:g} s of {self.sc.duration:g} "
                 f"({'lockstep' if self.lockstep else 'real time'})")],
            "safety": None if self.sc.safety is None else {
                k: v for k, v in vars(self.sc.safety).items() if v is not None},
        }

    def _stream_asks(self):
        """The streams asked of the vehicle, each until it acknowledges: first the
        telemetry every period, alone (an acknowledgement of SET_MESSAGE_INTERVAL does not
        say which message it is for), then the range finder's and the unwanted ones off.

        Not until telemetry comes: PX4 streams to any peer at its defaults, so telemetry
        comes even when the request was lost (in memory, with the requests of the first
        half second lost, a lockstep run took 8 times as long, its periods asked for)."""
        if self.streams_set == 0:
            return [self._command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                  mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                  self.telemetry_interval * 1e6)]
        if self.streams_set == 1:
            scan = self.sc.motion.sensor.period * 1e6 if self.scan_ticks else -1.0
            out = [self._command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                 mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE, scan)]
            for unused in (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                           mavlink.MAVLINK_MSG_ID_ATTITUDE):
                out.append(self._command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, unused, -1.0))
            return out
        return []

    def _configure(self):
        out = self._stream_asks()
        if self.home is None:  # autopilots set home once their estimator has a position
            out.append(self._command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                     mavlink.MAVLINK_MSG_ID_HOME_POSITION))
        if self.origin is None:  # where the vehicle's local frame is on the site
            out.append(self._ask_position())
        return out

    def _retry(self, now: float):
        """Repeat whatever the current state is waiting for."""
        if self.state == "waiting":
            beat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                     mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
            return [("vehicle", self.vehicle_link.encode(beat), None)]
        if self.state == "configuring":
            return self._configure()
        if self.state == "probing":
            return self._preflight(now)
        if self.state == "arming":
            return [self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)]
        if self.state == "taking_off":
            if self.takeoff_acked:
                return []  # climbing: no setpoint (one would end ArduCopter's take-off)
            target = self.takeoff_to
            if self.adapter.takeoff_amsl:  # PX4: above mean sea level
                target += self.home.altitude / 1e3
            return [self._command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0,
                                  target)]
        if self.state == "prestreaming":
            out = [self._setpoint(np.zeros((1, 2)), 0)]
            if now >= self.prestream_until:
                self.state = "moding"
            return out
        if self.state == "moding":
            return [self._setpoint(np.zeros((1, 2)), 0),
                    self._command(mavlink.MAV_CMD_DO_SET_MODE, *self.adapter.set_mode())]
        if self.state == "flying" and not self.lockstep and self.started_wall is None:
            return [("medium", self.medium_link.encode_chaos(*self.last_tx), None)]  # the first
            # sample, until r_0 is back
        if self.state == "flying" and self.lockstep:
            out = []
            if self.last_tx is not None and self.tick not in self.signal:
                out.append(("medium", self.medium_link.encode_chaos(*self.last_tx), None))
            if self.last_setpoint is not None:
                out.append(("vehicle", self.vehicle_link.encode(self.last_setpoint), None))
            k = self.motion_tick
            if k < self.ticks_total and k not in self.telemetry:
                out.append(self._command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                         mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED))
            if k < self.ticks_total and self._scan_due(k) and \
                    k not in self.scans:
                out.append(self._command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                         mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE))
            return out
        if self.state == "flying" and self.relocating:
            return [self._ask_position()]
        return []

    def _command(self, command: int, *params: float):
        padded = (list(params) + [0.0] * 7)[:7]
        message = mavlink.MAVLink_command_long_message(self.sysid, 1, command, 0, *padded)
        return ("vehicle", self.vehicle_link.encode(message), None)

    def _setpoint(self, accel: np.ndarray, t_ms: int, cmd: ex.Command | None = None):
        return ("vehicle", self.vehicle_link.encode(self._setpoint_message(accel, t_ms, cmd)),
                None)

    def _setpoint_message(self, accel: np.ndarray, t_ms: int, cmd: ex.Command | None = None):
        site = self.site  # workspace (y, z) → NED (north, east) metres of the site's frame
        if cmd is not None and cmd.position is not None:
            p, v = site.to_en(cmd.position[0] - self.origin[0]), site.to_en(cmd.velocity[0])
            message = SetPositionTargetLocalNed(
                t_ms, self.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_VELOCITY,
                float(p[1]), float(p[0]), -float(site.altitude),
                float(v[1]), float(v[0]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        else:
            (east, north), = site.to_en(accel).tolist()  # its one row
            message = SetPositionTargetLocalNed(
                t_ms, self.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, ACCEL_ONLY, 0.0, 0.0, 0.0,
                0.0, 0.0, 0.0, north, east, self._hold_altitude(), 0.0, 0.0)
        return message

    def _hold_altitude(self) -> float:
        """The vertical (down) acceleration that holds a hovering vehicle at the site's
        altitude: zero there, at rest; clipped to the horizontal limit."""
        hb = self.heartbeat
        if hb is None or hb.type not in HOVERING_TYPES or self.state != "flying":
            return 0.0
        up = ALT_KP * (float(self.site.altitude) - self.height) - ALT_KD * self.climb_rate
        safety = self.sc.safety
        limit = safety.max_accel if safety is not None and safety.max_accel is not None \
            else 1.0
        return -min(max(float(up), -limit), limit) + 0.0  # + 0.0: never -0.0 on the wire

    # ------------------------------------------------------------------ chaos link

    def _from_medium(self, message, now: float) -> None:
        name = chaos_name(message)
        if name == PROBE and int(message.array_id) == self.i:
            nonce = int(message.time_usec)
            if nonce in self.probes_sent and nonce not in self.probes_back:
                self.probes_back[nonce] = (now - self.probes_sent[nonce], probe_intact(message))
            return
        if name != RX or int(message.array_id) != self.i:
            return
        if not finite_values(message, 1 + 2 * self.sc.n_agents):
            self.medium_link.drops["bad_values"] += 1
            return
        tick = self._tick_of_us(message.time_usec)
        joining = not self.lockstep and self.started_wall is None
        if abs(tick - self.tick) > WINDOW and not joining:  # not near ours: kept forever
            self.medium_link.drops["out_of_window"] += 1
            return
        relay = None
        if self.setup.kind == "formation" or self.sc.identification is not None:
            count = self.sc.n_agents
            sigma = np.array(message.data[1:1 + count], dtype=float)
            bearings = np.zeros((count, count))
            bearings[self.i] = np.array(message.data[1 + count:1 + 2 * count], dtype=float)
            relay = ex.Relay(sigma, bearings)
        self.last_r_wall = now
        if joining and self.state == "flying":
            # real time: the swarm's clock starts when r_0 is back. The medium relays
            # period 0 once every agent's first sample is in, so every agent starts at
            # the same moment, whatever its vehicle's clock says
            self.started_wall = now - tick * self.period / self.time_scale
            if tick > 0:  # the swarm flies already (this agent was restarted): join it at
                self.tick = self.motion_tick = tick  # its period, from our initial state
                self.joined_at = tick
                log.info("agent %d: joins the running swarm at t = %g", self.i,
                         tick * self.period)
        if tick in self.sent_at:
            self.latency.append(now - self.sent_at.pop(tick))
        r = float(message.data[0])
        if tick == self.tick and not self.lockstep and self.started_wall is not None and \
                self.state == "flying" and tick < self.ticks_total and \
                (tick not in self.signal or self.signal[tick][0] != r):  # (not a duplicate)
            self._compute_ahead(tick, r)
        self.signal[tick] = (r, relay)

    def _tx(self, tick: int, now: float | None = None):
        if now is not None and not self.lockstep and tick > 0:  # 0: before the clock starts
            self.sent_at[tick] = now
            self.sent_at.pop(tick - 64, None)  # never answered: no longer waited for
        h, sigma = ex.transmit_one(self.x, self.m, self.n, self.sc)
        self.last_tx = (TX, self.i, time_us(tick * self.period), tx_values(h, sigma))
        return ("medium", self.medium_link.encode_chaos(*self.last_tx), None)

    # ------------------------------------------------------------------ one period

    def _lockstep(self, now: float):
        """Advance each half as far as its inputs allow (module docstring)."""
        out = []
        signal, telemetry = self.signal, self.telemetry
        progressed = True
        while progressed and self.state == "flying":
            progressed = False
            k = self.tick  # first: the sample is what the emulator, and so everyone, waits on
            if k in signal and (not self.motion_needs_r or self.motion_tick > k
                                or k >= self.ticks_total):
                out.extend(self._chaos(k, signal[k]))
                progressed = True
            k = self.motion_tick
            if k in telemetry and self.state == "flying" and k < self.ticks_total and \
                    k <= self.tick + LEAD and self._motion_ready(k):
                out.extend(self._motion(k, telemetry[k], self.scans.get(k),
                                        signal[k][1] if self.motion_needs_r else None))
                self.motion_tick = k + 1
                progressed = True
            if progressed:
                self.next_retry = now + RETRY
        return out

    def _motion_ready(self, k: int) -> bool:
        scan_due = self._scan_due(k)
        return k in self.telemetry and not (scan_due and k not in self.scans) and \
            (not self.motion_needs_r or k in self.signal)

    def _wall_of(self, tick: int) -> float:
        return self.started_wall + tick * self.period / self.time_scale

    def _scan_due(self, k: int) -> bool:
        """Period k's motion takes a range scan (the leader kind's, every scan_ticks)."""
        return bool(self.scan_ticks) and k % self.scan_ticks == 0

    def _before_rest(self, now: float) -> bool:
        """Real time: an input that came at ``now``, before t_k of the period whose rest
        is still to come, handed over after its sample went out (serve's timer_first):
        that period's input."""
        return self.rest is not None and now < self._wall_of(self.rest[0])

    def _link_watch(self, now: float):
        """Real time: hold the vehicle while the chaos link is lost, resume when r is back.

        The chaos half goes on (the emulator needs our samples to come back); the motion
        half streams zero setpoints meanwhile, which keeps a PX4 stream alive for the
        return to OFFBOARD and which an autopilot in its hold mode ignores."""
        if self.state != "flying" or self.last_r_wall is None or self.released:
            return []  # released: the pilot's or the failsafe's, not ours to hold
        lost = now - self.last_r_wall > self.link_timeout
        if lost and not self.held:
            self.held, self.holds = True, self.holds + 1
            log.warning("agent %d: no r for %.1f s: vehicle %d to its hold mode", self.i,
                        now - self.last_r_wall, self.sysid)
            return [self._command(mavlink.MAV_CMD_DO_SET_MODE,
                                  *self.adapter.set_mode(self.adapter.hold_mode))]
        if self.held and not lost:
            if self.heartbeat is not None and self.adapter.following(self.heartbeat):
                self.held = False
                log.info("agent %d: r is back: vehicle %d follows again", self.i, self.sysid)
            elif now >= self.next_resume:
                self.next_resume = now + RETRY
                return [self._command(mavlink.MAV_CMD_DO_SET_MODE, *self.adapter.set_mode())]
        return []

    def _vehicle_watch(self, now: float) -> None:
        """Real time: no telemetry for link_timeout s means the vehicle link is lost. The
        setpoints sent meanwhile are zero (nothing flown on a stale position, should the
        link come back before the autopilot's own failsafe has held the vehicle)."""
        if self.last_telemetry_wall is None or self.state != "flying":
            return
        lost = now - self.last_telemetry_wall > self.link_timeout
        if lost and not self.vehicle_lost:
            self.vehicle_lost, self.vehicle_losses = True, self.vehicle_losses + 1
            self.streams_set = 0  # it may have forgotten them: asked again until acknowledged
            log.warning("agent %d: no telemetry from vehicle %d for %.1f s: the vehicle link "
                        "is lost (its autopilot's failsafe holds it)", self.i, self.sysid,
                        now - self.last_telemetry_wall)
        elif self.vehicle_lost and not lost:
            self.vehicle_lost = False
            log.info("agent %d: vehicle %d's telemetry is back", self.i, self.sysid)

    def _realtime(self, now: float):
        self._vehicle_watch(now)
        out = self._link_watch(now)
        if self.rest is not None:
            out.extend(self._rest())
        while self.state == "flying" and self.started_wall is not None and \
                now >= self._wall_of(self.tick):
            k = self.tick
            if k not in self.signal and now < self._wall_of(k) + self.grace:
                break  # r for this period may still come: wait for it, up to the grace
            if now > self._wall_of(k + 1):
                self.overruns += 1
            fix = (self.telemetry[max(self.telemetry)] if self.telemetry else None,
                   self.fix_wall)  # the latest at t_k, carried on to t_k when it is flown
            scan = self.scans[max(self.scans)] if self.scans else None
            scan = scan if self._scan_due(k) else None
            signal = self._signal_at(k)
            ahead, self.ahead = self.ahead, None
            if ahead is not None and ahead[0] == k and ahead[1] == signal[0]:
                self.rest = (k, fix, scan, signal, (self.x, self.m, self.n))
                out.append(self._sample_ahead(k, ahead, now))
                break  # the sample alone, now; the rest of the period on the next turn
            out.extend(self._period(k, self._flown_on(k, scan, *fix), scan, signal, now))
        return out

    def _flown_on(self, k: int, ranges, telem: ex.Telemetry | None, fix_wall: float | None):
        """Real time: what period k flies on, the latest telemetry at t_k (none yet:
        zeros) carried on to t_k (:meth:`_reckoned`); None on a period that neither
        sends a setpoint nor scans (:meth:`_motion` uses none there: 4 of 5 at 100 Hz)."""
        if ranges is None and k < self.next_setpoint:
            return None
        if telem is None:
            return ex.Telemetry(np.zeros((1, 2)), np.zeros((1, 2)))
        return self._reckoned(telem, k, fix_wall)

    def _reckoned(self, telem: ex.Telemetry, k: int, fix_wall: float | None) -> ex.Telemetry:
        """Real time: the latest telemetry carried on from when it came to t_k, by its
        velocity and the accelerations commanded since, period by period (a position or
        velocity setpoint's period: by the velocity alone); for ex.RECKON_INTERVALS telemetry
        intervals at most (a vehicle silent for longer: where that leaves it).

        The same telemetry is carried on to each period until the next comes: each time
        on from where the last left it (``reckoning``; each period's acceleration is set
        once), which is what the whole way from the fix computes, to rounding.

        ``fix_wall``: when ``telem`` came (the latest at t_k; computed for the period's
        rest, after its sample went out, when a newer one may have come)."""
        if not self.reckons or fix_wall is None:
            return telem
        t_k = k * self.period
        t = start = max((fix_wall - self.started_wall) * self.time_scale,
                        t_k - ex.RECKON_INTERVALS * self.telemetry_interval)
        if t >= t_k:
            return telem
        period, accels = self.period, self.accels
        memo = self.reckoning
        if memo is not None and memo[0] is telem and memo[1] == start and memo[2] <= k:
            _, _, j, py, pz, vy, vz = memo  # the state at t_j, a period's start
            t = j * period
        else:
            (py, pz), (vy, vz) = telem.p[0].tolist(), telem.v[0].tolist()
            j = math.floor(t / period + 1e-9)
        while t < t_k:
            end = min((j + 1) * period, t_k)
            dt, accel = end - t, accels.get(j)
            if accel is None:
                py, pz = py + vy * dt, pz + vz * dt
            else:
                ay, az = accel
                py, pz = py + (vy + 0.5 * ay * dt) * dt, pz + (vz + 0.5 * az * dt) * dt
                vy, vz = vy + ay * dt, vz + az * dt
            t, j = end, j + 1
        self.reckoning = (telem, start, k, py, pz, vy, vz)
        both = np.array([[py, pz], [vy, vz]])
        return ex.Telemetry(both[:1], both[1:])

    def _compute_ahead(self, k: int, r: float) -> None:
        """Real time: period k's chaos half as soon as r_k is in, on copies of the state;
        at t_k only its sample is left to send (:meth:`_sample_ahead`). What is computed
        is what :meth:`_chaos` would compute at t_k from the same r_k. A state beyond its
        bounds leaves nothing ahead: at t_k :meth:`_chaos` computes it again, and stops
        the run by name."""
        x, m, n = self.x.copy(), self.m.copy(), self.n.copy()
        K.chaos_steps(self.prm, x, m, n, np.array([r]), self.k_ex)
        if not _bounded(x, m, n):
            self.ahead = None
            return
        h, sigma = ex.transmit_one(x, m, n, self.sc)
        sample = (TX, self.i, time_us((k + 1) * self.period), tx_values(h, sigma))
        self.ahead = (k, r, (x, m, n), sample, self.medium_link.encode_chaos(*sample))

    def _sample_ahead(self, k: int, ahead: tuple, now: float):
        """t_k, with period k's chaos half computed ahead: the state steps on and its
        sample goes out first, before anything else of the period is done (the emulator,
        and so every agent, waits on it)."""
        _, _, (x, m, n), sample, data = ahead
        self.x, self.m, self.n = x, m, n
        self.tick = k + 1
        self.sent_at[self.tick] = now
        self.sent_at.pop(self.tick - 64, None)
        self.last_tx = sample
        return ("medium", data, None)

    def _rest(self):
        """What is left of a period whose sample went out first: its record (of the
        state at t_k) and its setpoint."""
        (k, fix, scan, signal, before), self.rest = self.rest, None
        telem = self._flown_on(k, scan, *fix)
        if k % self.rec_ticks == 0:
            self._record(k * self.period, np.array([signal[0]]), *before)
        _prune(self.signal, k)
        self.motion_tick = k + 1
        return self._motion(k, telem, scan, signal[1])

    def _signal_at(self, k: int) -> tuple:
        """r_k, or the latest r held over (ex.hold_periods), or none (module docstring)."""
        if k in self.signal:
            return self.signal[k]
        self.missed += 1
        self.missed_ticks.append(k)
        if not self.signal:
            return (0.0, None)
        latest = max(self.signal)
        if k - latest > self.hold_periods:
            self.unheld += 1  # the relay (what the motion needs) is still the latest one
            return (0.0, self.signal[latest][1])
        return self.signal[latest]

    def stats(self) -> dict:
        """Real-time figures of this agent's chaos link (lockstep: none), how often the
        safety limits and the failsafes acted, and what each of its links dropped, by
        reason (its own endpoints' counts: what a group's shared chaos link could not
        hand to any of its agents is the group's, :attr:`AgentGroup.drops`)."""
        lat = np.array(self.latency, dtype=np.float64)
        return {"periods": self.tick, "missed": self.missed, "unheld": self.unheld,
                "overruns": self.overruns, "missed_ticks": self.missed_ticks.tolist(),
                "clock_start": self.started_wall, "time_scale": self.time_scale,
                "replies": len(lat), "latency_s": lat.round(7).tolist(),
                "safety": dict(self.guard.counts) if self.guard is not None else {},
                "holds": self.holds, "mode_losses": self.mode_losses,
                "vehicle_link_losses": self.vehicle_losses,
                "vehicle_reboots": self.vehicle_reboots,
                "drops": {"vehicle": dict(self.vehicle_link.drops),  # by reason, each link
                          "medium": dict(self.medium_link.drops)}}

    def _period(self, k: int, telem: ex.Telemetry, ranges, signal, now: float | None = None):
        """Command, integrate, record, transmit: one exchange period from t_k (real time)."""
        self.motion_tick = k + 1
        return [*self._motion(k, telem, ranges, signal[1]), *self._chaos(k, signal, now)]

    def _motion(self, k: int, telem: ex.Telemetry | None, ranges, relay) -> list:
        """The setpoint for [t_k, t_{k+s}] from the telemetry (and relay) of t_k, s being
        ``setpoint_every`` (1 in lockstep): none on the periods between, where the
        vehicle flies the last one on (``telem`` may be None on them, if none scans)."""
        t = k * self.period
        if ranges is not None:
            directions = ray_directions(telem.v, self.sc.motion.sensor)
            self.push = K.repulsion(ranges, directions, self.sc.motion)
        _prune(self.telemetry, k)  # (what period k uses is passed in)
        _prune(self.scans, k)
        if k < self.next_setpoint:
            if self.reckons:
                self.accels[k] = self.accels.get(k - 1)  # the last setpoint's, flown on
            return []
        self.next_setpoint = k + self.setpoint_every
        t_next = t + self.setpoint_every * self.period
        cmd = ex.command(self.sc, t, t_next, telem, self.push, self.offsets, relay,
                         rows=slice(self.i, self.i + 1) if relay is not None or
                         self.setup.kind == "tracks" else slice(None))
        if self.guard is not None:
            cmd = self._guarded(cmd, telem)
        if self.held or self.vehicle_lost or self.relocating:  # a link is lost, or the
            cmd = ex.Command(np.zeros((1, 2)))  # frame: hold (_link_watch, _vehicle_watch)
        if self.reckons:  # what the vehicle flies on this period (_reckoned)
            self.accels[k] = cmd.accel[0].tolist() if cmd.position is None else None
            if len(self.accels) > 2 * self.accels_kept:  # (every few periods, not each)
                for old in [j for j in self.accels if j < k - self.accels_kept]:
                    del self.accels[old]
        self.last_setpoint = self._setpoint_message(cmd.accel, round((t + self.period) * 1e3),
                                                    cmd)
        return [("vehicle", self.vehicle_link.encode(self.last_setpoint), None)]

    def _guarded(self, cmd: ex.Command, telem: ex.Telemetry) -> ex.Command:
        """The command within the scenario's [safety] limits (chaoslink.safety)."""
        before = sum(self.guard.counts.values())
        if cmd.position is not None:
            p, v = self.guard.position(cmd.position[0], cmd.velocity[0])
            cmd = ex.Command(cmd.accel, p[None, :], v[None, :])
        else:
            cmd = ex.Command(self.guard.accel(telem.p[0], telem.v[0], cmd.accel[0])[None, :])
        if sum(self.guard.counts.values()) > before and before == 0:
            log.warning("agent %d: safety limits act on vehicle %d (%s)", self.i, self.sysid,
                        ", ".join(sorted(self.guard.counts)))
        return cmd

    def _chaos(self, k: int, signal, now: float | None = None):
        """Record at t_k, integrate over the period with r_k held, transmit for t_{k+1}."""
        r, _relay = signal
        r_held = self.r_held
        r_held[0] = r
        if k % self.rec_ticks == 0:
            self._record(k * self.period, r_held)
        _prune(self.signal, min(k, self.motion_tick))
        if k >= self.ticks_total:
            self.state = "done"
            bye = ("medium", self.medium_link.encode(chaos_bye(self.i, k * self.period)), None)
            return [*self.farewell(), bye]
        K.chaos_steps(self.prm, self.x, self.m, self.n, r_held, self.k_ex)
        if not _bounded(self.x, self.m, self.n):
            # as chaoslink simulate stops: by name (beyond CHAOS_LIMIT no link carries it:
            # it would go on as dropped "bad values", a diverged run in disguise)
            t = (k + 1) * self.period
            raise SimulationError(f"the oscillator or estimator of agent {self.i} became "
                                  f"non-finite by t = {t:g} (or beyond {CHAOS_LIMIT:g}; "
                                  f"r = {r:g} held over the period: a coupling too strong "
                                  "for the exchange period?)", t=t, agent=self.i)
        self.tick = k + 1
        return [self._tx(self.tick, now)]

    def _record(self, t: float, r: np.ndarray, x: np.ndarray | None = None,
                m: np.ndarray | None = None, n: np.ndarray | None = None) -> None:
        """The state at t (the agent's own unless given) and r_k, to the samples, the
        event detector and the part."""
        x = self.x if x is None else x
        sigma = sigma_one((self.m if m is None else m).item(0),
                          (self.n if n is None else n).item(0), self.sc.estimator)
        h = x.item(0)
        rho = 0.0 if r[0] == 0.0 else h / float(r[0])
        s = self.samples
        events = self.detector.push(round(t * 1e9) / 1e9, sigma, rho)  # (np.rint's value)
        if self.keep_samples:  # in memory (tests, tools); a process keeps no history
            s.t.append(t)
            s.x.append(x[0].copy())
            s.sigma.append(sigma)
            s.rho.append(rho)
            s.events.extend(events)
        if self.part is not None:
            self.part.add(t, x[0].copy(), sigma, rho)
            if events:
                self.part.events([e.as_dict() for e in events])

    def _tick_of_ms(self, ms: float) -> int:
        return int(round(ms / (self.period * 1e3)))

    def _tick_of_us(self, us: float) -> int:
        return int(round(us / (self.period * 1e6)))

    # ------------------------------------------------------------------ tlog

    def _log(self, data: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + data)

    def _logged(self, out):
        if self.tlog is None:
            return out
        for link, data, _ in out:
            if link == "vehicle":
                self._log(data)
        return out


def _bounded(x: np.ndarray, m: np.ndarray, n: np.ndarray) -> bool:
    """One agent's oscillator state finite and within CHAOS_LIMIT, its estimator finite
    (Python floats: a few NumPy reductions of three numbers cost more than the period's
    integration)."""
    (row,) = x.tolist()  # an agent's one row
    return within_limit(row, CHAOS_LIMIT) and within_limit(m.tolist() + n.tolist(), math.inf)


PRUNE_AT = 8  # inputs a store holds before it is pruned (every few periods, not each)


def _prune(store: dict, k: int) -> None:
    """Forget inputs older than period ``k``, but the latest (what a hold falls back on),
    once the store holds ``PRUNE_AT``: until then the few older ones cost nothing (a
    period's input is looked up by its period, and a hold takes the latest)."""
    if len(store) < PRUNE_AT or min(store) >= k:
        return
    latest = max(store)
    for old in [key for key in store if key < k and key != latest]:
        del store[old]


class AgentGroup:
    """Several agents served by one process, each still its own MAVLink identity: its own
    system id, endpoints, sequence numbers and signing stream on both links. Each has its
    own vehicle link (``"I:vehicle"`` for agent I); the chaos link to the emulator is one
    socket for all of them (``"medium"``), as a companion computer's components share
    their one link to a router. What comes in on it is cut into frames, and each frame is
    handed to the agent its array_id names (:func:`chaoslink.protocol.chaos_target`),
    whose own endpoint checks it; a frame for none of them is a counted drop
    (``drops``). What they send on it goes out bundled (``chaoslink.transport``): a
    period's samples in one datagram, and the emulator's r's for them in one. Nothing
    else is shared but the loop: what each computes is what it would alone.

    The group wakes several times a period, and most wake-ups concern a few of its
    agents: the ones whose datagrams came, or whose period is due. So it asks each agent
    for its deadline, its passive links and what its ``idle`` waits on only after that
    agent was served, and serves an agent flying in real time on a wake-up only when its
    deadline has come (its period: its link watches then run once a period, not on every
    wake-up of the group). Asking all of them on every wake-up, a group of 25 agents in
    a swarm of 50 at 100 Hz spent 113-127 µs of CPU a period in ``deadline`` and
    ``passive``; 28-29 this way (``tools/phases.py --size 50``, interleaved), about 2 %
    of the group's CPU."""

    timer_first = True  # its agents' samples out first (Agent.timer_first)

    def __init__(self, agents: list[Agent], part: GroupPart | None = None) -> None:
        self.agents = {agent.i: agent for agent in agents}
        for agent in agents:
            # a period's samples leave together (one datagram) before any agent's rest:
            # the rests right after them, not all with the r's (one long wake-up instead
            # of two: the group's longest went from 5-12 to 6-27 ms, tools/phases.py)
            agent.rest_waits = False
        self.part = part  # the agents' one recording part, if they share one (its batches
        # are the group's to send: chaoslink.recording.GroupPart)
        # the group's link names, made once (a wake-up handles dozens of datagrams)
        self.tags = {agent.i: {"vehicle": f"{agent.i}:vehicle", "medium": MEDIUM_LINK}
                     for agent in agents}
        self.routes = {tags["vehicle"]: self.agents[i] for i, tags in self.tags.items()}
        self.drops: collections.Counter = collections.Counter()  # the shared chaos link's
        # per agent, as of when it was last served: its deadline, when its idle() may
        # next have something to do, its passive links; served since: to be asked again
        self.due = dict.fromkeys(self.agents, -math.inf)
        self.idle_due = dict.fromkeys(self.agents, -math.inf)
        self.links: dict[int, frozenset[str]] = dict.fromkeys(self.agents, NO_LINKS)
        self.served = set(self.agents)
        self.passive_tags: frozenset[str] = frozenset()

    def _tagged(self, index: int, outgoing):
        tags = self.tags[index]
        return [(tags[link], data, peer) for link, data, peer in outgoing]

    def _refresh(self) -> None:
        changed = False
        for i in self.served:
            agent = self.agents[i]
            self.due[i], self.idle_due[i] = agent.deadline(), agent.idle_due()
            links = agent.passive()
            if links != self.links[i]:
                self.links[i], changed = links, True
        self.served.clear()
        if changed:
            self.passive_tags = frozenset(self.tags[i][link] for i, links in self.links.items()
                                          for link in links)

    def deadline(self) -> float:
        self._refresh()
        return min(self.due.values())

    def done(self) -> bool:
        return all(agent.done() for agent in self.agents.values())

    def passive(self) -> frozenset[str]:
        self._refresh()
        return self.passive_tags

    def on_datagram(self, link: str, data: bytes, peer, now: float):
        if link == MEDIUM_LINK:
            return self._from_medium(data, peer, now)
        agent = self.routes[link]
        self.served.add(agent.i)
        return self._tagged(agent.i, agent.on_datagram("vehicle", data, peer, now))

    def _from_medium(self, data: bytes, peer, now: float):
        """Each frame of a datagram to the agent it names; what is not a whole frame for
        one of them is counted, by what it is, and goes no further."""
        out = []
        for frame in frames_of(data, self.drops):
            agent = self.agents.get(chaos_target(frame))
            if agent is None:
                self.drops["not_ours"] += 1  # another message, or for an agent elsewhere
                continue
            self.served.add(agent.i)
            out.extend(self._tagged(agent.i, agent.on_datagram("medium", frame, peer, now)))
        return out

    def on_timer(self, now: float):
        self._refresh()
        out = []
        for i, agent in self.agents.items():
            if now < self.due[i] and agent.state == "flying" and not agent.lockstep:
                continue  # not its period yet: nothing to do (the class docstring)
            self.served.add(i)
            sent = agent.on_timer(now)
            if sent:
                out.extend(self._tagged(i, sent))
        return out

    def idle(self) -> None:
        """Every agent's tlog (when due), and at most one send of the agents' recording
        batches per wake-up. The agents of a group start together, so their batches fall
        due together: sent in one go, they made the group's longest wake-ups, 12.6-14.2 ms
        of CPU for 20 agents in a swarm of 40 at 100 Hz, more than a period; 5.8-8.3 ms
        with one a wake-up (``tools/phases.py``; a send costs 0.3-1 ms here, whatever its
        rows). One at a time, each waits a few wake-ups at most (a group wakes several
        times a period). With one part for all (``part``: a :class:`GroupPart`, as
        ``chaoslink agent`` makes it) a batch is one send, and the group's: every agent's
        tlog is written out first when the part takes its rows, as an agent alone does."""
        self._refresh()
        sent, now = False, time.monotonic()
        if self.part is not None and self.part.due(now) and (
                all(agent.quiet(now) for agent in self.agents.values())
                or self.part.overdue(now)):
            if self.part.takes_rows(now):  # the tlogs never behind the recording (Agent.idle)
                for agent in self.agents.values():
                    agent.flush_tlog(now)
            sent = self.part.idle(now)
        for i, agent in self.agents.items():
            if now >= self.idle_due[i]:
                self.served.add(i)
                sent = agent.idle(batch=not sent, now=now) or sent


def _for_agent(template: str | None, index: int) -> str | None:
    """A per-agent path: ``{id}`` in ``template`` is the agent index."""
    return None if template is None else template.replace("{id}", str(index))


def main(argv: list[str] | None = None) -> int:
    """``chaoslink agent``: the agent of one vehicle, or of several in one process (each
    ``--id`` with its own ``--vehicle``)."""
    from .recording import AgentPart, GroupPart
    from .transport import (
        BUNDLE,
        Stalls,
        TransportError,
        UdpTransport,
        add_signing_arguments,
        open_transport,
        serve_process,
        signing_key,
    )
    from .vehicle import ADAPTERS

    parser = argparse.ArgumentParser(prog="chaoslink agent",
                                     description="the agent of one vehicle (or several)")
    parser.add_argument("--vehicle", required=True, action="append",
                        help="udpout:HOST:PORT, tcp:..., /dev/tty...; once per --id")
    parser.add_argument("--medium", required=True, help="the channel emulator's address")
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--id", type=int, required=True, action="append",
                        help="agent index (sysid = id + 1); repeat it, each with its "
                             "--vehicle, to serve several agents in one process")
    parser.add_argument("--overrides", default="{}")
    parser.add_argument("--realtime", action="store_true")
    parser.add_argument("--time-scale", type=float, default=1.0)
    parser.add_argument("--autopilot", choices=sorted(ADAPTERS),
                        help="override the adapter chosen from HEARTBEAT")
    parser.add_argument("--record", help="recording part ({id}: the agent index; several "
                                         "agents share one, named by the first)")
    parser.add_argument("--recording-id", default="")
    parser.add_argument("--tlog", help="the vehicle link's telemetry log ({id}: the index)")
    parser.add_argument("--stats", help="write real-time figures (latency, missed) as JSON "
                                        "({id}: the agent index)")
    parser.add_argument("--dry-run", action="store_true",
                        help="preflight: connect, check the vehicle (reachable, one "
                             "autopilot on its system id, a position estimate) and the chaos "
                             "link (probes through the medium), print what would happen, and "
                             "stop without arming; exit 6 if a check failed")
    parser.add_argument("--preflight-timeout", type=float, default=30.0, metavar="S",
                        help="--dry-run: s for the vehicle checks before they fail")
    parser.add_argument("--telemetry-rate", type=float, default=TELEMETRY_RATE, metavar="HZ",
                        help="real time: LOCAL_POSITION_NED asked of the vehicle, "
                             "dead-reckoned to each period (default %(default)g; lockstep: "
                             "every period)")
    parser.add_argument("--setpoint-rate", type=float, default=SETPOINT_RATE, metavar="HZ",
                        help="real time: the least rate of the setpoints streamed to the "
                             "vehicle, each flown until the next (default %(default)g; "
                             "lockstep, formation and tracks: every period)")
    add_signing_arguments(parser)
    args = parser.parse_args(argv)
    key = signing_key(parser, args)
    for option in ("telemetry_rate", "setpoint_rate"):
        rate, flag = getattr(args, option), "--" + option.replace("_", "-")
        if not (math.isfinite(rate) and rate > 0):
            parser.error(f"{flag} {rate:g}: must be a positive number of Hz "
                         f"(fix: e.g. {flag} 20)")
    if len(args.id) != len(args.vehicle):
        parser.error(f"{len(args.id)} --id but {len(args.vehicle)} --vehicle "
                     "(fix: one --vehicle per --id, in the same order)")
    if len(set(args.id)) != len(args.id):
        parser.error(f"an --id given twice in {args.id} (each agent is its own vehicle)")
    several = len(args.id) > 1
    for option in ("record", "tlog", "stats"):
        template = getattr(args, option)
        if several and template is not None and "{id}" not in template:
            parser.error(f"--{option} {template}: one file for {len(args.id)} agents "
                         f"(fix: put {{id}} in the path, e.g. agent-{{id}}.{option})")
    name = f"agent {args.id[0]}" if not several else f"agents {','.join(map(str, args.id))}"
    logging.basicConfig(level=logging.INFO,
                        format=f"%(asctime)s {name} %(levelname)s %(message)s")
    scenario = load_scenario(args.scenario, json.loads(args.overrides))
    adapter = ADAPTERS[args.autopilot] if args.autopilot else None
    agents, files, transports = [], [], {}
    group: AgentGroup | None = None
    stalls = Stalls() if args.realtime else None  # the process's: its first agent's stats
    try:
        shared = None  # several agents: one recording part for all (GroupPart)
        if several and args.record:
            shared = GroupPart(_for_agent(args.record, args.id[0]), args.recording_id, args.id)
            files.append(shared)
        for index, vehicle in zip(args.id, args.vehicle, strict=True):
            tlog_path = _for_agent(args.tlog, index)
            tlog = open(tlog_path, "ab") if tlog_path else None  # noqa: SIM115  flushed in idle()
            if shared is not None:
                part = shared.member(index)  # (the shared part is closed once, in files)
            elif args.record:
                part = AgentPart(_for_agent(args.record, index), args.recording_id, index)
                files.append(part)
            else:
                part = None
            if tlog is not None:
                files.append(tlog)
            agents.append(Agent(scenario, index, lockstep=not args.realtime,
                                time_scale=args.time_scale, adapter=adapter, tlog=tlog,
                                part=part, dry_run=args.dry_run,
                                preflight_timeout=args.preflight_timeout, key=key,
                                clock=time.time, keep_samples=False,
                                telemetry_rate=args.telemetry_rate,
                                setpoint_rate=args.setpoint_rate))
            prefix = f"{index}:" if several else ""  # one agent: its own links, no group
            transports[f"{prefix}vehicle"] = open_transport(vehicle)
        transports[MEDIUM_LINK] = open_transport(args.medium)  # (a group's: shared)
        if isinstance(transports[MEDIUM_LINK], UdpTransport):
            transports[MEDIUM_LINK].bundle = BUNDLE
        # batch policy in both clocks: an agent woken by the plant's or the emulator's
        # datagrams waits for it to finish sending them (in real time, the r's of a
        # period leave together, and the agents' clocks start together on r_0)
        group = AgentGroup(agents, shared) if several else None
        serve_process(group or agents[0], transports, batch=True, stamps=args.realtime,
                      stalls=stalls)
    except TransportError as exc:
        log.error("link lost: %s", exc)
        return 4
    except SimulationError as exc:
        log.error("%s", exc)
        return 5
    finally:
        for agent in agents:  # stopped by a signal: [safety] on_exit still goes out
            for link, data, peer in agent.farewell():
                try:
                    transports[f"{agent.i}:{link}" if several and link == "vehicle"
                               else link].send(data, peer)
                except (OSError, KeyError):
                    pass  # the link is gone: the autopilot's own timeout holds the vehicle
        for f in files:
            f.close()
        for transport in transports.values():
            transport.close()
        for n, agent in enumerate(agents):
            stats = _for_agent(args.stats, agent.i)
            if stats:
                figures = agent.stats()
                if stalls is not None and n == 0:
                    figures["stalls"] = {"agents": args.id, **stalls.figures()}
                if group is not None and n == 0:  # the shared chaos link's: the process's
                    figures["shared_medium"] = {"agents": args.id, "drops": dict(group.drops)}
                Path(stats).write_text(json.dumps(figures), encoding="utf-8")
    for agent in agents:
        if agent.report is not None:  # --dry-run: what each would have done
            print(json.dumps(agent.report, indent=2))
    if args.dry_run and agents and all(agent.report is not None for agent in agents):
        return 0 if all(agent.report["ok"] for agent in agents) else 6
    return 0 if agents and all(agent.done() for agent in agents) else 3


if __name__ == "__main__":
    raise SystemExit(main())
