"""The swarm launcher: one plant, one channel emulator and one agent per vehicle, as processes.

Theory of operation
-------------------
``chaoslink swarm SCENARIO`` plans where everything listens, refuses a plan with
duplicate system ids or ports already taken, prints the connection table, starts

    plant    python -m sitl.plant     vehicle i on udpin:HOST:BASE+10i, sysid i+1
    medium   python -m sitl.medium    agents on udpin:HOST:BASE+10N; udpout to each vehicle
    agent i  python -m chaoslink.agent  udpout to vehicle i and to the medium
             (``agents_per_process`` > 1: consecutive agents share one process, each
             still its own sysid and vehicle link; their link to the medium is one
             socket, its frames bundled: chaoslink.agent.AgentGroup)

(forked from the launcher on Linux, which has their modules imported and the kernel
loaded: :mod:`sitl.spawn`; ``start_method="exec"``: as fresh interpreters) and
supervises them: the medium reports its progress on stdout; the run ends when
the medium and every agent have finished (then the plant is stopped). Ctrl-C or
SIGTERM stops every child (SIGTERM, then SIGKILL after a grace period); a child that
dies stops the others and the launcher exits non-zero naming it; children set
PR_SET_PDEATHSIG (:func:`chaoslink.transport.serve_process`, told the launcher's pid in
``CHAOSLINK_PARENT_PID``) so none outlives a killed launcher; a run that makes no progress for
``stall_timeout`` seconds is stopped the same way.

Each process writes its part of the recording under one recording id
(``parts/*.rrd``); the launcher merges the parts into ``RUN/<scenario>.rrd``, derives
``summary.json`` from that recording alone (the keys of ``chaoslink simulate`` plus
``swarm``: clock, channel statistics, processes) and keeps one ``.tlog`` per vehicle
link, written by its agent.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from chaoslink.errors import ChaoslinkError
from chaoslink.protocol import check_relay
from chaoslink.transport import PARENT_ENV
from sitl.plant import port_of
from sitl.spawn import DEFAULT_START_METHOD, START_METHODS, Forked, can_fork

HOST = "127.0.0.1"
BASE_PORT = 14560       # vehicle i: BASE_PORT + 10 i (ArduPilot's SITL instance stride)
GRACE = 5.0             # s a child gets to exit after SIGTERM
RESERVED_SYSIDS = {250: "the channel emulator", 255: "ground stations"}


class SwarmError(ChaoslinkError):
    """A swarm that cannot start or did not finish; the message names the part and the fix.
    ``recording``: what was recorded before it stopped, merged (None if nothing)."""

    recording: Path | None = None


@dataclass(frozen=True)
class Slot:
    index: int
    sysid: int
    port: int
    agent_link: str | None = None   # a vehicle the swarm does not simulate: how the agent
    medium_link: str | None = None  # and the medium reach it (scenario [swarm] vehicles)

    @property
    def external(self) -> bool:
        return self.agent_link is not None


@dataclass(frozen=True)
class Plan:
    host: str
    vehicles: tuple[Slot, ...]
    medium_port: int

    def table(self) -> list[dict]:
        """Per vehicle: what to paste into QGroundControl, MAVProxy and MAVSDK."""
        return [{"vehicle": s.index, "sysid": s.sysid, "port": s.port,
                 "qgroundcontrol": f"UDP link, server {self.host}:{s.port}",
                 "mavproxy": f"mavproxy.py --master=udpout:{self.host}:{s.port}",
                 "mavsdk": f"udpout://{self.host}:{s.port}"} if not s.external else
                {"vehicle": s.index, "sysid": s.sysid, "port": None,
                 "qgroundcontrol": "(external)", "mavproxy": f"agent: {s.agent_link}",
                 "mavsdk": f"medium: {s.medium_link}"} for s in self.vehicles]

    @property
    def sitl(self) -> list[int]:
        return [s.index for s in self.vehicles if not s.external]

    @property
    def external(self) -> list[int]:
        return [s.index for s in self.vehicles if s.external]

    def agent_link(self, s: Slot) -> str:
        return s.agent_link if s.external else f"udpout:{self.host}:{s.port}"

    def medium_link(self, s: Slot) -> str:
        return s.medium_link if s.external else f"udpout:{self.host}:{s.port}"


def plan(count: int, *, host: str = HOST, base_port: int = BASE_PORT,
         medium_port: int | None = None, sysids: list[int] | None = None,
         links: tuple | None = None) -> Plan:
    """Where every vehicle and the medium listen (not yet checked: see :func:`check`).
    ``links``: the scenario's ``[swarm] vehicles`` (external ones by connection string)."""
    ids = sysids if sysids is not None else [i + 1 for i in range(count)]
    links = links or ()
    vehicles = tuple(Slot(i, ids[i], port_of(base_port, i),
                          *((links[i].agent, links[i].medium)
                            if i < len(links) and not links[i].sitl else ()))
                     for i in range(count))
    if medium_port is None:  # the first slot above the vehicles (14610 for five)
        medium_port = port_of(base_port, count)
    return Plan(host, vehicles, medium_port)


