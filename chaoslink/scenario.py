"""Scenarios: frozen, validated dataclasses loaded from versioned TOML files.

A scenario file is a TOML document with ``version = 1`` and the tables
``[oscillator]``, ``[estimator]``, ``[channel]``, ``[[obstacles]]``, ``[agents]``,
``[motion]`` (omit it for fixed nodes) and ``[detector]``; the README lists every
key. Built-in scenarios ship as package data (``chaoslink/scenarios/*.toml``) and
are loaded by name. Every error names the file, the key and the fix.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .channel import Channel
from .errors import ScenarioError
from .estimator import Estimator
from .formation import Formation
from .geometry import Obstacles
from .motion import Leader, Motion, RangeSensor
from .oscillators import OSCILLATORS, Oscillator, Rossler
from .safety import Safety
from .topology import Detector
from .tracks import Ellipse, Tracks
from .wire import Site

SCHEMA_VERSION = 1
Coupling = Literal["continuous", "sampled"]


@dataclass(frozen=True)
class Agents:
    """Initial conditions and formation slots of the N platforms.

    ``x0`` is ``"attractor"`` (each agent at a random point of one uncoupled
    orbit: wide, unrelated phases), ``"near"`` (a common attractor point plus
    seeded normal noise of std ``x0_spread``) or an explicit (N, dim) list.
    ``m0``/``n0`` are the estimator's initial averages, a scalar or one per agent:
    m0/n0 is the prior guess of σ and n0 its weight.
    """

    positions: tuple[tuple[float, float], ...]
    velocities: tuple[tuple[float, float], ...] | None = None
    offsets: tuple[tuple[float, float], ...] | None = None
    jitter: float = 0.0
    x0: str | tuple[tuple[float, ...], ...] = "attractor"
    x0_spread: float = 0.1
    m0: float | tuple[float, ...] = 0.0
    n0: float | tuple[float, ...] = 1e-3

    def __post_init__(self) -> None:
        p = _points("positions", self.positions)
        if len(p) < 2:
            raise ScenarioError("a swarm needs at least 2 agents", key="positions",
                                fix="list one [y, z] position per agent")
        for name in ("velocities", "offsets"):
            value = getattr(self, name)
            if value is not None and _points(name, value).shape != p.shape:
                raise ScenarioError(f"needs one [y, z] pair per agent ({len(p)})", key=name,
                                    fix=f"give {len(p)} pairs or omit {name}")
        if not (math.isfinite(self.jitter) and self.jitter >= 0):
            raise ScenarioError(f"must be >= 0, got {self.jitter!r}", key="jitter",
                                fix="the half-width of the seeded uniform position jitter")
        if isinstance(self.x0, str) and self.x0 not in ("attractor", "near"):
            raise ScenarioError(f"unknown initial state {self.x0!r}", key="x0",
                                fix='use "attractor", "near" or an explicit list of states')
        if not (math.isfinite(self.x0_spread) and self.x0_spread >= 0):
            raise ScenarioError(f"must be >= 0, got {self.x0_spread!r}", key="x0_spread",
                                fix="the std of the initial-state noise around a common point")
        for name in ("m0", "n0"):
            _per_agent(name, getattr(self, name), len(p))
        if np.any(self.initial_n() <= 0):
            raise ScenarioError("must be > 0 (n is the average of r², and σ = m/n)", key="n0",
                                fix="use a small positive value such as 1e-3, or a larger "
                                    "one to give the prior m0/n0 more weight")

    @property
    def count(self) -> int:
        return len(self.positions)

    def initial_m(self) -> np.ndarray:
        return _per_agent("m0", self.m0, self.count)

    def initial_n(self) -> np.ndarray:
        return _per_agent("n0", self.n0, self.count)


def _per_agent(name: str, value: float | tuple[float, ...], count: int) -> np.ndarray:
    values = np.asarray(value, dtype=float)
    if values.ndim == 0:
        values = np.full(count, float(values))
    if values.shape != (count,) or not np.all(np.isfinite(values)):
        raise ScenarioError(f"must be a finite number or one per agent ({count})", key=name,
                            fix=f"give a scalar or {count} numbers")
    return values


def _points(name: str, value: Any) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2 or not np.all(np.isfinite(arr)):
        raise ScenarioError("must be a list of [y, z] pairs of finite numbers", key=name,
                            fix=f"e.g. {name} = [[0, 0], [10, 0]]")
    return arr


@dataclass(frozen=True)
class Identification:
    """Every agent also broadcasts σ_i, so that (with three agents) each rebuilds
    every link Â_ij and distance d̂_ij. A link under ``blocked_fraction`` of an
    endpoint's total gain is reported blocked."""

    blocked_fraction: float = 0.05

    def __post_init__(self) -> None:
        if not 0 < self.blocked_fraction < 1:
            raise ScenarioError(f"must be in (0, 1), got {self.blocked_fraction!r}",
                                key="blocked_fraction", fix="e.g. 0.05")


