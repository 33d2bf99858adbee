"""Benchmark of the SITL swarm, side by side with its baseline in one run.

    python tools/bench_swarm.py [--sizes 5 20] [--repeats 3] [--rounds 10] [--slice 1]
                                [--check] [--whole-runs [--periods 2000]]
                                [--realtime 20@100 5@100 20@20] [--realtime-duration 30]
                                [--skip-realtime] [--skip-floor]

1. Lockstep periods per second of ``chaoslink swarm`` (plant, channel emulator and one
   agent per vehicle, each its own process, real UDP on loopback) for a static ring of
   N vehicles, measured from the emulator's progress after the start-up handshake.
2. The limit on this machine: the same processes and the same message pattern per
   period — LOCAL_POSITION_NED plant → agent, GLOBAL_POSITION_INT plant → emulator,
   DEBUG_FLOAT_ARRAY agent → emulator → agent, SET_POSITION_TARGET_LOCAL_NED agent →
   plant, each encoded and decoded as the swarm does (the chaos frames by
   protocol.chaos_frame and protocol.decode_lean, the others pymavlink's messages by
   protocol.decode and protocol.Lean) — with blocking sockets and no
   dynamics, no estimator, no recording, no logs. Its agents keep the swarm's
   dependencies: the setpoint of period k waits for the position of t_k, the sample for
   t_(k+1) for r_k, and the setpoint runs at most one period ahead (the swarm's lockstep
   does that; a limit that did not would be no limit).
3. Real time: N vehicles at an exchange rate (100 Hz: exchange period = dt = 0.01, time
   scale 1): agent → emulator → agent latency p50/p90/p99 over every period of every
   agent, and the periods whose r was not in by its deadline (half a period of grace);
   held: periods relayed with a sample held; skipped: periods the emulator, left
   behind, never relayed.
4. The floor of each real-time run, right before it: the same processes and the same
   message pattern on the clock (:func:`realtime_floor`: each agent's sample at t_k,
   the emulator's relay when all are in or half a period after the first, telemetry,
   positions and setpoints at 20 Hz spread as the plant spreads them, kernel stamps for
   the latency as the swarm's loop takes them) and no dynamics: what the layout costs
   on this machine before our services do anything (``--skip-floor``: none).

1 and 2 run in turns (:func:`paired_rates`): both at once, each stopped (SIGSTOP) while
the other runs, ``--rounds`` rounds of a ``--slice`` s slice each, in each of
``--repeats`` runs; the figures are medians over all the rounds, the ratio the median of
the rounds' own ratios, with its quartiles. This machine's speed swings twofold within seconds, and whole runs one after
the other (``--whole-runs``: ``--repeats`` runs of ``--periods`` each, medians) catch
different spells: ratios of 32 to 65 % within minutes for the same code. ``--check``
also measures the limit against itself the same way (it should come out near 100 %).
For both it also prints the CPU time per period of each part (user + system, every
thread of its process; in turns: over the slices, from period 50 on): the machine's two
cores are what both are bound by, so the ratio of the rates is close to the inverse
ratio of these.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import selectors
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from chaoslink.protocol import (
    GlobalPositionInt,
    LocalPositionNed,
    SetPositionTargetLocalNed,
    chaos_frame,
    decode_lean,
    split_frames,
)
from chaoslink.transport import BUNDLE, bundled

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tests")]

from procs import children, part_name

HOST = "127.0.0.1"
PROGRESS = 0.1  # s between the limit plant's progress lines (paired_rates)
TICKS = os.sysconf("SC_CLK_TCK")
# ports below Linux's ephemeral range (32768-60999): a socket bound to port 0 by one of the
# processes starting up could otherwise take a vehicle's port before the plant binds it


def ring_scenario(count: int, directory: Path) -> Path:
    """A static ring of ``count`` nodes, spaced like static-five's pentagon."""
    radius = 8.0 * count / 5.0
    positions = [[round(50 + radius * math.cos(2 * math.pi * i / count), 3),
                  round(50 + radius * math.sin(2 * math.pi * i / count), 3)]
                 for i in range(count)]
    path = directory / f"ring-{count}.toml"
    path.write_text(f"""version = 1
name = "ring-{count}"
description = "benchmark: {count} fixed nodes on a ring"
duration = 200.0
dt = 0.01
seed = 1
coupling = "continuous"
record_interval = 0.1
workspace = [0, 0, 100, 100]

[oscillator]
kind = "rossler"

[estimator]
gamma = 1.0
nu = 0.5

[channel]
tau = 2.0

[agents]
positions = {json.dumps(positions)}
x0 = "attractor"
m0 = 32.0
n0 = 1.0
""", encoding="utf-8")
    return path


# --------------------------------------------------------------------------- 1. the swarm


def sampled(periods: int, exchange: float = 0.05) -> dict:
    """The overrides every swarm measurement runs a scenario with: sampled coupling,
    ``periods`` exchange periods of ``exchange``."""
    return {"duration": periods * exchange, "coupling": "sampled", "exchange_period": exchange}


def swarm_rate(scenario: Path, periods: int, base_port: int, out: Path,
               realtime: bool = False, duration: float | None = None,
               exchange: float = 0.05, per_process: int = 1) -> dict:
    from sitl import swarm as sw

    overrides = sampled(periods, exchange)
    if duration is not None:
        overrides["duration"] = duration
    marks: list[tuple[float, int]] = []
    cpu: list[tuple[int, dict[str, float]]] = []  # (period, CPU s of each part) from 50 on

    def progress(tick: int, total: int) -> None:
        marks.append((time.perf_counter(), tick))
        if tick >= 50:
            snapshot = (tick, parts_cpu(os.getpid()))
            if not cpu:
                cpu.append(snapshot)
            elif snapshot[1].keys() >= cpu[0][1].keys():  # every part still there
                cpu[1:] = [snapshot]

    options = sw.Options(realtime=realtime, time_scale=1.0, base_port=base_port,
                         agents_per_process=per_process)
    result = sw.run(str(scenario), overrides, out, options, progress=progress)
    steady = [(t, k) for t, k in marks if k >= 50]
    if len(steady) < 2 or steady[-1][1] == steady[0][1]:
        raise RuntimeError(f"too short a run to time: {len(steady)} progress reports from "
                           "period 50 on (one every 0.2 s): more periods")
    (t0, k0), (t1, k1) = steady[0], steady[-1]
    return {"periods_per_s": (k1 - k0) / (t1 - t0), "summary": result.summary,
            "cpu_per_period": cpu_per_period(cpu[0], cpu[-1]) if len(cpu) > 1 else None}