def check(p: Plan) -> None:
    """Refuse duplicate system ids, port collisions and bad connection strings before
    anything starts."""
    from chaoslink.transport import TransportError, parse

    for s in p.vehicles:
        if s.external:
            for side, text in (("agent", s.agent_link), ("medium", s.medium_link)):
                try:
                    parse(text)
                except TransportError as exc:
                    raise SwarmError(f"vehicle {s.index} ({side}): {exc}") from None
    seen: dict[int, int] = {}
    for s in p.vehicles:
        if not 1 <= s.sysid <= 254 or s.sysid in RESERVED_SYSIDS:
            owner = RESERVED_SYSIDS.get(s.sysid, "outside MAVLink's 1-254")
            raise SwarmError(f"vehicle {s.index}: system id {s.sysid} is reserved for {owner} "
                             "(fix: use system ids 1-249)")
        if s.sysid in seen:
            raise SwarmError(f"vehicles {seen[s.sysid]} and {s.index} share system id {s.sysid} "
                             "(fix: give every vehicle its own system id)")
        seen[s.sysid] = s.index
    owners: dict[int, str] = {}
    for port, owner in [(s.port, f"vehicle {s.index}") for s in p.vehicles if not s.external] \
            + [(p.medium_port, "the channel emulator")]:
        if not 1024 <= port <= 65535:
            raise SwarmError(f"{owner}: port {port} is outside 1024-65535 "
                             "(fix: a lower --base-port or fewer vehicles)")
        if port in owners:
            raise SwarmError(f"{owner} and {owners[port]} both want UDP port {port} "
                             "(fix: move --medium-port or --base-port)")
        owners[port] = owner
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            probe.bind((p.host, port))
        except OSError:
            raise SwarmError(f"{owner}: UDP port {port} on {p.host} is already in use "
                             "(another swarm or SITL running? fix: stop it or use --base-port "
                             "/ --medium-port)") from None
        finally:
            probe.close()


# --------------------------------------------------------------------------- processes


@dataclass
class Child:
    name: str
    argv: list[str]
    log: Path
    process: subprocess.Popen | Forked | None = None
    start_method: str = ""  # how it was started: "fork" or "exec"
    finished: bool = False
    restarts: int = 0

    @property
    def code(self) -> int | None:
        return None if self.process is None else self.process.poll()


@dataclass
class Options:
    realtime: bool = False
    time_scale: float = 1.0
    personality: str = "px4"
    frame: str = "copter"
    position_delay: float = 0.0
    base_port: int = BASE_PORT
    medium_port: int | None = None
    loss: float = 0.0
    latency: float = 0.0
    jitter: float = 0.0
    duplicate: float = 0.0
    stall_timeout: float = 60.0
    keep_parts: bool = False
    agents_per_process: int = 1
    telemetry_rate: float = 20.0  # Hz, real time: each agent's telemetry (chaoslink.agent)
    position_rate: float = 20.0   # Hz, real time: the emulator's positions (sitl.medium)
    setpoint_rate: float = 20.0   # Hz, real time: each agent's setpoints, at least
    on_ground: bool = False
    key: str | None = None  # a signing key file: every link of the run MAVLink 2 signed
    respawn: int = 0  # real time: restarts allowed per agent process and for the emulator
    start_method: str = DEFAULT_START_METHOD  # "fork" from the warmed launcher, or "exec"


@dataclass
class Result:
    out: Path
    recording: Path
    summary: dict
    wall_time: float
    plan: Plan
    children: list[Child] = field(default_factory=list)


EXCHANGE_PERIOD = 0.02  # 50 Hz: five-robots keeps its event recall (0.05 lost 3 of 10)