SITL = "sitl"


@dataclass(frozen=True)
class VehicleLink:
    """How ``chaoslink swarm`` reaches one vehicle: ``"sitl"`` (its own plant simulates
    it) or connection strings, the agent's and the channel emulator's (the same one, or
    each its own way in, e.g. two outputs of a router)."""

    agent: str = SITL
    medium: str = SITL

    @property
    def sitl(self) -> bool:
        return self.agent == SITL


@dataclass(frozen=True)
class Swarm:
    """``[swarm]``: which vehicles are the swarm's own SITL plants and which are reached
    by connection string (a hybrid swarm; ``chaoslink swarm`` needs ``--realtime``)."""

    vehicles: tuple[VehicleLink, ...] = ()

    @property
    def external(self) -> list[int]:
        return [i for i, link in enumerate(self.vehicles) if not link.sitl]


def _connection(key: str, text: Any) -> str:
    """A connection string's shape (the transport parses it fully; the core opens none)."""
    if not isinstance(text, str) or not (text == SITL or text.startswith(("/dev/", "COM"))
                                         or text.split(":", 1)[0] in ("udpin", "udpout", "tcp")):
        raise ScenarioError(f"bad vehicle link {text!r}", key=key,
                            fix='"sitl", udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT or '
                                "/dev/ttyUSB0,BAUD")
    return text


def _swarm_from_table(value: Any) -> Swarm:
    table = _table("swarm", value)
    unknown = set(table) - {"vehicles"}
    if unknown:
        raise ScenarioError("unknown key", key=min(unknown), fix="known keys here: vehicles")
    entries = table.get("vehicles", [])
    if not isinstance(entries, list):
        raise ScenarioError("must be a list, one entry per vehicle", key="vehicles",
                            fix='vehicles = ["sitl", "sitl", "udpout:192.168.1.12:14550"]')
    links = []
    for i, entry in enumerate(entries):
        key = f"vehicles[{i}]"
        if isinstance(entry, dict):
            if set(entry) != {"agent", "medium"}:
                raise ScenarioError("a table needs exactly agent and medium", key=key,
                                    fix='{ agent = "udpout:...", medium = "udpout:..." }')
            link = VehicleLink(_connection(key, entry["agent"]), _connection(key, entry["medium"]))
            if link.sitl != (link.medium == SITL):
                raise ScenarioError("sitl for one side only", key=key,
                                    fix='"sitl" alone, or two connection strings')
        else:
            text = _connection(key, entry)
            link = VehicleLink(text, text)
        links.append(link)
    return Swarm(tuple(links))