def parts_cpu(parent: int) -> dict[str, float]:
    """CPU seconds (user + system, all threads) so far of each swarm part the process
    ``parent`` started, by :func:`procs.part_name`: ``plant``, ``medium``, ``agent 0``,
    ``agent 0-9`` (a process of several agents) …"""
    out = {}
    for pid in children(parent):
        name = part_name(pid)
        seconds = _cpu_seconds(pid)
        if name is not None and seconds is not None:
            out[name] = seconds
    return out


def _cpu_seconds(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) of process ``pid`` so far; None if gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(stat[11]) + int(stat[12])) / TICKS


def cpu_per_period(first: tuple[int, dict], last: tuple[int, dict]) -> dict[str, float]:
    """µs of CPU per period between two snapshots: plant, medium, agents (all of them)."""
    (k0, a), (k1, b) = first, last
    spent = {name: b[name] - a[name] for name in a if name in b}
    agents = sum(v for name, v in spent.items() if name.startswith("agent"))
    return {"plant": 1e6 * spent.get("plant", 0.0) / (k1 - k0),
            "medium": 1e6 * spent.get("medium", 0.0) / (k1 - k0),
            "agents": 1e6 * agents / (k1 - k0)}


# --------------------------------------------------------------------------- 2. the limit


def _start_limit(count: int, periods: int, base_port: int,
                 per_process: int = 1) -> list[subprocess.Popen]:
    """The limit's processes, running: plant, medium, then its agent processes."""
    medium_port = base_port + 10 * count
    common = [str(count), str(periods), str(base_port), str(medium_port)]
    me = [sys.executable, __file__, "--role"]
    plant = subprocess.Popen(me + ["plant", *common], stdout=subprocess.PIPE, text=True)
    assert plant.stdout.readline().strip() == "ready"  # bound before anyone says hello
    medium = subprocess.Popen(me + ["medium", *common], stdout=subprocess.PIPE, text=True)
    assert medium.stdout.readline().strip() == "ready"
    agents = [subprocess.Popen(me + [f"agent{i}" if per_process == 1 else
                                     f"agent{i}+{min(per_process, count - i)}", *common],
                               stdout=subprocess.PIPE, text=True)
              for i in range(0, count, per_process)]
    return [plant, medium, *agents]


def limit_rate(count: int, periods: int, base_port: int, per_process: int = 1) -> dict:
    """Periods per second of the bare message pattern, in N + 2 processes (agents
    ``per_process`` to a process: fewer), and the CPU each role spends per period (as
    :func:`cpu_per_period`)."""
    processes = _start_limit(count, periods, base_port, per_process)
    plant = processes[0]
    try:
        outs = [p.communicate(timeout=300 if p is plant else 60)[0] for p in processes]
    finally:
        for p in processes:
            if p.poll() is None:
                p.kill()
    cpu = [float(out.split("cpu")[-1]) for out in outs]  # each: "cpu SECONDS", last
    rate = next(line for line in outs[0].splitlines() if not line.startswith("at "))
    per = 1e6 / (periods - 50)
    return {"periods_per_s": float(rate),
            "cpu_per_period": {"plant": per * cpu[0], "medium": per * cpu[1],
                               "agents": per * sum(cpu[2:])}}


# the swarm's layouts: CL_TX carries H, σ and a flag; CL_RX r (no relay in a ring)
TX_VALUES, RX_VALUES = (0.5, 32.0, 1.0), (0.25,)


def _chaos(mav, name: bytes, agent: int, time_usec: int, values) -> bytes:
    """A chaos frame from ``mav``'s ids, as the swarm's endpoints encode it
    (protocol.Endpoint.encode_chaos)."""
    return chaos_frame(mav.seq, mav.srcSystem, mav.srcComponent, name, agent, time_usec,
                       values)


def _endpoint(sysid: int, compid: int = 1) -> mavlink.MAVLink:
    """pymavlink's codec state for one sender's ids (the roles pack with it)."""
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _decode(mav: mavlink.MAVLink, data: bytes) -> list:
    """The whole frames of a datagram, decoded as the swarm decodes them: the chaos
    frames by protocol.decode_lean, the others pymavlink's messages by protocol.decode;
    what is sent goes framed by protocol.chaos_frame and Lean, and bundled as the swarm
    bundles it (chaoslink.transport.bundled: a process of several agents)."""
    return [decode_lean(frame, mav) for frame in split_frames(data)[0]]