def swarm_overrides(scenario, overrides: dict, exchange_period: float | None) -> dict:
    """The swarm exchanges r every period: sampled coupling, EXCHANGE_PERIOD unless told
    (or unless the scenario is sampled already)."""
    out = dict(overrides)
    if scenario.coupling != "sampled" or exchange_period is not None:
        out["coupling"] = "sampled"
        out["exchange_period"] = exchange_period or EXCHANGE_PERIOD
    return out


def run(scenario_arg: str, overrides: dict, out: Path, options: Options, *,
        progress: Callable[[int, int], None] | None = None,
        announce: Callable[[Plan], None] | None = None,
        notice: Callable[[str], None] | None = None) -> Result:
    """Launch, supervise and collect a swarm run (see the module docstring)."""
    from chaoslink.runs import load_scenario

    if options.respawn and not options.realtime:
        raise SwarmError("--respawn restarts a part in a running swarm: real time only (a "
                         "lockstep period waits for every agent; fix: --realtime)")

    scenario = load_scenario(scenario_arg, overrides)
    if scenario.identification is not None:  # (the formation law: three agents)
        check_relay(scenario.n_agents)  # before any process starts
    the_plan = plan(scenario.n_agents, base_port=options.base_port,
                    medium_port=options.medium_port,
                    links=scenario.swarm.vehicles if scenario.swarm is not None else None)
    if the_plan.external and not options.realtime:
        raise SwarmError(f"vehicles {_span(the_plan.external)} are reached by connection "
                         "string (a hybrid swarm): real vehicles fly on the wall clock "
                         "(fix: --realtime)")
    check(the_plan)
    if announce is not None:
        announce(the_plan)
    _warm_kernel(scenario)
    out.mkdir(parents=True, exist_ok=True)
    parts, logs = out / "parts", out / "logs"
    parts.mkdir(exist_ok=True)
    logs.mkdir(exist_ok=True)
    for stale in list(parts.glob("*.rrd")) + list(out.glob("*.tlog")) + list(out.glob("*.rrd")):
        stale.unlink()
    recording_id = str(uuid.uuid4())
    common = ["--scenario", scenario_arg, "--overrides", json.dumps(overrides),
              "--recording-id", recording_id]
    clock = (["--realtime", "--time-scale", str(options.time_scale)] if options.realtime else [])
    if options.key is not None:  # every part signs and checks with it
        from chaoslink.protocol import SigningError, load_key

        try:
            load_key(options.key)
        except SigningError as exc:
            raise SwarmError(str(exc)) from None
        common += ["--key", str(Path(options.key).resolve())]
    py = [sys.executable, "-P", "-u", "-m"]  # -P: see _child_path
    host = the_plan.host
    hosted = ["--vehicles", ",".join(map(str, the_plan.sitl))] if the_plan.external else []
    external = ["--external", ",".join(map(str, the_plan.external))] if the_plan.external \
        else []
    children = [Child("plant", py + ["sitl.plant", *common, *clock, "--host", host,
                                     "--base-port", str(options.base_port),
                                     "--personality", options.personality,
                                     "--frame", options.frame,
                                     "--position-delay", str(options.position_delay),
                                     *(["--on-ground"] if options.on_ground else []), *hosted,
                                     "--record", str(parts / "plant.rrd"),
                                     "--stats", str(parts / "plant.json")], logs / "plant.log")
                ] if the_plan.sitl else []
    vehicle_links = [arg for s in the_plan.vehicles for arg in ("--vehicle",
                                                                 the_plan.medium_link(s))]
    children += [Child("medium", py + ["sitl.medium", *common, *clock,
                                      "--listen", f"udpin:{host}:{the_plan.medium_port}",
                                      *vehicle_links, *external,
                                      "--loss", str(options.loss),
                                      "--latency", str(options.latency),
                                      "--jitter", str(options.jitter),
                                      "--duplicate", str(options.duplicate),
                                      "--position-rate", repr(options.position_rate),
                                      "--record", str(parts / "medium.rrd"),
                                      "--stats", str(out / "channel.json"), "--progress"],
                      logs / "medium.log")]
    for group in agent_groups(the_plan, options.agents_per_process):
        first = group[0].index
        vehicles = [arg for s in group
                    for arg in ("--id", str(s.index), "--vehicle", the_plan.agent_link(s))]
        name = f"agent {first}" if len(group) == 1 else \
            f"agents {first}-{group[-1].index}"
        children.append(Child(name, py + [
            "chaoslink.agent", *common, *clock, *vehicles,
            "--medium", f"udpout:{host}:{the_plan.medium_port}",
            "--telemetry-rate", repr(options.telemetry_rate),
            "--setpoint-rate", repr(options.setpoint_rate),
            "--record", str(parts / "agent-{id}.rrd"),
            "--tlog", str(out / "vehicle-{id}.tlog"),
            "--stats", str(parts / "agent-{id}.json")], logs / f"agent-{first}.log"))
    started = time.monotonic()
    supervisor = _Supervisor(children, options.stall_timeout, progress, options.respawn,
                             notice, fork=_forks(options.start_method, notice))
    try:
        supervisor.run()
    except SwarmError as exc:  # stopped, or a part died: keep what was recorded
        exc.recording = _salvage(scenario, scenario_arg, overrides, out, recording_id,
                                 options, time.monotonic() - started)
        raise
    wall = time.monotonic() - started
    return _collect(scenario, scenario_arg, overrides, out, recording_id, options, the_plan,
                    children, wall, supervisor.restarts)