@dataclass(frozen=True)
class Scenario:
    """Everything a run needs; validated when built (also by ``dataclasses.replace``)."""

    name: str
    agents: Agents
    duration: float = 100.0
    dt: float = 0.01
    seed: int = 0
    coupling: Coupling = "continuous"
    exchange_period: float | None = None
    record_interval: float = 0.1
    description: str = ""
    version: int = SCHEMA_VERSION
    workspace: tuple[float, float, float, float] | None = None
    oscillator: Oscillator = field(default_factory=Rossler)
    estimator: Estimator = field(default_factory=Estimator)
    channel: Channel = field(default_factory=Channel)
    obstacles: Obstacles = field(default_factory=Obstacles)
    motion: Motion | Tracks | Formation | None = None
    identification: Identification | None = None
    detector: Detector = field(default_factory=Detector)
    site: Site | None = None  # where the workspace is on Earth (wire.Site's defaults)
    safety: Safety | None = None  # what an agent may command a vehicle (safety.Safety)
    swarm: Swarm | None = None  # how chaoslink swarm reaches each vehicle (hybrid swarms)

    def __post_init__(self) -> None:
        if self.version != SCHEMA_VERSION:
            raise ScenarioError(f"unsupported scenario version {self.version!r}", key="version",
                                fix=f"this chaoslink reads version = {SCHEMA_VERSION}")
        if not (isinstance(self.seed, int) and 0 <= self.seed < 2**63):
            raise ScenarioError(f"must be a non-negative integer, got {self.seed!r}", key="seed",
                                fix="use e.g. seed = 1")
        for key in ("duration", "dt", "exchange_period", "record_interval"):
            value = getattr(self, key)
            if key == "exchange_period" and value is None:
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ScenarioError(f"must be a positive number, got {value!r}", key=key,
                                    fix=f"set {key} > 0")
        if self.dt > 0.1:
            raise ScenarioError(f"dt = {self.dt} is too coarse for the oscillators", key="dt",
                                fix="use dt <= 0.1 (0.01 is the default)")
        if self.coupling not in ("continuous", "sampled"):
            raise ScenarioError(f"unknown coupling {self.coupling!r}", key="coupling",
                                fix='use "continuous" or "sampled"')
        self.steps("duration", self.duration)
        base = ("exchange_period", self.exchange_steps) if self.coupling == "sampled" \
            else ("dt", 1)
        self.steps("record_interval", self.record_interval, unit=base)
        if self.coupling == "sampled":
            self.steps("duration", self.duration, unit=base)
        if isinstance(self.motion, (Tracks, Formation)):
            count = len(self.motion.tracks) if isinstance(self.motion, Tracks) \
                else self.motion.n_agents
            if count != self.agents.count:
                raise ScenarioError(f"{self.motion.kind} motion describes {count} agents, "
                                    f"[agents] has {self.agents.count}", key="motion",
                                    fix="give one track / drag entry per agent")
        if isinstance(self.motion, Formation) and self.agents.count != 3:
            raise ScenarioError("the formation law needs exactly three agents (it uses the "
                                "three-node reconstruction of A)", key="motion.kind",
                                fix="use three agents")
        if isinstance(self.motion, Motion):
            self.steps("motion.sensor.period", self.motion.sensor.period, unit=base)
            if self.motion.leader.array()[0, 0] > 0:
                raise ScenarioError("the first waypoint must be at t <= 0",
                                    key="motion.leader.waypoints",
                                    fix="start the leader's path at t = 0")
        if self.channel.noise_std > 0:
            self.steps("channel.noise_period", self.channel.noise_period, unit=base)
        if not isinstance(self.agents.x0, str):
            x0 = np.asarray(self.agents.x0, dtype=float)
            if x0.shape != (self.agents.count, self.oscillator.dim) or not np.all(np.isfinite(x0)):
                raise ScenarioError(
                    f"needs {self.agents.count} finite states of dimension {self.oscillator.dim}",
                    key="agents.x0", fix="give one state per agent, or x0 = \"attractor\"")
        if self.swarm is not None and self.swarm.vehicles and \
                len(self.swarm.vehicles) != self.agents.count:
            raise ScenarioError(f"{len(self.swarm.vehicles)} vehicle links for "
                                f"{self.agents.count} agents", key="swarm.vehicles",
                                fix='one entry per agent, "sitl" for the simulated ones')
        if self.workspace is not None:
            ws = np.asarray(self.workspace, dtype=float)
            if ws.shape != (4,) or not (ws[0] < ws[2] and ws[1] < ws[3]):
                raise ScenarioError("must be [ymin, zmin, ymax, zmax]", key="workspace",
                                    fix="e.g. workspace = [0, 0, 100, 100]")

    def steps(self, key: str, period: float, *, unit: tuple[str, int] = ("dt", 1)) -> int:
        """``period`` as a whole number of steps, a multiple of ``unit``; else a ScenarioError."""
        count = period / self.dt
        whole = int(round(count))
        if whole < 1 or abs(count - whole) > 1e-9 * max(1.0, count) or whole % unit[1]:
            raise ScenarioError(f"{period} is not a whole multiple of {unit[0]} "
                                f"({unit[1] * self.dt:g})", key=key,
                                fix=f"choose {key} = k × {unit[1] * self.dt:g} for an integer k")
        return whole

    @property
    def n_agents(self) -> int:
        return self.agents.count

    @property
    def exchange_steps(self) -> int:
        """Steps per exchange in sampled mode (one step if no period is set); 0 if continuous."""
        if self.coupling != "sampled":
            return 0
        if self.exchange_period is None:
            return 1
        return self.steps("exchange_period", self.exchange_period)