def _role(role: str, count: int, periods: int, base_port: int, medium_port: int) -> None:
    if role == "plant":
        socks = [_bound(base_port + 10 * i) for i in range(count)]
        mavs = [_endpoint(i + 1) for i in range(count)]
        agents, mediums = [None] * count, [None] * count
        sel = selectors.DefaultSelector()
        for i, s in enumerate(socks):
            sel.register(s, selectors.EVENT_READ, i)
        print("ready", flush=True)
        while None in agents or None in mediums:  # hellos: who is who
            for key, _ in sel.select():
                data, addr = key.fileobj.recvfrom(2048)
                for m in _decode(mavs[key.data], data):
                    (agents if m.get_srcComponent() == 191 else mediums)[key.data] = addr
        started, said = None, 0.0
        for k in range(periods + 1):
            if (now := time.monotonic()) - said >= PROGRESS:  # (paired_rates follows it)
                print("at", k, flush=True)
                said = now
            if k == 50:
                started, cpu = time.perf_counter(), time.process_time()
            for i in range(count):
                socks[i].sendto(LocalPositionNed(
                    k * 50, 1.0, 2.0, -10.0, 0.0, 0.0, 0.0).pack(mavs[i]), agents[i])
                socks[i].sendto(GlobalPositionInt(
                    k * 50, 350842000, -1066504000, 1510000, 10000, 0, 0, 0, 65535
                ).pack(mavs[i]), mediums[i])
            if k == periods:
                break
            got = 0
            while got < count:
                for key, _ in sel.select():
                    data, _ = key.fileobj.recvfrom(2048)
                    got += sum(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
                               for m in _decode(mavs[key.data], data))
        print((periods - 50) / (time.perf_counter() - started), flush=True)
        print("cpu", time.process_time() - cpu, flush=True)
    elif role == "medium":
        agents_sock = _bound(medium_port)
        vehicle_socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(count)]
        mav = _endpoint(250)
        sel = selectors.DefaultSelector()
        sel.register(agents_sock, selectors.EVENT_READ, -1)
        for i, s in enumerate(vehicle_socks):
            s.bind((HOST, 0))
            s.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav),
                     (HOST, base_port + 10 * i))
            sel.register(s, selectors.EVENT_READ, i)
        print("ready", flush=True)
        addr: dict[int, tuple] = {}
        tx, fixes = {}, {}
        for k in range(periods + 1):
            if k == 50:
                cpu = time.process_time()
            while sum(1 for i in range(count) if (i, k) in tx) < count or \
                    sum(1 for i in range(count) if (i, k) in fixes) < count:
                for key, _ in sel.select():
                    data, peer = key.fileobj.recvfrom(2048)
                    for m in _decode(mav, data):
                        if key.data < 0:
                            addr[m.array_id] = peer
                            tx[(m.array_id, round(m.time_usec / 50_000))] = m.data[0]
                        else:
                            fixes[(key.data, round(m.time_boot_ms / 50))] = m.lat
            for i in range(count):  # used: forgotten (a paired run is long)
                del tx[(i, k)], fixes[(i, k)]
            replies = [("agents", _chaos(mav, b"CL_RX", i, k * 50_000, RX_VALUES),
                        addr[i]) for i in range(count)]
            for _, data, peer in bundled(replies, {"agents": BUNDLE}):
                agents_sock.sendto(data, peer)
        print("cpu", time.process_time() - cpu, flush=True)
    elif "+" not in role:  # agentI: one agent, one process (the benchmark's limit)
        i = int(role[5:])
        mav = _endpoint(i + 1)
        mav.srcComponent = 191
        vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        medium = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        vehicle.bind((HOST, 0))
        medium.bind((HOST, 0))
        vehicle_addr, medium_addr = (HOST, base_port + 10 * i), (HOST, medium_port)
        vehicle.sendto(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(mav),
                       vehicle_addr)
        medium.sendto(_chaos(mav, b"CL_TX", i, 0, TX_VALUES), medium_addr)
        sel = selectors.DefaultSelector()
        sel.register(vehicle, selectors.EVENT_READ)
        sel.register(medium, selectors.EVENT_READ)
        telemetry, signal = set(), set()
        motion, chaos = 0, 0  # as the agent: the setpoint of period k needs the position
        cpu = None
        while chaos < periods:  # of t_k, the sample for t_(k+1) needs r_k; motion leads by 1
            if cpu is None and chaos >= 50:
                cpu = time.process_time()
            for key, _ in sel.select():
                data, _ = key.fileobj.recvfrom(2048)
                for m in _decode(mav, data):
                    if m.get_type() == "LOCAL_POSITION_NED":
                        telemetry.add(round(m.time_boot_ms / 50))
                    elif m.get_type() == "DEBUG_FLOAT_ARRAY":
                        signal.add(round(m.time_usec / 50_000))
            while motion < periods and motion in telemetry and motion <= chaos + 1:
                vehicle.sendto(SetPositionTargetLocalNed(
                    (motion + 1) * 50, i + 1, 1, 1, 0b110000111111, 0, 0, 0, 0, 0, 0, 0.1, 0.2,
                    0, 0, 0).pack(mav), vehicle_addr)
                telemetry.discard(motion)  # used: forgotten (a paired run is long)
                motion += 1
            while chaos < periods and chaos in signal:
                medium.sendto(_chaos(mav, b"CL_TX", i, (chaos + 1) * 50_000, TX_VALUES),
                              medium_addr)
                signal.discard(chaos)
                chaos += 1
        print("cpu", time.process_time() - cpu, flush=True)
    else:  # agentI+K: agents I .. I+K-1, each its own identity and vehicle socket, one
        # loop and one socket to the medium, as chaoslink.agent.AgentGroup (load.py's
        # grouped limit; one agent keeps the loop above, byte for byte the benchmark's
        # baseline: this one's bookkeeping cost one agent 5-6 %: a grouped limit that is if
        # anything low)
        first, _, many = role[5:].partition("+")
        medium = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        medium.bind((HOST, 0))
        agents = {i: _LimitAgent(i, base_port, medium_port, _endpoint(i + 1), TX_VALUES, medium)
                  for i in range(int(first), int(first) + int(many))}
        sel = selectors.DefaultSelector()
        sel.register(medium, selectors.EVENT_READ, None)
        for agent in agents.values():
            sel.register(agent.vehicle, selectors.EVENT_READ, agent)
        cpu, warming, running = None, len(agents), len(agents)  # warming: not yet at 50
        any_mav = next(iter(agents.values())).mav
        while running:
            woken = {}
            for key, _ in sel.select():
                data, _ = key.fileobj.recvfrom(2048)
                if key.data is None:  # the medium's: each frame for the agent it names
                    for m in _decode(any_mav, data):
                        agent = woken[m.array_id] = agents[m.array_id]
                        agent.on_message(m)
                    continue
                agent = woken[key.data.i] = key.data
                for m in _decode(agent.mav, data):
                    agent.on_message(m)
            samples = []
            for agent in woken.values():  # as the one agent: after the wake-up's datagrams
                before = agent.chaos
                samples.extend(agent.advance(periods))
                if before < 50 <= agent.chaos:
                    warming -= 1
                    if not warming:
                        cpu = time.process_time()
                running -= before < periods <= agent.chaos
            for _, data, _ in bundled([("medium", f, None) for f in samples],
                                      {"medium": BUNDLE}):
                medium.sendto(data, (HOST, medium_port))
        print("cpu", time.process_time() - cpu, flush=True)