def _span(indices: list[int]) -> str:
    return ", ".join(map(str, indices))


def _child_path() -> str:
    """The PYTHONPATH of a child started with ``exec``: the directory the launcher's own
    ``sitl`` and ``chaoslink`` come from first. A child runs ``python -P -m sitl.…``
    (-P: the working directory is not put first), so it runs the launcher's code, not
    that of a checkout it was started beside (a ``python -m`` child would otherwise
    take ``./chaoslink`` over the installed one)."""
    root = str(Path(__file__).resolve().parent.parent)
    return os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])


def agent_groups(the_plan: Plan, per_process: int) -> list[tuple[Slot, ...]]:
    """The vehicles whose agents share a process: consecutive runs of ``per_process``."""
    if per_process < 1:
        raise SwarmError(f"--agents-per-process {per_process}: must be at least 1")
    slots = the_plan.vehicles
    return [slots[k:k + per_process] for k in range(0, len(slots), per_process)]


def _forks(start_method: str, notice: Callable[[str], None] | None) -> bool:
    if start_method not in START_METHODS:
        raise SwarmError(f"--start-method {start_method}: one of {', '.join(START_METHODS)}")
    why = can_fork() if start_method == "fork" else None
    if why is not None and notice is not None:
        notice(f"children start as fresh interpreters (exec), not forked: {why}")
    return start_method == "fork" and why is None


def _warm_kernel(scenario) -> None:
    """Compile (or load from numba's cache) the steps every agent runs, once, here:
    N agents compiling at once on a small machine would each take the full time."""
    from chaoslink import kernel as K
    from chaoslink.simulate import prepare

    K.warm(prepare(scenario))