# --------------------------------------------------------------------------- loading


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with chaoslink."""
    folder = resources.files("chaoslink") / "scenarios"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def load(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, or a scenario TOML file by path."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix == ".toml" or path.exists() or "/" in text:
        if not path.is_file():
            raise ScenarioError(f"no such scenario file: {text}",
                                fix="check the path, or use a built-in name: "
                                    + ", ".join(builtin_names()))
        return loads(path.read_text(encoding="utf-8"), source=str(path))
    names = builtin_names()
    if text not in names:
        close = difflib.get_close_matches(text, names, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise ScenarioError(f"unknown scenario {text!r}",
                            fix=f"{hint}built-in scenarios: {', '.join(names)}; "
                                "or give the path to a .toml file")
    resource = resources.files("chaoslink") / "scenarios" / f"{text}.toml"
    return loads(resource.read_text(encoding="utf-8"), source=f"<built-in {text}.toml>")


def loads(document: str, *, source: str = "<string>") -> Scenario:
    """Parse and validate a scenario TOML document."""
    try:
        table = tomllib.loads(document)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"not valid TOML: {exc}", source=source,
                            fix="check the syntax at the reported line") from None
    try:
        return _scenario_from_table(table)
    except ScenarioError as exc:
        raise exc.located(source=source) from None


def _scenario_from_table(table: dict[str, Any]) -> Scenario:
    table = dict(table)
    if "version" not in table:
        raise ScenarioError("missing", key="version",
                            fix=f"add version = {SCHEMA_VERSION} at the top of the file")
    special = {
        "oscillator": _oscillator_from_table,
        "obstacles": _obstacles_from_list,
        "motion": _motion_from_table,
        "identification": lambda value: _build(Identification, value),
        "agents": lambda value: _build(Agents, value),
        "estimator": lambda value: _build(Estimator, value),
        "channel": lambda value: _build(Channel, value),
        "detector": lambda value: _build(Detector, value),
        "site": lambda value: _build(Site, value),
        "safety": lambda value: _build(Safety, value),
        "swarm": _swarm_from_table,
    }
    kwargs: dict[str, Any] = {}
    for key, builder in special.items():
        if key in table:
            value = table.pop(key)
            if key == "agents" and isinstance(kwargs.get("motion"), Tracks) \
                    and isinstance(value, dict) and "positions" not in value:
                value = {**value, "positions": _track_starts(kwargs["motion"])}
            try:
                kwargs[key] = builder(value)
            except ScenarioError as exc:
                raise exc.located(prefix=key) from None
    if "agents" not in kwargs:
        raise ScenarioError("missing table [agents]", key="agents",
                            fix="add [agents] with positions = [[y, z], ...]")
    return _build(Scenario, table, preset=kwargs)


def _track_starts(tracks: Tracks) -> list[list[float]]:
    from .tracks import positions

    return positions(0.0, tracks.table())[0].tolist()


def _motion_from_table(value: Any) -> Motion | Tracks | Formation:
    table = dict(_table("motion", value))
    kind = table.pop("kind", "leader")
    if kind == "leader":
        return _build(Motion, table, nested={"leader": Leader, "sensor": RangeSensor})
    if kind == "tracks":
        entries = table.pop("tracks", None)
        if table or not isinstance(entries, list):
            raise ScenarioError("tracks motion takes only [[motion.tracks]] tables", key="tracks",
                                fix="one [[motion.tracks]] with center, axes, speed per agent")
        built = []
        for index, entry in enumerate(entries):
            try:
                built.append(_build(Ellipse, entry))
            except ScenarioError as exc:
                raise exc.located(prefix=f"tracks[{index}]") from None
        return Tracks(tuple(built))
    if kind == "formation":
        return _build(Formation, table)
    raise ScenarioError(f"unknown motion kind {kind!r}", key="kind",
                        fix='use "leader", "tracks" or "formation"')


def _oscillator_from_table(value: Any) -> Oscillator:
    table = dict(_table("oscillator", value))
    kind = table.pop("kind", "rossler")
    if kind not in OSCILLATORS:
        raise ScenarioError(f"unknown oscillator {kind!r}", key="kind",
                            fix=f"use one of {', '.join(OSCILLATORS)}")
    return _build(OSCILLATORS[kind], table)


def _obstacles_from_list(value: Any) -> Obstacles:
    if not isinstance(value, list):
        raise ScenarioError("must be an array of tables", fix="write each obstacle as "
                            "[[obstacles]] with vertices = [[y, z], ...]")
    polygons = []
    for index, entry in enumerate(value):
        entry = _table(f"[{index}]", entry)
        unknown = set(entry) - {"vertices", "name"}
        if unknown or "vertices" not in entry:
            raise ScenarioError("each obstacle needs exactly 'vertices' (and optional 'name')",
                                key=f"[{index}]", fix="vertices = [[y0, z0], [y1, z1], ...]")
        polygons.append(entry["vertices"])
    try:
        return Obstacles(tuple(polygons))
    except ScenarioError as exc:
        raise ScenarioError(exc.message, key=exc.key.removeprefix("obstacles"), fix=exc.fix) from None
    except (TypeError, ValueError):
        raise ScenarioError("vertices must be numbers", fix="vertices = [[y0, z0], ...]") from None


def _table(key: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ScenarioError(f"must be a table, got {type(value).__name__}", key=key,
                            fix=f"write it as [{key}] with key = value lines")
    return value


def _build(cls: type, value: Any, *, nested: dict[str, type] | None = None,
           preset: dict[str, Any] | None = None) -> Any:
    """Construct dataclass ``cls`` from a TOML table, converting and checking each key."""
    table = _table(cls.__name__.lower(), value)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    kwargs = dict(preset or {})
    for key, raw in table.items():
        if key not in names or key in kwargs:
            close = difflib.get_close_matches(key, names, n=1)
            raise ScenarioError("unknown key", key=key,
                                fix=(f"did you mean {close[0]!r}?" if close else
                                     f"known keys here: {', '.join(names)}"))
        if nested and key in nested:
            try:
                kwargs[key] = _build(nested[key], raw)
            except ScenarioError as exc:
                raise exc.located(prefix=key) from None
        else:
            kwargs[key] = _convert(key, raw, hints[key])
    required = [f.name for f in dataclasses.fields(cls) if f.init
                and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    for name in required:
        if name not in kwargs:
            raise ScenarioError("missing", key=name, fix=f"add {name} = ... to this table")
    return cls(**kwargs)


def _convert(key: str, raw: Any, hint: Any) -> Any:
    """Check ``raw`` (a TOML value) against the annotation and normalise it."""
    origin = typing.get_origin(hint)
    options = typing.get_args(hint) if origin in (typing.Union, _UnionType) else (hint,)
    for option in options:
        converted = _try_convert(raw, option)
        if converted is not _FAIL:
            return converted
    wanted = " or ".join(_describe(o) for o in options if o is not type(None))
    raise ScenarioError(f"must be {wanted}, got {raw!r}", key=key,
                        fix=f"write {key} as {wanted}")


_FAIL = object()
_UnionType = type(int | str)


def _try_convert(raw: Any, hint: Any) -> Any:
    origin = typing.get_origin(hint)
    if hint is float:
        return float(raw) if isinstance(raw, (int, float)) and not isinstance(raw, bool) else _FAIL
    if hint is int:
        return raw if isinstance(raw, int) and not isinstance(raw, bool) else _FAIL
    if hint is bool:
        return raw if isinstance(raw, bool) else _FAIL
    if hint is str:
        return raw if isinstance(raw, str) else _FAIL
    if origin is Literal:
        return raw if raw in typing.get_args(hint) else _FAIL
    if origin is tuple:
        if not isinstance(raw, list):
            return _FAIL
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            items = [_try_convert(item, args[0]) for item in raw]
        elif len(args) == len(raw):
            items = [_try_convert(item, a) for item, a in zip(raw, args)]
        else:
            return _FAIL
        return _FAIL if any(item is _FAIL for item in items) else tuple(items)
    return _FAIL


def _describe(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(hint))
    if origin is tuple:
        args = typing.get_args(hint)
        inner = _describe(args[0])
        return f"a list of {inner}" if len(args) == 2 and args[1] is Ellipsis else \
            f"a list of {len(args)} numbers"
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(
        hint, str(hint))


def with_overrides(scenario: Scenario, *, seed: int | None = None, duration: float | None = None,
                   dt: float | None = None, exchange_period: float | None = None,
                   coupling: Coupling | None = None,
                   record_interval: float | None = None) -> Scenario:
    """The scenario with command-line overrides applied (and validated again).

    Giving an exchange period selects sampled coupling unless ``coupling`` says otherwise.
    """
    changes: dict[str, Any] = {}
    for key, value in (("seed", seed), ("duration", duration), ("dt", dt),
                       ("exchange_period", exchange_period), ("coupling", coupling),
                       ("record_interval", record_interval)):
        if value is not None:
            changes[key] = value
    if exchange_period is not None and coupling is None:
        changes["coupling"] = "sampled"
    return dataclasses.replace(scenario, **changes) if changes else scenario


def source_text(name_or_path: str) -> str:
    """The TOML text of a scenario file or of a built-in scenario (recorded with each run)."""
    from importlib import resources

    path = Path(name_or_path)
    if path.is_file():
        return path.read_text(encoding="utf-8")
    return (resources.files("chaoslink") / "scenarios" / f"{name_or_path}.toml").read_text(
        encoding="utf-8")