class _LimitAgent:
    """One agent of the limit: as the swarm's agent, the setpoint of period k needs the
    position of t_k, the sample for t_(k+1) needs r_k, and the motion leads by one."""

    def __init__(self, i: int, base_port: int, medium_port: int, mav, tx_values: tuple,
                 medium: socket.socket) -> None:
        self.i, self.mav, self.tx_values = i, mav, tx_values
        mav.srcComponent = 191
        self.vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.medium = medium  # the group's one socket to the medium
        self.vehicle.bind((HOST, 0))
        self.vehicle_addr, self.medium_addr = (HOST, base_port + 10 * i), (HOST, medium_port)
        self.vehicle.sendto(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(mav),
                            self.vehicle_addr)
        self.medium.sendto(_chaos(mav, b"CL_TX", i, 0, tx_values), self.medium_addr)
        self.telemetry: set[int] = set()
        self.signal: set[int] = set()
        self.motion = self.chaos = 0

    def on_message(self, m) -> None:
        if m.get_type() == "LOCAL_POSITION_NED":
            self.telemetry.add(round(m.time_boot_ms / 50))
        elif m.get_type() == "DEBUG_FLOAT_ARRAY":
            self.signal.add(round(m.time_usec / 50_000))

    def advance(self, periods: int) -> list[bytes]:
        """The setpoints due, sent; the samples due, returned (the group bundles them)."""
        i, mav = self.i, self.mav
        samples = []
        while self.motion < periods and self.motion in self.telemetry and \
                self.motion <= self.chaos + 1:
            self.vehicle.sendto(SetPositionTargetLocalNed(
                (self.motion + 1) * 50, i + 1, 1, 1, 0b110000111111, 0, 0, 0, 0, 0, 0, 0.1,
                0.2, 0, 0, 0).pack(mav), self.vehicle_addr)
            self.telemetry.discard(self.motion)  # used: forgotten (a paired run is long)
            self.motion += 1
        while self.chaos < periods and self.chaos in self.signal:
            samples.append(_chaos(mav, b"CL_TX", i, (self.chaos + 1) * 50_000,
                                  self.tx_values))
            self.signal.discard(self.chaos)
            self.chaos += 1
        return samples


# --------------------------------------------------------------------------- 1 and 2 in turns


PAIRED_PERIODS = 10**6  # more than a paired measurement reaches: each side is stopped, not ended
SETTLE = 0.1  # s after a slice: a side's last progress lines read (the launcher's: every 0.05 s)


class _Side:
    """One side of :func:`paired_rates`: its processes, stopped and continued together,
    and the periods it has reached (its progress lines, as they come)."""

    def __init__(self, roles: dict[int, str] | None = None) -> None:
        self.roles = roles or {}  # pid → plant, medium or agents
        self.marks: list[int] = []  # the period of each progress line, in order
        self.seen = threading.Condition()
        self.reader: threading.Thread | None = None  # the thread that reads its lines

    def mark(self, period: int) -> None:
        with self.seen:
            self.marks.append(period)
            self.seen.notify_all()

    def wait_mark(self, after: int, until: float) -> int | None:
        """The first period reported after the ``after``-th line (None at ``until``)."""
        with self.seen:
            while len(self.marks) <= after:
                if not self.seen.wait(max(0.0, until - time.monotonic())):
                    return None
            return self.marks[after]

    def send(self, sig: int) -> None:
        for pid in self.roles:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass  # (it ended: the measurement says so when its periods stop)

    def cpu(self) -> dict[str, float]:
        """CPU seconds so far of each role, all its processes (frozen while stopped)."""
        out = dict.fromkeys(("plant", "medium", "agents"), 0.0)
        for pid, role in self.roles.items():
            out[role] += _cpu_seconds(pid) or 0.0  # (0: it ended)
        return out


def _role_of(name: str | None) -> str | None:
    return None if name is None else "agents" if name.startswith("agent") else name


class _Done(Exception):
    """The paired measurement has what it needs: the swarm's launcher stops its run."""


def paired_rates(count: int, scenario: Path, out: Path, *, rounds: int = 25,
                 slice_s: float = 1.0, swarm_port: int = 24000,
                 limit_port: int = 26000) -> list[tuple[dict, dict]]:
    """The swarm's lockstep rate and its limit's, measured in turns on the same seconds.

    The machine's speed swings twofold within seconds here, and two runs one after the
    other (:func:`swarm_rate`, :func:`limit_rate`) catch different spells: the same code
    gave ratios of 32 to 65 % within minutes. Here both run at once as processes, and
    each side is stopped (SIGSTOP, every process of it) while the other runs: for each
    of ``rounds`` rounds the swarm runs ``slice_s`` s, then the limit (the other way
    round every second round), and each round's ratio compares two neighbouring
    seconds (:func:`_take_turns`). Lockstep waits for everyone, so a stopped side just
    resumes where it was (an agent repeats its last sample and setpoint once, its retry
    timer having run out: a few datagrams a slice, which the swarm pays). Each round's
    figures, (the swarm's, the limit's): :func:`pooled` makes medians of them."""
    from sitl import swarm as sw

    limit, limit_processes = _limit_side(count, limit_port)
    swarm = _Side()
    result: list[tuple[dict, dict]] = []
    failure: list[BaseException] = []
    finished = threading.Event()

    def take_turns() -> None:
        try:
            until = time.monotonic() + 120
            if not _reached(limit, 50, until):
                raise RuntimeError("the limit did not reach period 50 in 120 s")
            limit.send(signal.SIGSTOP)
            mine = set(limit.roles)
            swarm.roles = {pid: role for pid in children(os.getpid()) if pid not in mine
                           and (role := _role_of(part_name(pid))) is not None}
            if not _reached(swarm, 50, until):
                raise RuntimeError("the swarm did not reach period 50 in 120 s")
            result.extend(_take_turns(swarm, limit, rounds, slice_s))
        except BaseException as exc:  # noqa: BLE001  (the main thread raises it)
            failure.append(exc)
        finally:
            swarm.send(signal.SIGCONT)
            finished.set()

    def progress(tick: int, total: int) -> None:
        swarm.mark(tick)
        if len(swarm.marks) == 1:  # every child started: threads are safe now (sitl.spawn)
            _follow(limit, limit_processes[0])
            threading.Thread(target=take_turns, daemon=True).start()
        if finished.is_set():
            raise _Done

    options = sw.Options(realtime=False, time_scale=1.0, base_port=swarm_port)
    try:
        sw.run(str(scenario), sampled(PAIRED_PERIODS), out, options, progress=progress)
    except _Done:
        pass
    finally:
        _end(limit, limit_processes)
    if failure:
        raise failure[0]
    return result