class _Supervisor:
    """Start the children, follow the medium's progress, stop everything on any failure
    (``respawn``: restart a dead agent process or emulator up to that many times each;
    never the plant, whose vehicles would be new ones)."""

    def __init__(self, children: list[Child], stall_timeout: float,
                 progress: Callable[[int, int], None] | None, respawn: int = 0,
                 notice: Callable[[str], None] | None = None, *, fork: bool = False) -> None:
        self.children, self.stall_timeout, self.progress = children, stall_timeout, progress
        self.fork = fork
        self.respawn, self.notice = respawn, notice or (lambda text: print(text,
                                                                           file=sys.stderr))
        self.restarts: list[dict] = []
        self.signalled: int | None = None
        self.buffer = b""
        self.last_tick, self.last_change = -1, time.monotonic()

    def run(self) -> None:
        previous = {sig: signal.signal(sig, self._on_signal) for sig in
                    (signal.SIGINT, signal.SIGTERM)}
        try:
            for child in self.children:
                self._start(child)
            self._wait()
        except BaseException:
            self._stop_all()
            raise
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            for child in self.children:  # the medium's progress pipe, ended or stopped
                pipe = getattr(child.process, "stdout", None)
                if pipe is not None and child.process.poll() is not None:
                    pipe.close()

    def _start(self, child: Child) -> None:
        medium, env = child.name == "medium", {PARENT_ENV: str(os.getpid())}
        child.start_method = "fork" if self.fork else "exec"
        if self.fork:  # sitl.spawn: seconds faster than a fresh interpreter
            child.process = Forked(child.argv, log=child.log, append=child.restarts > 0,
                                   pipe_stdout=medium, env=env)
        else:
            with open(child.log, "ab" if child.restarts else "wb") as log:
                child.process = subprocess.Popen(
                    child.argv, stdin=subprocess.DEVNULL,
                    stdout=subprocess.PIPE if medium else subprocess.DEVNULL, stderr=log,
                    start_new_session=True,  # no preexec_fn: we may have threads
                    env={**os.environ, "PYTHONUNBUFFERED": "1", **env,
                         "PYTHONPATH": _child_path()})
            if medium:
                os.set_blocking(child.process.stdout.fileno(), False)
        if medium:
            self.buffer = b""

    def _restart(self, child: Child, code: int) -> None:
        pid = child.process.pid
        child.restarts += 1
        self.restarts.append({"part": child.name, "pid": pid, "exit_code": code,
                              "period": self.last_tick, "wall_time": round(time.time(), 3)})
        self.notice(f"{child.name} (pid {pid}) exited with code {code} at period "
                    f"{self.last_tick}; restarted ({child.restarts} of {self.respawn}), it "
                    f"rejoins the running swarm. Its log: {child.log}")
        self._start(child)
        self.last_change = time.monotonic()

    def _named(self, name: str) -> Child | None:
        return next((c for c in self.children if c.name == name), None)

    def _on_signal(self, signum, _frame) -> None:
        self.signalled = signum

    def _wait(self) -> None:
        plant, medium = self._named("plant"), self._named("medium")  # no plant: all external
        agents = [c for c in self.children if c is not plant and c is not medium]
        while True:
            time.sleep(0.05)
            self._read_progress(medium)
            if self.signalled is not None:
                self._stop_all()
                name = signal.Signals(self.signalled).name
                raise SwarmInterrupted(f"stopped by {name}; every child was stopped "
                                       f"(logs in {medium.log.parent})", self.signalled)
            for child in self.children:
                code = child.code
                if code is None or child.finished:
                    continue
                if code == 0 and child is not plant:
                    child.finished = True
                    continue
                if child is not plant and child.restarts < self.respawn:
                    self._restart(child, code)
                    continue
                self._stop_all()
                raise SwarmError(f"{child.name} (pid {child.process.pid}) exited with code "
                                 f"{code} before the run ended; stopped the others. Its log: "
                                 f"{child.log}\n{_tail(child.log)}")
            if medium.finished and all(a.finished for a in agents):
                if plant is not None:
                    self._stop(plant)
                return
            if time.monotonic() - self.last_change > self.stall_timeout:
                self._stop_all()
                raise SwarmError(f"no progress for {self.stall_timeout:g} s (stuck at period "
                                 f"{self.last_tick}); stopped every child. See the logs in "
                                 f"{medium.log.parent}\n{_tail(medium.log)}")

    def _read_progress(self, medium: Child) -> None:
        try:
            chunk = medium.process.stdout.read() or b""
        except (BlockingIOError, ValueError):
            chunk = b""
        self.buffer += chunk
        *lines, self.buffer = self.buffer.split(b"\n")
        for line in lines:
            words = line.split()
            if len(words) == 3 and words[0] == b"progress":
                tick, total = int(words[1]), int(words[2])
                if tick != self.last_tick:
                    self.last_tick, self.last_change = tick, time.monotonic()
                if self.progress is not None:
                    self.progress(tick, total)

    def _stop(self, child: Child) -> None:
        if child.process is None or child.process.poll() is not None:
            return
        child.process.send_signal(signal.SIGTERM)
        try:
            child.process.wait(GRACE)
        except subprocess.TimeoutExpired:
            child.process.kill()
            child.process.wait()

    def _stop_all(self) -> None:
        alive = [c for c in self.children if c.process is not None and c.process.poll() is None]
        for child in alive:
            child.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + GRACE
        for child in alive:
            try:
                child.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.process.kill()
                child.process.wait()


class SwarmInterrupted(SwarmError):
    def __init__(self, message: str, signum: int) -> None:
        super().__init__(message)
        self.signum = signum


def _tail(path: Path, lines: int = 8) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join("    " + line for line in text[-lines:])


# --------------------------------------------------------------------------- the run directory


SPELL_GAP = 50      # periods: missed deadlines closer than this are one spell
MAX_SPELLS = 100    # the summary keeps the spells with the most missed deadlines


