"""The channel emulator: every agent's H(x) in, each agent's aggregate r_i out.

Theory of operation
-------------------
The medium is what the radio does. Each exchange period every agent transmits
H(x_i) (and σ_i) in a CL_TX message; the medium knows where the vehicles are from their
own telemetry (GLOBAL_POSITION_INT, put into the site's local frame), computes the
gains with the simulator's channel code (path loss, line of sight, shadowing) and
sends agent i only r_i = Σ_j A_ij H(x_j) — never who sent what. Where the scenario
asks for it, it relays the broadcast σ_j and the bearings φ_ij (a bearing sensor).

**Lockstep** (default): the medium is the swarm's clock. Period k is computed when
every agent's CL_TX and every vehicle's position stamped t_k have arrived; lost
datagrams are asked for again (MAV_CMD_REQUEST_MESSAGE to a vehicle; an agent repeats
CL_TX until its CL_RX arrives), so a run is deterministic and as fast as the machine.
**Real time** (``--realtime``): period k is relayed as soon as every agent's sample
for it is in, or half a period after the first came; a missing sample is held (zero-order
hold, for at most ``exchange.HOLD_TIME``: an agent silent for longer contributes H = 0,
as a radio that is off), late or lost messages are not waited for. Positions stream at
``position_rate`` (``--position-rate``, 20 Hz by default, never faster than the exchange)
and each is dead-reckoned with its own velocity to the moment r is computed: a telemetry
radio carries 20 Hz of GLOBAL_POSITION_INT per vehicle where 100 Hz would fill it, and
a fix 0-50 ms old, so carried on, is nearer the truth (within ½ a_max Δt², 1.25 mm at
1 m/s² and 50 ms) than the latest one used as it is (off by v Δt, 2 cm at 2 m/s and
10 ms). A fix is carried on for two intervals at most: a vehicle silent for longer is
held where that leaves it (its failsafe brakes it). The formation kind's SITL vehicles
report a velocity that is not their position's rate (the paper's drift): their
positions come every period, as they are.

**Faults** are seeded per link and period, so a faulty lockstep run is repeatable: an
uplink loss holds that agent's last H, a downlink loss holds the agent's last r, a
latency of d periods uses the H of d periods ago; duplicates are counted and
discarded. Counts per link go to the recording (``channel/stats``) and the summary.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import dataclass, field, fields

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from chaoslink import exchange as ex
from chaoslink import kernel as K
from chaoslink.errors import SimulationError
from chaoslink.protocol import (
    BYE,
    CHAOS_LIMIT,
    PROBE,
    RX,
    TX,
    Endpoint,
    chaos_name,
    check_relay,
    finite_values,
    interval_settled,
    probe_echo,
    rebooted,
    rx_values,
    signing_for,
    time_us,
)
from chaoslink.runs import load_scenario
from chaoslink.simulate import prepare
from chaoslink.wire import from_global

log = logging.getLogger("sitl.medium")
MEDIUM_SYSID = 250
RETRY = 0.2  # s before a missing vehicle position is requested again
STALL_REPORT = 5.0  # s a lockstep period waits before the log says what for
STREAM_QUIET = 1.0  # s without a position from a subscribed vehicle: asked for them again
POSITION_RATE = ex.TELEMETRY_RATE  # Hz, real time's positions (the module docstring)
UNWANTED = tuple((m, -1.0) for m in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                     mavlink.MAVLINK_MSG_ID_ATTITUDE,
                                     mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE))
WINDOW = 64  # periods of samples, fixes and replies kept (for holds and resends)
LINGER = 1.0  # s the medium stays after the last period, answering repeated CL_TX,
# unless every agent has said CL_BYE (it has its last r: nobody is left to answer)


@dataclass(frozen=True)
class Faults:
    """Seeded impairments of the agent ↔ medium links."""

    loss: float = 0.0          # probability that a datagram is lost (each direction)
    latency: float = 0.0       # mean delay of an uplink datagram, simulation time units
    jitter: float = 0.0        # std of that delay
    duplicate: float = 0.0     # probability that a datagram arrives twice
    seed: int = 0

    def any(self) -> bool:
        return bool(self.loss or self.latency or self.jitter or self.duplicate)


@dataclass
class LinkStats:
    uplink_received: int = 0
    uplink_lost: int = 0
    uplink_delayed: int = 0
    uplink_duplicates: int = 0
    downlink_sent: int = 0
    downlink_lost: int = 0
    downlink_duplicated: int = 0
    bad_values: int = 0

    def as_dict(self) -> dict:
        return dict(vars(self))


STATS = tuple(f.name for f in fields(LinkStats))  # a row of the recording (ChannelPart)


def stats_row(stats: list[LinkStats]) -> list[tuple]:
    return [tuple(vars(s).values()) for s in stats]  # (vars: in the order of STATS)


@dataclass
class Medium:
    """The sans-I/O channel emulator (see the module docstring)."""

    scenario: object
    lockstep: bool = True
    time_scale: float = 1.0
    faults: Faults = field(default_factory=Faults)
    recorder: object | None = None
    key: bytes | None = None  # MAVLink 2 signing of every link (see chaoslink.protocol)
    clock: object | None = None  # wall clock for the signatures' timestamps
    position_rate: float = POSITION_RATE  # Hz, real time (lockstep: every period)

    def __post_init__(self) -> None:
        sc = self.scenario
        self.setup = prepare(sc)
        self.count = sc.n_agents
        self.k_ex = max(1, self.setup.exchange_every or 1)
        self.period = self.k_ex * sc.dt
        # s of vehicle time between the positions asked for (the module docstring)
        self.position_interval, self.reckons = ex.fix_interval(
            self.setup.kind, self.period, self.lockstep, self.position_rate, "position rate")
        self.ticks_total = self.setup.n_steps // self.k_ex
        self.rec_ticks = max(1, self.setup.record_every // self.k_ex)
        self.relaying = self.setup.kind == "formation" or sc.identification is not None
        if self.relaying:
            check_relay(self.count)
        self.tick = 0
        self.agents_endpoint = Endpoint(MEDIUM_SYSID, 1, lean=True,
                                        signing=signing_for(self.key, 0, self.clock))
        self.vehicle_endpoints = [Endpoint(MEDIUM_SYSID, 1,
                                           signing=signing_for(self.key, 1 + i, self.clock))
                                  for i in range(self.count)]
        self.vehicle_links = {f"vehicle-{i}": i for i in range(self.count)}  # link → vehicle
        self.position_links = frozenset(self.vehicle_links)
        self.agent_peer: dict[int, object] = {}
        self.byes: set[int] = set()  # agents that have their last r and are gone
        self.h: dict[tuple[int, int], tuple[float, float]] = {}
        self.positions: dict[tuple[int, int], np.ndarray] = {}
        self.latest_position: dict[int, np.ndarray] = {}
        # real time: each vehicle's latest velocity (east, north m/s) and when its fix came
        self.velocity_en = np.zeros((self.count, 2))
        self.fix_wall = np.zeros(self.count)
        # what each vehicle has acknowledged (_hello): 0 nothing, 1 the positions' stream,
        # 2 that too and the unwanted streams off
        self.subscribed = [0] * self.count
        self.fix_seen: list[tuple[int, float] | None] = [None] * self.count  # real time:
        # each vehicle's last time_boot_ms and when it came (a reboot, a stream gone quiet)
        self.vehicle_reboots = 0
        self.streams_lost = 0
        self.held_r = np.zeros(self.count)
        self.held_h = np.zeros(self.count)
        self.stats = [LinkStats() for _ in range(self.count)]
        self.strangers: list[set[int]] = [set() for _ in range(self.count)]  # other sysids
        self.probes = 0  # preflight probes echoed
        self.joined_at: int | None = None  # real time: the period a restarted medium joined
        self.next_hello = 0.0
        self.waiting_since: float | None = None
        self.stalled = (-1, 0.0, False)  # lockstep: period waiting, since, reported
        self.finished = False
        self.finished_at: float | None = None
        self.now = 0.0  # the service clock, as last passed in
        self.replies: dict[int, dict[int, tuple]] = {}  # agent → tick → CL_RX reply
        self.samples_in: dict[int, int] = {}   # tick → agents' samples received
        self.fixes_in: dict[int, int] = {}     # tick → vehicles' fixes received
        self.first_arrival: dict[int, float] = {}  # real time: tick → first sample's arrival
        self.late_samples = 0      # samples that came after their period was relayed
        self.ahead: dict[int, int] = {}  # real time: agent → its latest period beyond WINDOW
        self.skipped_periods = 0   # real time: periods never relayed, the emulator behind
        self.held_periods = 0      # periods relayed with some agent's sample held
        self._wait = 0.5 * self.period / self.time_scale  # s a period waits for stragglers
        self.hold = ex.hold_periods(self.period)  # then a silent agent's H is 0
        if self.setup.moving:
            K.warm(self.setup, chaos=False, plant=False, control=False)  # the gains, every period
        if self.recorder is not None:
            n = self.count
            self.recorder.warm(0.0, np.zeros((n, 2)), np.zeros((n, n)), stats_row(self.stats))

    # ------------------------------------------------------------------ service API

    def deadline(self) -> float:
        if self.finished:
            return (self.finished_at or 0.0) + LINGER
        if not self.lockstep and self.first_arrival:
            return min(self.next_hello, min(self.first_arrival.values()) + self._wait)
        return self.next_hello

    def passive(self) -> frozenset[str]:
        """Real time: the vehicles' positions need not wake the emulator (the latest is
        what a period uses, read on every wake-up: chaoslink.transport); the agents'
        samples do."""
        return frozenset() if self.lockstep else self.position_links

    def done(self) -> bool:
        """Finished, and past the linger in which lost last replies are still answered, or
        every agent has said CL_BYE (a lost one: the linger)."""
        return self.finished and (self.now > self.finished_at + LINGER
                                  or len(self.byes) == self.count)

    def on_datagram(self, link: str, data: bytes, peer, now: float):
        self.now = now
        out = []
        if link == "agents":
            for message in self.agents_endpoint.receive(data):
                out.extend(self._from_agent(message, peer, now))
        else:
            index = self.vehicle_links[link]
            for message in self.vehicle_endpoints[index].receive(data):
                self._from_vehicle(index, message)
        if not self.lockstep:
            out.extend(self._realtime(now))
        elif self.waiting_since is None or self.samples_in.get(self.tick, 0) == self.count:
            out.extend(self._lockstep(now))  # (else the period waits on samples still)
        return out

    def idle(self) -> None:
        """Everything due is sent: write out a batch of the recording now; in real time
        only between relays, with no period collecting its samples (the emulator is
        on every agent's path: Part.idle)."""
        if self.recorder is not None:
            self.recorder.idle(quiet=self.lockstep or not self.first_arrival)

    def on_timer(self, now: float):
        self.now = now
        out = []
        if now >= self.next_hello:
            self.next_hello = now + 1.0
            if not self.lockstep:
                self._quiet_streams(now)
            out.extend(self._hello())
        if self.lockstep:
            if self.waiting_since is not None and now - self.waiting_since > RETRY:
                self.waiting_since = now
                out.extend(self._request_missing())
                self._report_wait(now)
        else:
            out.extend(self._realtime(now))
        return out

    # ------------------------------------------------------------------ in

    def _from_agent(self, message, peer, now: float):
        name = chaos_name(message)
        if name == PROBE:  # a preflight: the path must carry it both ways
            self.probes += 1
            return [("agents", self.agents_endpoint.encode(probe_echo(message)), peer)]
        if name not in (TX, BYE):
            return []
        agent = int(message.array_id)
        if not 0 <= agent < self.count:
            self.agents_endpoint.drops["unknown_agent"] += 1
            return []
        if name == BYE:
            self.byes.add(agent)
            return []
        if not finite_values(message, 2):  # (σ may be 0, or < 0 unclamped: its sign is free)
            self.stats[agent].bad_values += 1
            return []
        tick = int(round(message.time_usec / (self.period * 1e6)))
        if not self.lockstep and self.tick == 0 and not self.first_arrival and tick > 0 \
                and not self.h:  # restarted in a running swarm: its period is the agents'
            self.tick = self.joined_at = tick
            log.info("joins the running swarm at t = %g", tick * self.period)
        if tick > self.tick + WINDOW:  # not a period of this run: kept, it would grow
            self.agents_endpoint.drops["out_of_window"] += 1  # without bound
            if not self.lockstep:
                self._catch_up(agent, tick)
            return []
        self.agent_peer[agent] = peer
        key = (agent, tick)
        if key in self.h or (self.lockstep and tick < self.tick) or tick < self.tick - WINDOW:
            self.stats[agent].uplink_duplicates += 1  # a repeat, or older than we keep
            if tick < self.tick and tick in self.sent_for(agent):
                # our reply was lost: sent again, encoded anew (a signed link drops a
                # repeated frame as a replay)
                return [("agents",
                         self.agents_endpoint.encode_chaos(*self.sent_for(agent)[tick]), peer)]
            return []
        self.stats[agent].uplink_received += 1
        if not self.lockstep:
            if tick < self.tick:
                self.late_samples += 1
            else:
                self.first_arrival.setdefault(tick, now)
        self.h[key] = (float(message.data[0]), float(message.data[1]))
        self.samples_in[tick] = self.samples_in.get(tick, 0) + 1
        return []

    def _catch_up(self, agent: int, tick: int) -> None:
        """Real time: more than WINDOW periods behind most agents (an overloaded machine,
        a paused process), the emulator would drop everything they send from now on and
        never relay again. When more than half of them are that far ahead it skips to the
        earliest period they are all at, counted (``skipped_periods``), and goes on from
        there; one agent alone (a stray or a forged stamp) cannot move its clock."""
        self.ahead[agent] = tick
        self.ahead = {i: k for i, k in self.ahead.items() if k > self.tick + WINDOW}
        if 2 * len(self.ahead) <= self.count:
            return
        target = min(self.ahead.values())
        log.warning("%d periods behind the agents: skipping to t = %g", target - self.tick,
                    target * self.period)
        self.skipped_periods += target - self.tick
        self.tick = target
        self.ahead.clear()
        self.first_arrival = {k: v for k, v in self.first_arrival.items() if k >= target}
        self.h = {key: v for key, v in self.h.items() if key[1] >= target - WINDOW}
        self.samples_in = {k: v for k, v in self.samples_in.items() if k >= target - WINDOW}
        if self.tick > self.ticks_total:
            self.finished, self.finished_at = True, self.now

    def sent_for(self, agent: int) -> dict:
        """The CL_RX replies sent to ``agent`` for recent periods, as ``encode_chaos``'s
        arguments (for resending)."""
        return self.replies.setdefault(agent, {})

    def _from_vehicle(self, index: int, message) -> None:
        kind = message.get_type()
        if message.get_srcSystem() != index + 1:  # another vehicle on a shared link
            endpoint = self.vehicle_endpoints[index]
            if kind == "HEARTBEAT" and message.get_srcComponent() == 1 and \
                    message.get_srcSystem() not in self.strangers[index]:
                self.strangers[index].add(message.get_srcSystem())
                log.warning("vehicle link %d: an autopilot with system id %d (expected %d; "
                            "every vehicle needs its own, 1..N): ignored", index,
                            message.get_srcSystem(), index + 1)
            endpoint.drops["other_sysid"] += 1
            return
        if kind == "COMMAND_ACK":
            if interval_settled(message) and message.target_system in (0, MEDIUM_SYSID):
                self.subscribed[index] = min(2, self.subscribed[index] + 1)
                if self.subscribed[index] == 1:
                    self.next_hello = self.now  # the next request goes now, not in a second
            return
        if kind != "GLOBAL_POSITION_INT":
            return
        fix = (message.lat, message.lon, message.alt)
        if not (-900_000_000 <= message.lat <= 900_000_000
                and -1_800_000_000 <= message.lon <= 1_800_000_000):
            self.vehicle_endpoints[index].drops["bad_position"] += 1
            return
        tick = round(message.time_boot_ms / (self.period * 1e3))
        self.latest_position[index] = fix
        if not self.lockstep:
            self.velocity_en[index] = (message.vy / 100.0, message.vx / 100.0)  # cm/s NED
            self.fix_wall[index] = self.now  # (the kernel's arrival stamp: serve's)
            seen = self.fix_seen[index]
            if seen is not None and rebooted(seen[0], message.time_boot_ms):
                self.vehicle_reboots += 1
                log.warning("vehicle %d rebooted (time_boot_ms %d, then %d): asking for its "
                            "positions again", index + 1, seen[0], message.time_boot_ms)
                self._subscribe_again(index)
            self.fix_seen[index] = (message.time_boot_ms, self.now)
        if not self.lockstep or tick < self.tick:
            return  # real time uses the latest fix; lockstep: a repeat of a relayed period
        if (index, tick) not in self.positions:
            self.fixes_in[tick] = self.fixes_in.get(tick, 0) + 1
        self.positions[(index, tick)] = fix

    # ------------------------------------------------------------------ the clock

    def _lockstep(self, now: float):
        out = []
        while not self.finished:
            ready = (self.samples_in.get(self.tick, 0) == self.count
                     and self.fixes_in.get(self.tick, 0) == self.count
                     and len(self.agent_peer) == self.count)
            if not ready:
                if self.waiting_since is None:
                    self.waiting_since = now
                break
            self.waiting_since = None
            fixes = [self.positions[(i, self.tick)] for i in range(self.count)]
            h = np.array([self.h[(i, self.tick)][0] for i in range(self.count)])
            sigma = np.array([self.h[(i, self.tick)][1] for i in range(self.count)])
            out.extend(self._exchange(self.tick, fixes, h, sigma))
            for i in range(self.count):
                self.h.pop((i, self.tick - WINDOW), None)
                self.positions.pop((i, self.tick - 1), None)
            self.samples_in.pop(self.tick - WINDOW, None)
            self.fixes_in.pop(self.tick - 1, None)
            self.tick += 1
            if self.tick > self.ticks_total:
                self.finished, self.finished_at = True, self.now
        return out

    def _realtime(self, now: float):
        """A period is relayed as soon as every agent's sample for it is in, or half a
        period after the first one came (the missing ones held: zero-order hold).

        The agents run on one clock (the plant's), send their sample for period k a
        full period before they need r for it, and so get it back in time unless the
        path is slower than that: no clock of its own here, no waiting on a slow one.
        """
        out = []
        while not self.finished and self.first_arrival:
            k = min(self.first_arrival)
            complete = self.samples_in.get(k, 0) == self.count  # (each agent counted once)
            if not complete and (k == 0 or now < self.first_arrival[k] + self._wait):
                break  # period 0 waits for every agent: the start of the run
            del self.first_arrival[k]
            if k < self.tick:
                continue
            if not complete:
                self.held_periods += 1
            h, sigma = np.empty(self.count), np.empty(self.count)
            samples, stale = self.h, k - WINDOW
            for i in range(self.count):
                sample = samples.get((i, k))
                if sample is None:  # hold its latest sample (ex.HOLD_TIME), then H = 0
                    sample = self._latest_before(i, k)
                h[i], sigma[i] = sample
                samples.pop((i, stale), None)  # (no longer held for anyone: k is relayed)
            if len(self.latest_position) < self.count:
                continue  # no fix from some vehicle yet: nothing to compute r from
            fixes = [self.latest_position[i] for i in range(self.count)]
            out.extend(self._exchange(k, fixes, h, sigma, now if self.reckons else None))
            for old in [t for t in self.samples_in if t <= k - WINDOW]:
                del self.samples_in[old]  # (a soak found it growing: one entry a period)
            self.tick = k + 1
            if self.tick > self.ticks_total:
                self.finished, self.finished_at = True, self.now
        return out

    def _latest_before(self, agent: int, k: int) -> tuple[float, float]:
        """Real time: agent's latest sample before period k, at most ``hold`` periods old;
        else H = 0 (a radio that is off). Looked up back from k - 1, where it usually is,
        not by a scan of every sample kept (20 agents × 64 periods, per agent missing)."""
        for t in range(k - 1, k - self.hold - 1, -1):
            sample = self.h.get((agent, t))
            if sample is not None:
                return sample
        return (0.0, 1.0)

    def _reckoned(self, now: float) -> np.ndarray:
        """Real time: how far (east, north m) each vehicle has gone since its fix came,
        by its velocity then, at most ex.RECKON_INTERVALS position intervals (the module
        docstring); the vehicle's clock runs time_scale times the wall's."""
        ages = np.clip((now - self.fix_wall) * self.time_scale, 0.0,
                       ex.RECKON_INTERVALS * self.position_interval)
        return self.velocity_en * ages[:, None]

    def _local(self, fixes: list[tuple[int, int, int]],
               reckon_to: float | None = None) -> np.ndarray:
        """GLOBAL_POSITION_INT (lat, lon, alt) of every vehicle into the site frame, at once,
        each carried on to wall time ``reckon_to`` if given (:meth:`_reckoned`)."""
        lat, lon, alt = (np.array(column, dtype=np.int64) for column in zip(*fixes))
        site = ex.site_of(self.scenario)
        p = from_global(lat, lon, alt, site)
        return p if reckon_to is None else p + site.from_en(self._reckoned(reckon_to))

    def _exchange(self, tick: int, fixes: list, h: np.ndarray, sigma: np.ndarray,
                  reckon_to: float | None = None):
        """One period: r for every agent (with faults), sent; the period recorded.

        The fixes become positions only where something uses them (moving gains, the
        relay, a recorded period): a static swarm's gains are fixed. Real time carries
        each on to ``reckon_to`` (:meth:`_local`)."""
        sc = self.scenario
        t = tick * self.period
        recording = self.recorder is not None and tick % self.rec_ticks == 0
        p = self._local(fixes, reckon_to) if self.setup.moving or self.relaying or recording \
            else None
        beta = (self.setup.noise[(tick * self.k_ex) // self.setup.noise_every]
                if self.setup.noise is not None else None)
        faulty = self.faults.any()
        h_used = self._uplink(tick, h) if faulty else h
        if self.setup.moving:
            r, a = ex.medium_signal(p, h_used, sc, beta)
        else:
            base = self.setup.base_gains
            a = base if beta is None else base * np.maximum(1.0 + beta, 0.0)
            r = ex.f32(a @ h_used)
        bad = np.flatnonzero(~np.isfinite(r) | (np.abs(r) > CHAOS_LIMIT))
        if bad.size:  # as chaoslink simulate stops: by name, not as drops at every agent
            i = int(bad[0])
            raise SimulationError(f"the channel gave agent {i} r = {r[i]:g} at t = {t:g}, "
                                  f"beyond {CHAOS_LIMIT:g} (vehicles almost on top of each "
                                  "other for the path loss d^-tau? diverging oscillators?)",
                                  t=t, agent=i)
        relay = ex.medium_relay(p, sigma) if self.relaying else None
        out, t_us = [], time_us(t)
        for i in range(self.count):
            value = r[i]
            if faulty and self._draw(tick, i, -1) < self.faults.loss:
                self.stats[i].downlink_lost += 1
                value = self.held_r[i]
            self.held_r[i] = value
            reply = (RX, i, t_us, rx_values(value, None if relay is None else relay.sigma,
                                            None if relay is None else relay.bearings[i]))
            data = self.agents_endpoint.encode_chaos(*reply)
            sent = self.sent_for(i)
            sent[tick] = reply
            sent.pop(tick - WINDOW, None)
            self.stats[i].downlink_sent += 1
            out.append(("agents", data, self.agent_peer.get(i)))
            if faulty and self._draw(tick, i, -2) < self.faults.duplicate:
                self.stats[i].downlink_duplicated += 1
                out.append(("agents", data, self.agent_peer.get(i)))
        if recording:
            self.recorder.add(t, p, a.copy(), stats_row(self.stats))
        return out

    def _uplink(self, tick: int, h: np.ndarray) -> np.ndarray:
        """H as the medium got it this period: held on loss, older on latency."""
        used = np.empty(self.count)
        for j in range(self.count):
            delay = 0
            if self.faults.latency or self.faults.jitter:
                rng = np.random.default_rng([self.faults.seed, j, tick, 7])
                seconds = max(0.0, rng.normal(self.faults.latency, self.faults.jitter))
                delay = int(math.floor(seconds / self.period))
            if delay:
                self.stats[j].uplink_delayed += 1
            past = self.h.get((j, tick - delay))
            if self._draw(tick, j, -3) < self.faults.loss or past is None:
                self.stats[j].uplink_lost += 1
                used[j] = self.held_h[j]
            else:
                used[j] = past[0]
            self.held_h[j] = used[j]
        return used

    def _draw(self, tick: int, link: int, salt: int) -> float:
        return float(np.random.default_rng([self.faults.seed, link + 1000, tick, -salt]).random())

    # ------------------------------------------------------------------ vehicle links

    def _hello(self):
        """Be a ground station to each vehicle: heartbeat, and ask for positions every
        position interval (lockstep: every period), then for nothing else, each until the
        vehicle acknowledges it.

        Not until a position comes: one may come without the request (a default stream,
        or the answer to a request for a missing one) when the request was lost, or sent
        before the vehicle was listening; the stream would then never be set."""
        out = []
        for i, endpoint in enumerate(self.vehicle_endpoints):
            beat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS,
                                                     mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
            out.append((f"vehicle-{i}", endpoint.encode(beat), None))
            asks = (((mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                      self.position_interval * 1e6),),
                    UNWANTED, ())[self.subscribed[i]]
            for msg_id, interval in asks:
                ask = mavlink.MAVLink_command_long_message(
                    i + 1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval,
                    0, 0, 0, 0, 0)
                out.append((f"vehicle-{i}", endpoint.encode(ask), None))
        return out

    def _subscribe_again(self, index: int) -> None:
        """Ask vehicle ``index`` for its positions again, now (_hello), until it
        acknowledges: it has forgotten the stream (a reboot), or it went quiet."""
        self.subscribed[index] = 0
        self.next_hello = self.now

    def _quiet_streams(self, now: float) -> None:
        """Real time: a vehicle whose positions stopped for STREAM_QUIET s while it was
        subscribed is asked again. A rebooted ArduPilot streams nothing unasked, so its
        clock going back (_from_vehicle) is never seen; a vehicle that is gone is asked
        once a second, as at start-up, at no cost to anyone."""
        for index, seen in enumerate(self.fix_seen):
            if seen is not None and self.subscribed[index] == 2 and \
                    now - seen[1] > STREAM_QUIET:
                self.streams_lost += 1
                log.warning("vehicle %d: no position for %.1f s: asking for them again",
                            index + 1, now - seen[1])
                self._subscribe_again(index)

    def _report_wait(self, now: float) -> None:
        """Lockstep: a period that waits long says what for, once (the launcher's stall
        timeout names only the period)."""
        tick, since, reported = self.stalled
        if tick != self.tick:
            self.stalled = (self.tick, now, False)
        elif not reported and now - since > STALL_REPORT:
            self.stalled = (tick, since, True)
            agents = [i for i in range(self.count) if (i, tick) not in self.h]
            fixes = [i for i in range(self.count) if (i, tick) not in self.positions]
            log.warning("period %d has waited %.0f s: samples missing from agents %s, "
                        "positions from vehicles %s", tick, now - since, agents or "none",
                        fixes or "none")

    def _request_missing(self):
        out = []
        for i in range(self.count):
            if (i, self.tick) not in self.positions:  # the one of t_k: the plant may be past it
                ask = mavlink.MAVLink_command_long_message(
                    i + 1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                    round(self.tick * self.period * 1e3), 1, 0, 0, 0, 0)
                out.append((f"vehicle-{i}", self.vehicle_endpoints[i].encode(ask), None))
        return out

    def summary(self) -> dict:
        drops = dict(self.agents_endpoint.drops)
        for endpoint in self.vehicle_endpoints:
            for reason, count in endpoint.drops.items():
                drops[reason] = drops.get(reason, 0) + count
        out = {"links": [s.as_dict() for s in self.stats], "drops": drops,
               "ticks": self.tick, "faults": vars(self.faults), "probes": self.probes}
        if not self.lockstep:
            out["late_samples"], out["held_periods"] = self.late_samples, self.held_periods
            out["skipped_periods"] = self.skipped_periods
            out["vehicle_reboots"], out["streams_lost"] = self.vehicle_reboots, \
                self.streams_lost
        return out


# --------------------------------------------------------------------------- the process


def main(argv: list[str] | None = None) -> int:
    from chaoslink.recording import ChannelPart
    from chaoslink.transport import (
        BUNDLE,
        Stalls,
        UdpTransport,
        add_signing_arguments,
        open_transport,
        parse,
        serve_process,
        signing_key,
    )
    from sitl.plant import _indices, port_of

    parser = argparse.ArgumentParser(prog="chaoslink medium",
                                     description="chaoslink channel emulator")
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--overrides", default="{}")
    parser.add_argument("--listen", default="udpin:127.0.0.1:14610",
                        help="where agents send CL_TX")
    parser.add_argument("--vehicle", action="append", default=[],
                        help="connection string of vehicle i (repeat); default: the SITL "
                             "plant's ports")
    parser.add_argument("--base-port", type=int, default=14560)
    parser.add_argument("--realtime", action="store_true")
    parser.add_argument("--time-scale", type=float, default=1.0)
    parser.add_argument("--loss", type=float, default=0.0)
    parser.add_argument("--latency", type=float, default=0.0)
    parser.add_argument("--jitter", type=float, default=0.0)
    parser.add_argument("--duplicate", type=float, default=0.0)
    parser.add_argument("--position-rate", type=float, default=POSITION_RATE, metavar="HZ",
                        help="real time: positions asked of each vehicle, dead-reckoned "
                             "between them (default %(default)g; lockstep: every period)")
    parser.add_argument("--record")
    parser.add_argument("--external", type=_indices, default=[], metavar="I,J,K-L",
                        help="vehicles no plant of the run records (real ones): their "
                             "positions, from their telemetry, go to --record")
    parser.add_argument("--recording-id", default="")
    parser.add_argument("--stats", help="write link statistics here (JSON) at the end")
    parser.add_argument("--progress", action="store_true",
                        help="print 'progress PERIOD TOTAL' lines on stdout (for the launcher)")
    add_signing_arguments(parser)
    args = parser.parse_args(argv)
    key = signing_key(parser, args)
    if not (math.isfinite(args.position_rate) and args.position_rate > 0):
        parser.error(f"--position-rate {args.position_rate:g}: must be a positive number of "
                     "Hz (fix: e.g. --position-rate 20)")
    logging.basicConfig(level=logging.INFO,
                        format="%(asctime)s medium %(levelname)s %(message)s")
    scenario = load_scenario(args.scenario, json.loads(args.overrides))
    faults = Faults(args.loss, args.latency, args.jitter, args.duplicate, scenario.seed)
    recorder = ChannelPart(args.record, args.recording_id, stats=STATS,
                           external=args.external) if args.record else None
    medium = Medium(scenario, lockstep=not args.realtime, time_scale=args.time_scale,
                    faults=faults, recorder=recorder, key=key, clock=time.time,
                    position_rate=args.position_rate)
    vehicles = args.vehicle or [f"udpout:127.0.0.1:{port_of(args.base_port, i)}"
                                for i in range(scenario.n_agents)]
    # the r's for the agents behind one socket (a process of several) go in one datagram
    transports = {"agents": UdpTransport(parse(args.listen), bundle=BUNDLE)}
    if len(vehicles) != scenario.n_agents:
        parser.error(f"{len(vehicles)} --vehicle for the scenario's {scenario.n_agents} "
                     "vehicles (fix: one --vehicle per vehicle, in index order)")
    transports.update({f"vehicle-{i}": open_transport(v) for i, v in enumerate(vehicles)})
    started = time.monotonic()
    shown = [-1, 0.0]
    stalls = Stalls() if args.realtime else None

    def progress() -> None:
        now = time.monotonic()
        if medium.tick != shown[0] and now - shown[1] > 0.2:
            shown[:] = [medium.tick, now]
            print(f"progress {medium.tick} {medium.ticks_total + 1}", flush=True)

    try:
        serve_process(medium, transports, on_wake=progress if args.progress else None,
                      stamps=args.realtime, stalls=stalls)
    except SimulationError as exc:
        log.error("%s", exc)
        return 5
    finally:
        if recorder is not None:
            recorder.close()
        if args.stats:
            with open(args.stats, "w", encoding="utf-8") as handle:
                json.dump({**medium.summary(), "wall_time": time.monotonic() - started,
                           **({"stalls": stalls.figures()} if stalls else {})}, handle, indent=2)
    return 0 if medium.finished else 3


if __name__ == "__main__":
    raise SystemExit(main())