def paired_limits(count: int, *, rounds: int = 25, slice_s: float = 1.0,
                  ports: tuple[int, int] = (26000, 27000)) -> list[tuple[dict, dict]]:
    """The method of :func:`paired_rates` on the limit against another limit: its check.
    The same code on both sides should come out at a ratio of about 1, whatever the
    machine does meanwhile."""
    a, a_processes = _limit_side(count, ports[0])
    b, b_processes = _limit_side(count, ports[1])
    try:
        for side, processes in ((a, a_processes), (b, b_processes)):
            _follow(side, processes[0])
        until = time.monotonic() + 120
        for side in (a, b):
            if not _reached(side, 50, until):
                raise RuntimeError("a limit did not reach period 50 in 120 s")
            side.send(signal.SIGSTOP)
        return _take_turns(a, b, rounds, slice_s)
    finally:
        _end(a, a_processes)
        _end(b, b_processes)


def _limit_side(count: int, base_port: int) -> tuple[_Side, list[subprocess.Popen]]:
    processes = _start_limit(count, PAIRED_PERIODS, base_port)
    roles = ["plant", "medium"] + ["agents"] * (len(processes) - 2)
    return _Side({p.pid: role for p, role in zip(processes, roles)}), processes


def _follow(side: _Side, plant: subprocess.Popen) -> None:
    """The limit plant's progress lines, to its side, from a thread of their own (until
    the plant ends: :func:`_end`)."""
    def read() -> None:
        for line in plant.stdout:
            if line.startswith("at "):
                side.mark(int(line.split()[1]))

    side.reader = threading.Thread(target=read, daemon=True)
    side.reader.start()


def _end(side: _Side, processes: list[subprocess.Popen]) -> None:
    """The limit's processes killed (stopped or not), their pipes read out and closed."""
    for p in processes:
        p.kill()
        p.wait()
    if side.reader is not None:
        side.reader.join()  # (the plant's end of the pipe is closed: it reads to the end)
    for p in processes:
        p.stdout.close()


def _take_turns(first: _Side, second: _Side, rounds: int,
                slice_s: float) -> list[tuple[dict, dict]]:
    """Both sides stopped on entry; ``rounds`` rounds of one ``slice_s`` s slice each,
    ``first`` first in the even rounds, ``second`` in the odd ones. A side's periods in
    a slice: its first progress line after the slice's end less its first within it
    (each side says where it is on its first period after a stop: the emulator's lines
    every 0.2 s, the limit plant's every PROGRESS s); its CPU per period from /proc,
    frozen while it is stopped. Both sides left running; each round's figures
    (:func:`_rounds`)."""
    slices: list[tuple] = []  # (side, index of its first line, CPU before, seconds)
    for r in range(rounds):
        for side in (first, second) if r % 2 == 0 else (second, first):
            before, line = side.cpu(), len(side.marks)
            side.send(signal.SIGCONT)
            began = time.monotonic()
            time.sleep(slice_s)
            side.send(signal.SIGSTOP)
            slices.append((side, line, before, time.monotonic() - began))
            time.sleep(SETTLE)  # its last lines read before its next slice begins
    for side in (first, second):  # one line more: where each side's last slice ended
        slices.append((side, len(side.marks), side.cpu(), 0.0))
        side.send(signal.SIGCONT)
        if side.wait_mark(slices[-1][1], time.monotonic() + 30) is None:
            raise RuntimeError("a side stopped reporting its periods")
    return _rounds(slices, first, second)


def _reached(side: _Side, period: int, until: float) -> bool:
    """Wait until ``side`` reports ``period`` or later (False at ``until``)."""
    with side.seen:
        while not side.marks or side.marks[-1] < period:
            if not side.seen.wait(max(0.0, until - time.monotonic())):
                return False
        return True


def _rounds(slices: list[tuple], first: _Side, second: _Side) -> list[tuple[dict, dict]]:
    """Each round's slice of each side: its periods (its side's first line after it less
    the first within it), its rate and its CPU per period, as (first's, second's)."""
    figures: dict[_Side, list[dict]] = {first: [], second: []}
    for side, rows in figures.items():
        own = [s for s in slices if s[0] is side]
        for (_, line, before, seconds), (_, after_line, after, _) in itertools.pairwise(own):
            periods = side.marks[after_line] - side.marks[line]
            rows.append({"periods_per_s": periods / seconds,
                         "cpu_per_period": {k: 1e6 * (after[k] - before[k]) / max(periods, 1)
                                            for k in after}})
    return list(zip(figures[first], figures[second]))


def pooled(rounds: list[tuple[dict, dict]]) -> dict:
    """The medians over ``rounds`` (of one or several runs in turns) of each side's rate
    and CPU per period (``first``, ``second``), and the median of the rounds' ratios
    first / second with its quartiles."""
    ratios = [a["periods_per_s"] / b["periods_per_s"] for a, b in rounds
              if b["periods_per_s"] > 0]
    if not ratios:
        raise RuntimeError("no round of the measurement in turns counted any period")
    q1, _, q3 = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else [ratios[0]] * 3

    def medians(rows: list[dict]) -> dict:
        return {"periods_per_s": statistics.median(r["periods_per_s"] for r in rows),
                "cpu_per_period": {k: statistics.median(r["cpu_per_period"][k] for r in rows)
                                   for k in ("plant", "medium", "agents")}}

    return {"first": medians([a for a, _ in rounds]), "second": medians([b for _, b in rounds]),
            "ratio": statistics.median(ratios), "ratio_quartiles": (q1, q3),
            "rounds": len(ratios)}

# --------------------------------------------------------------------------- 3. the floor