def missed_spells(agents: list[dict], period: float) -> tuple[list[dict], int]:
    """Missed deadlines grouped into spells: missed periods of any agent less than
    SPELL_GAP periods apart, each as its first and last swarm time, its count and the
    agents that missed. One stall of the emulator (or of the machine) misses the same
    periods of every agent; one agent's stall, its own alone. The MAX_SPELLS largest,
    in time order, and how many there were."""
    missed = sorted((k, i) for i, a in enumerate(agents) for k in a.get("missed_ticks", ()))
    spells: list[dict] = []
    for k, i in missed:
        if spells and k - spells[-1]["last"] < SPELL_GAP:
            spell = spells[-1]
            spell["last"], spell["missed"] = k, spell["missed"] + 1
            spell["agents"].add(i)
        else:
            spells.append({"first": k, "last": k, "missed": 1, "agents": {i}})
    kept = sorted(sorted(spells, key=lambda s: -s["missed"])[:MAX_SPELLS],
                  key=lambda s: s["first"])
    return [{"t": round(s["first"] * period, 6), "until": round(s["last"] * period, 6),
             "missed": s["missed"], "agents": sorted(s["agents"])} for s in kept], len(spells)


def process_stalls(agents: list[dict], channel: dict, plant: dict | None = None, *,
                   kept: bool = False) -> dict:
    """Each process's late and long wake-ups (chaoslink.transport.Stalls), by its name
    (``plant``, ``medium``, ``agent 3``, ``agent 4-7``): their counts and the longest of
    each, and (``kept``) the times of those kept, which the run's ``channel.json`` and
    (with ``--keep-parts``) its ``parts/plant.json`` and ``parts/agent-<i>.json`` hold.
    No period waits on the plant (an agent flies on the latest telemetry), but its CPU
    is the agents' and the emulator's too, and a late telemetry is a stale one."""
    named = [("plant", (plant or {}).get("stalls")), ("medium", channel.get("stalls"))]
    for a in agents:
        if a.get("stalls"):  # a process's first agent has them
            ids = a["stalls"]["agents"]
            named.append((f"agent {ids[0]}" + (f"-{ids[-1]}" if len(ids) > 1 else ""),
                          a["stalls"]))
    dropped = ("agents",) if kept else ("kept", "agents")
    return {name: {key: value for key, value in figures.items() if key not in dropped}
            for name, figures in named if figures}


def plant_stats(parts: Path) -> dict | None:
    """The plant's figures from a run's parts (``plant.json``), None where it wrote none
    (every vehicle external, or the plant killed outright)."""
    path = parts / "plant.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.exists() else None


def part_drops(agents: list[dict], plant: dict | None) -> dict:
    """What the plant's and the agents' links dropped, by reason (the emulator's are
    ``swarm.drops``): the plant's per vehicle it hosts, each agent's per link (a
    restarted one: since its restart), and each agent process's shared chaos link (a
    frame it could hand to none of its agents)."""
    return {"plant": (plant or {}).get("drops", {}),
            "agents": [a.get("drops", {}) for a in agents],
            "agent_processes": [a["shared_medium"] for a in agents if "shared_medium" in a]}


def realtime_figures(agents: list[dict], channel: dict, period: float,
                     plant: dict | None = None) -> dict:
    """Latency agent → medium → agent over every period of every agent, and deadlines
    (and when they were missed: :func:`missed_spells`)."""
    import numpy as np

    latency = np.concatenate([np.asarray(a["latency_s"], dtype=float) for a in agents]) \
        if agents else np.zeros(0)
    ms = (lambda q: round(float(np.percentile(latency, q)) * 1e3, 3)) if latency.size else \
        (lambda q: None)
    return {"latency_ms_p50": ms(50), "latency_ms_p90": ms(90), "latency_ms_p99": ms(99),
            "latency_ms_max": ms(100),
            "replies": int(latency.size), "periods": sum(a["periods"] for a in agents),
            "missed_deadlines": sum(a["missed"] for a in agents),
            # of them, r missing for longer than exchange.HOLD_TIME: run without r
            "periods_without_r": sum(a.get("unheld", 0) for a in agents),
            "overruns": sum(a["overruns"] for a in agents),
            **dict(zip(("missed_spells", "missed_spell_count"), missed_spells(agents, period))),
            "stalls": process_stalls(agents, channel, plant),
            "late_samples": channel.get("late_samples", 0),
            "held_periods": channel.get("held_periods", 0),
            "skipped_periods": channel.get("skipped_periods", 0)}


def _salvage(scenario, scenario_arg: str, overrides: dict, out: Path, recording_id: str,
             options: Options, wall: float) -> Path | None:
    """A run that did not finish: its parts merged as they are into one recording (the
    property ``complete`` is false if they do not line up), parts and tlogs kept."""
    from chaoslink import __version__
    from chaoslink.recording import RunInfo, merge_parts
    from chaoslink.scenario import source_text

    parts = sorted((out / "parts").glob("*.rrd"))
    if not parts:
        return None
    rrd = out / f"{scenario.name}.rrd"
    clock = "realtime" if options.realtime else "lockstep"
    try:
        merge_parts(rrd, recording_id, scenario, parts,
                    RunInfo(scenario.name, source_text(scenario_arg), overrides, clock,
                            __version__, wall), partial=True, clock=clock,
                    personality=options.personality, backend="swarm")
    except Exception:  # noqa: BLE001  the parts stay where they are, the error is the run's
        return None
    return rrd


def _collect(scenario, scenario_arg: str, overrides: dict, out: Path, recording_id: str,
             options: Options, the_plan: Plan, children: list[Child], wall: float,
             restarts: list[dict] | None = None) -> Result:
    from chaoslink import __version__
    from chaoslink.recording import RunInfo, merge_parts
    from chaoslink.runs import SUMMARY, summary_from_recording
    from chaoslink.scenario import source_text

    rrd = out / f"{scenario.name}.rrd"
    clock = "realtime" if options.realtime else "lockstep"
    info = RunInfo(scenario.name, source_text(scenario_arg), overrides, clock, __version__,
                   wall)
    parts = sorted((out / "parts").glob("*.rrd"))
    channel = json.loads((out / "channel.json").read_text(encoding="utf-8"))
    # a restarted process, or an emulator that skipped periods it fell behind on, leaves
    # spans some signal has no samples for
    gaps = bool(restarts) or channel.get("skipped_periods", 0) > 0
    unreadable = merge_parts(rrd, recording_id, scenario, parts, info, clock=clock,
                             personality=options.personality, backend="swarm", gaps=gaps)
    if unreadable:
        raise SwarmError(f"recording parts could not be read: {', '.join(unreadable)}")
    summary = summary_from_recording(rrd)
    summary["swarm"] = {
        "clock": clock, "time_scale": options.time_scale if options.realtime else None,
        # real time: the rates asked for, Hz (lockstep: every period's)
        "telemetry_rate": options.telemetry_rate if options.realtime else None,
        "position_rate": options.position_rate if options.realtime else None,
        "setpoint_rate": options.setpoint_rate if options.realtime else None,
        "personality": options.personality, "wall_time": round(wall, 3),
        "periods": channel.get("ticks"), "faults": channel.get("faults"),
        "links": channel.get("links"), "drops": channel.get("drops"),
        "vehicles": [{"index": s.index, "sysid": s.sysid, "port": s.port} if not s.external
                     else {"index": s.index, "sysid": s.sysid, "agent_link": s.agent_link,
                           "medium_link": s.medium_link} for s in the_plan.vehicles],
        "medium_port": the_plan.medium_port,
        "agent_processes": len(agent_groups(the_plan, options.agents_per_process)),
        "start_method": sorted({c.start_method for c in children}),
        "tlogs": sorted(p.name for p in out.glob("*.tlog")),
        "restarts": restarts or [], "gaps": summary.pop("gaps", []),
    }
    agents = [json.loads(p.read_text(encoding="utf-8"))
              for p in sorted((out / "parts").glob("agent-*.json"),
                              key=lambda p: int(p.stem.split("-")[1]))]
    summary["swarm"]["safety"] = [a.get("safety", {}) for a in agents]  # interventions
    summary["swarm"]["failsafe"] = [  # per agent (a restarted one: since its restart)
        {key: a.get(key, 0) for key in ("holds", "mode_losses", "vehicle_link_losses",
                                        "vehicle_reboots")}
        for a in agents]
    plant = plant_stats(out / "parts")
    summary["swarm"]["part_drops"] = part_drops(agents, plant)
    if options.realtime:
        summary["swarm"]["realtime"] = realtime_figures(
            agents, channel, summary["exchange_period"], plant)
    (out / SUMMARY).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    if not options.keep_parts:
        shutil.rmtree(out / "parts", ignore_errors=True)
    return Result(out, rrd, summary, wall, the_plan, children)