def realtime_floor(count: int, rate: float, duration: float, base_port: int,
                   per_process: int = 1) -> dict:
    """The real-time run's baseline: the bare message pattern of a real-time swarm of
    ``count`` vehicles at ``rate`` Hz, in the same N + 2 processes (agents
    ``per_process`` to a process), on the clock. Every agent sends its sample for
    t_(k+1) at t_k and wants r for it by t_(k+1) plus half a period; the emulator
    relays a period when every sample is in, or half a period after the first; the
    vehicles' telemetry and positions and the agents' setpoints go at the swarm's 20 Hz,
    the vehicles spread over the periods as the plant spreads them. No dynamics, no
    estimator, no recording, no logs; the codec and the kernel's receive stamps are the
    swarm's. Returns the latency percentiles (ms), the missed deadlines, the CPU per
    period of each role (as :func:`cpu_per_period`) and how many of the 20 Hz messages
    each end got."""
    periods = round(duration * rate)
    if periods <= 50:
        raise ValueError(f"the floor's CPU is timed from period 50 on: {duration:g} s at "
                         f"{rate:g} Hz is {periods} periods")
    medium_port = base_port + 10 * count
    common = [str(count), str(periods), str(base_port), str(medium_port), str(rate)]
    me = [sys.executable, __file__, "--role"]
    roles = ["rt-plant", "rt-medium"] + [f"rt-agent{i}+{min(per_process, count - i)}"
                                         for i in range(0, count, per_process)]
    procs = [subprocess.Popen(me + [role, *common], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True) for role in roles]
    try:
        for p in procs:  # every socket bound: nothing sent before it has a reader
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError(f"a role of the real-time floor did not start: {p.args}")
        start = time.monotonic() + 0.5  # (CLOCK_MONOTONIC: one clock for every process)
        for p in procs:
            p.stdin.write(f"{start!r}\n")
            p.stdin.flush()
        outs = [p.communicate(timeout=duration + 60)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    results = [json.loads(out.strip().splitlines()[-1]) for out in outs]
    per = 1e6 / (periods - 50)
    latency = np.array([ms for r in results[2:] for ms in r["latency_ms"]])

    def q(percent: float) -> float:  # (as the swarm's summary: sitl.swarm)
        return float(np.percentile(latency, percent)) if latency.size else math.nan

    return {"latency_ms_p50": q(50), "latency_ms_p90": q(90), "latency_ms_p99": q(99),
            "latency_ms_max": q(100),
            "replies": int(latency.size), "missed_deadlines": sum(r["missed"] for r in results[2:]),
            "periods": sum(r["periods"] for r in results[2:]),
            "held_periods": results[1]["held"],
            "messages": {"telemetry": sum(r["telemetry"] for r in results[2:]),
                         "positions": results[1]["fixes"],
                         "setpoints": results[0]["setpoints"]},
            "cpu_per_period": {"plant": per * results[0]["cpu"],
                               "medium": per * results[1]["cpu"],
                               "agents": per * sum(r["cpu"] for r in results[2:])}}


SO_TIMESTAMPNS = 35  # Linux (chaoslink.transport's)


def _stamped(sock: socket.socket) -> list[tuple[bytes, tuple, float]]:
    """Every datagram queued on ``sock`` (non-blocking), with the time the kernel got it
    on time.monotonic's clock (as chaoslink.transport hands them to the swarm's
    services)."""
    out = []
    offset = time.time() - time.monotonic()
    while True:
        try:
            data, ancillary, _, peer = sock.recvmsg(2048, 64)
        except BlockingIOError:
            return out
        at = time.monotonic()
        for level, kind, value in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                seconds, nanoseconds = struct.unpack_from("qq", value)
                at = min(at, seconds + nanoseconds * 1e-9 - offset)
        out.append((data, peer, at))


def _rt_socket(port: int) -> socket.socket:
    s = _bound(port)
    s.setblocking(False)
    s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    return s


def _rt_role(role: str, count: int, periods: int, base_port: int, medium_port: int,
             rate: float) -> None:
    """One process of :func:`realtime_floor`. Ports: vehicle i base + 10 i, its agent's
    links base + 10 i + 1 (vehicle) and + 2 (medium), the emulator's link to it + 3, the
    emulator's agents' link ``medium_port``."""
    period = 1.0 / rate
    grace = 0.5 * period
    slots = max(1, round(rate / 20.0))  # periods between two telemetry messages (20 Hz)
    us, ms = round(period * 1e6), period * 1e3
    sel = selectors.DefaultSelector()
    if role == "rt-plant":
        socks = [_rt_socket(base_port + 10 * i) for i in range(count)]
        mavs = [_endpoint(i + 1) for i in range(count)]
        for i, s in enumerate(socks):
            sel.register(s, selectors.EVENT_READ, i)
    elif role == "rt-medium":
        agents_sock = _rt_socket(medium_port)
        vehicle_socks = [_rt_socket(base_port + 10 * i + 3) for i in range(count)]
        mav = _endpoint(250)
        sel.register(agents_sock, selectors.EVENT_READ)
    else:
        first, _, many = role[len("rt-agent"):].partition("+")
        ids = range(int(first), int(first) + int(many))
        vehicles = {i: _rt_socket(base_port + 10 * i + 1) for i in ids}
        medium = _rt_socket(base_port + 10 * ids[0] + 2)  # the group's one chaos link
        mavs = {i: _endpoint(i + 1, 191) for i in ids}
        sel.register(medium, selectors.EVENT_READ)
    print("ready", flush=True)
    start = float(sys.stdin.readline())
    cpu = None

    def wait(until: float) -> list:
        return sel.select(max(0.0, until - time.monotonic()))

    if role == "rt-plant":
        setpoints = 0
        for k in range(periods + slots):
            t_k = start + k * period
            while time.monotonic() < t_k:  # the setpoints that come meanwhile
                for key, _ in wait(t_k):
                    for data, _, _ in _stamped(key.fileobj):
                        setpoints += len(_decode(mavs[key.data], data))
            if k == 50:
                cpu = time.process_time()
            for i in range(count):
                if k % slots == i % slots:
                    socks[i].sendto(LocalPositionNed(
                        round(k * ms), 1.0, 2.0, -10.0, 0.0, 0.0, 0.0).pack(mavs[i]),
                        (HOST, base_port + 10 * i + 1))
                    socks[i].sendto(GlobalPositionInt(
                        round(k * ms), 350842000, -1066504000, 1510000, 10000, 0, 0, 0, 65535
                    ).pack(mavs[i]), (HOST, base_port + 10 * i + 3))
        print(json.dumps({"cpu": time.process_time() - cpu, "setpoints": setpoints}))
    elif role == "rt-medium":
        samples: dict[int, int] = {}   # period → samples in
        first_in: dict[int, float] = {}
        peers: dict[int, tuple] = {}
        relayed, held, fixes = 0, 0, 0
        last = time.monotonic()
        while relayed < periods and time.monotonic() - last < 2.0:
            due = min(first_in.values()) + grace if first_in else time.monotonic() + 0.5
            ready = wait(due)
            for s in vehicle_socks:  # passive, as the swarm's emulator reads positions
                for data, _, _ in _stamped(s):
                    fixes += len(_decode(mav, data))
            if ready:
                last = time.monotonic()
                for data, peer, at in _stamped(agents_sock):
                    for m in _decode(mav, data):
                        k = round(m.time_usec / us)
                        if k <= relayed and relayed:
                            continue  # too late: relayed without it
                        peers[m.array_id] = peer
                        samples[k] = samples.get(k, 0) + 1
                        first_in.setdefault(k, at)
            now = time.monotonic()
            for k in sorted(first_in):
                if samples[k] < count and now < first_in[k] + grace:
                    break
                held += samples[k] < count
                del first_in[k], samples[k]
                if cpu is None and k >= 50:
                    cpu = time.process_time()
                replies = [("agents", _chaos(mav, b"CL_RX", i, k * us, RX_VALUES), peers[i])
                           for i in range(count) if i in peers]
                for _, data, peer in bundled(replies, {"agents": BUNDLE}):
                    agents_sock.sendto(data, peer)
                relayed = max(relayed, k)
        print(json.dumps({"cpu": time.process_time() - (cpu or 0.0), "held": held,
                          "fixes": fixes}))
    else:
        sent: dict[tuple[int, int], float] = {}
        got: set[tuple[int, int]] = set()
        latency, missed, telemetry = [], 0, 0
        for k in range(periods):
            t_k = start + k * period
            while True:  # until t_k, and past it until every r_k is in or the grace is out
                due = t_k if k == 0 or all((i, k) in got for i in ids) else t_k + grace
                if time.monotonic() >= due:
                    break
                for data, _, at in (_stamped(medium) if wait(due) else []):
                    for m in _decode(mavs[ids[0]], data):
                        key = (m.array_id, round(m.time_usec / us))
                        if key in sent and key not in got:
                            got.add(key)
                            latency.append(1e3 * (at - sent.pop(key)))
                for i, s in vehicles.items():  # passive, as the swarm's agent reads them
                    for data, _, _ in _stamped(s):
                        telemetry += len(_decode(mavs[i], data))
            if k == 50:
                cpu = time.process_time()
            missed += sum(k > 0 and (i, k) not in got for i in ids)
            now = time.monotonic()
            samples = [("medium", _chaos(mavs[i], b"CL_TX", i, (k + 1) * us, TX_VALUES), None)
                       for i in ids]
            for i in ids:
                sent[(i, k + 1)] = now
            for _, data, _ in bundled(samples, {"medium": BUNDLE}):
                medium.sendto(data, (HOST, medium_port))
            if k % slots == 0:
                for i in ids:
                    vehicles[i].sendto(SetPositionTargetLocalNed(
                        round((k + 1) * ms), i + 1, 1, 1, 0b110000111111, 0, 0, 0, 0, 0, 0,
                        0.1, 0.2, 0, 0, 0).pack(mavs[i]), (HOST, base_port + 10 * i))
            got = {key for key in got if key[1] > k}
        print(json.dumps({"cpu": time.process_time() - cpu, "latency_ms": latency,
                          "missed": missed, "periods": len(ids) * (periods - 1),
                          "telemetry": telemetry}))


def _bound(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((HOST, port))
    return s


# --------------------------------------------------------------------------- main


def _lockstep_in_turns(args, work: Path) -> list[tuple]:
    """1 and 2 in turns (:func:`paired_rates`), ``--repeats`` runs of ``--rounds`` rounds
    each, pooled (a run's processes have their own layout in memory, which moved one A/A
    run's ratio by 14 %, others by 2 %); the rows of the CPU table."""
    print(f"lockstep, in turns: the swarm and its limit each run {args.slice:g} s slices "
          f"while the other is stopped, {args.repeats} runs of {args.rounds} rounds, "
          "medians over the rounds; the limit: the same processes and messages, no "
          "dynamics")
    print(f"{'N':>4} {'swarm periods/s':>16} {'limit periods/s':>16} {'ratio':>7} "
          f"{'ratio q1-q3':>14}")
    cpu_rows = []

    for count in args.sizes:
        scenario = ring_scenario(count, work)
        rounds = [pair for r in range(args.repeats)
                  for pair in paired_rates(count, scenario, work / f"paired-{count}-{r}",
                                           rounds=args.rounds, slice_s=args.slice)]
        figures = pooled(rounds)
        a, b = figures["first"], figures["second"]
        print(f"{count:>4} {a['periods_per_s']:>16.1f} {b['periods_per_s']:>16.1f} "
              f"{figures['ratio']:>7.1%} {_quartiles(figures):>14}", flush=True)
        if args.check:
            same = pooled([pair for _ in range(args.repeats)
                           for pair in paired_limits(count, rounds=args.rounds,
                                                     slice_s=args.slice)])
            print(f"{count:>4} {'(check: the limit':>16} {'against itself)':>16} "
                  f"{same['ratio']:>7.1%} {_quartiles(same):>14}", flush=True)
        cpu_rows += [(count, "swarm", a["periods_per_s"], [a["cpu_per_period"]]),
                     (count, "limit", b["periods_per_s"], [b["cpu_per_period"]])]
    return cpu_rows


def _quartiles(figures: dict) -> str:
    q1, q3 = figures["ratio_quartiles"]
    return f"{q1:.1%}-{q3:.1%}"


def _lockstep_whole_runs(args, work: Path) -> list[tuple]:
    """1 and 2 as whole runs, one after the other (``--whole-runs``: the method of the
    full runs until 2026-12-25); the rows of the CPU table."""
    print(f"lockstep, {args.periods} exchange periods (0.05) per run, median of "
          f"{args.repeats}; the limit: the same processes and messages, no dynamics")
    print(f"{'N':>4} {'swarm periods/s':>16} {'limit periods/s':>16} {'ratio':>7}")
    cpu_rows = []
    for count in args.sizes:
        scenario = ring_scenario(count, work)
        ours, limit = [], []
        for r in range(args.repeats):
            limit.append(limit_rate(count, args.periods, 26000))
            ours.append(swarm_rate(scenario, args.periods, 24000, work / f"run-{count}-{r}"))
        a = statistics.median(run["periods_per_s"] for run in ours)
        b = statistics.median(run["periods_per_s"] for run in limit)
        print(f"{count:>4} {a:>16.1f} {b:>16.1f} {a / b:>7.1%}", flush=True)
        cpu_rows += [(count, "swarm", a, [run["cpu_per_period"] for run in ours]),
                     (count, "limit", b, [run["cpu_per_period"] for run in limit])]
    return cpu_rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[5, 20])
    parser.add_argument("--periods", type=int, default=2000, help="--whole-runs: per run")
    parser.add_argument("--repeats", type=int, default=3,
                        help="runs of each side (in turns: of --rounds rounds each)")
    parser.add_argument("--rounds", type=int, default=10,
                        help="lockstep in turns: rounds of one slice each side")
    parser.add_argument("--slice", type=float, default=1.0, metavar="S",
                        help="lockstep in turns: s each side runs a round")
    parser.add_argument("--check", action="store_true",
                        help="lockstep in turns: also the limit against itself (about 100 %%)")
    parser.add_argument("--whole-runs", action="store_true",
                        help="lockstep as whole runs of --periods, one after the other")
    parser.add_argument("--realtime", nargs="+",
                        default=["20@100", "20@100x10", "5@100", "20@20"], metavar="N@HZ[xK]",
                        help="real-time runs: N vehicles at HZ exchange (xK: K agents per "
                             "agent process; default 1, one process per vehicle)")
    parser.add_argument("--realtime-duration", type=float, default=30.0)
    parser.add_argument("--skip-realtime", action="store_true")
    parser.add_argument("--skip-floor", action="store_true",
                        help="real time without its floor (the bare pattern on the clock)")
    parser.add_argument("--role", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.rounds < 1 or not args.slice > 0:
        parser.error("--rounds must be at least 1 and --slice more than 0")
    if args.role:
        role, *numbers = args.role
        if role.startswith("rt-"):
            _rt_role(role, *map(int, numbers[:4]), float(numbers[4]))
        else:
            _role(role, *map(int, numbers))
        return 0
    work = Path(tempfile.mkdtemp(prefix="bench-swarm-"))
    cpu_rows = _lockstep_whole_runs(args, work) if args.whole_runs else \
        _lockstep_in_turns(args, work)
    if cpu_rows:
        print("\nCPU per period from period 50 on (µs, user + system of every thread), "
              "medians; 'cores busy': all of it over the period's wall time (2 cores: at "
              "most 2.00)")
        print(f"{'N':>4} {'':>6} {'plant':>8} {'emulator':>9} {'agents':>8} "
              f"{'per agent':>10} {'all':>8} {'cores busy':>11}")
    for count, what, rate, runs in cpu_rows:
        runs = [run for run in runs if run is not None]
        if not runs:
            continue
        plant, medium, agents = (statistics.median(run[k] for run in runs)
                                 for k in ("plant", "medium", "agents"))
        total = plant + medium + agents
        print(f"{count:>4} {what:>6} {plant:>8.0f} {medium:>9.0f} {agents:>8.0f} "
              f"{agents / count:>10.0f} {total:>8.0f} {total * rate / 1e6:>11.2f}", flush=True)
    if not args.skip_realtime:
        print(f"\nreal time (time scale 1, {args.realtime_duration:g} s each): "
              "agent → medium → agent latency over every period of every agent; a missed "
              "deadline is a period whose r was not in half a period after it was due; "
              "the floor: the same processes and message pattern on the clock, no dynamics "
              "(each right before its swarm run)")
        print(f"{'N':>4} {'Hz':>5} {'agents/proc':>11} {'':>6} {'p50 ms':>8} {'p90 ms':>8} "
              f"{'p99 ms':>8} {'max ms':>8} {'missed':>14} {'overruns':>9} {'held':>6} "
              f"{'skipped':>8}")
        realtime_cpu = []
        for spec in args.realtime:
            count, _, rest = spec.partition("@")
            rate, _, per = rest.partition("x")
            count, rate, per = int(count), int(rate), int(per or 1)
            rows = []
            if not args.skip_floor:
                floor = realtime_floor(count, rate, args.realtime_duration, 26000, per)
                rows.append(("floor", {**floor, "overruns": "", "skipped_periods": ""},
                             floor["cpu_per_period"]))
            scenario = ring_scenario(count, work)
            run = swarm_rate(scenario, 0, 24000, work / f"realtime-{spec}", realtime=True,
                             duration=args.realtime_duration, exchange=1.0 / rate,
                             per_process=per)
            rows.insert(0, ("swarm", run["summary"]["swarm"]["realtime"],
                            run["cpu_per_period"]))
            for what, rt, cpu in rows:
                missed = f"{rt['missed_deadlines']}/{rt['periods']}"
                print(f"{count:>4} {rate:>5} {per:>11} {what:>6} {rt['latency_ms_p50']:>8.2f} "
                      f"{rt['latency_ms_p90']:>8.2f} {rt['latency_ms_p99']:>8.2f} "
                      f"{rt['latency_ms_max']:>8.2f} {missed:>14} {rt['overruns']:>9} "
                      f"{rt['held_periods']:>6} {rt['skipped_periods']:>8}",
                      flush=True)
                realtime_cpu.append((count, rate, per, what, cpu))
        print("\nCPU per period in those runs (µs, as above; 'cores busy': all of it over "
              "the period)")
        print(f"{'N':>4} {'Hz':>5} {'agents/proc':>11} {'':>6} {'plant':>8} {'emulator':>9} "
              f"{'per agent':>10} {'all':>8} {'cores busy':>11}")
        for count, rate, per, what, cpu in realtime_cpu:
            if cpu is None:
                continue
            total = cpu["plant"] + cpu["medium"] + cpu["agents"]
            print(f"{count:>4} {rate:>5} {per:>11} {what:>6} {cpu['plant']:>8.0f} "
                  f"{cpu['medium']:>9.0f} {cpu['agents'] / count:>10.0f} {total:>8.0f} "
                  f"{total * rate / 1e6:>11.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
