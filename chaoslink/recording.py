"""The Rerun recording of a run: entity layout, default blueprint, writing and reading back.

The layout is a contract (tests and tools read it):

    world/obstacles                 LineStrips2D, static: obstacle outlines
    world/vehicles                  Points2D: every vehicle's position (labels static)
    world/leader                    Points2D: the virtual leader c(t)
    world/links                     LineStrips2D: every pair, green clear, red blocked,
                                    grey out of range
    vehicles/<i>/oscillator/x<k>    Scalars: oscillator state
    vehicles/<i>/sigma              Scalars: the agent's σ_i
    vehicles/<i>/sigma_true         Scalars: 1/Σ_j A_ij (absent while isolated)
    vehicles/<i>/rho                Scalars: ρ_i = H(x_i)/r_i (0 while isolated)
    vehicles/<i>/neighbours         Scalars: true neighbour count
    vehicles/<i>/position/y, z      Scalars: the position at full precision
    adjacency/<i>-<j>/true          Scalars: the true gain A_ij
    adjacency/<i>-<j>/estimate      Scalars: Â_ij from the broadcast σ (three agents)
    adjacency/<i>-<j>/distance      Scalars: d̂_ij (absent while reported blocked)
    adjacency/<i>-<j>/distance_true Scalars: d_ij
    sync/error                      Scalars: relative sync error of the whole swarm
    events                          TextLog: detected link events
    __properties/chaoslink          run identity: scenario text, overrides, seed, ...

A swarm's processes write compact parts instead (``raw/agent/<i>``, ``raw/agents/<i>``
for a process of several agents, ``raw/plant``, ``raw/external``, ``channel/raw/...``:
:class:`Part`), which :func:`_columns` reads as
the layout and :func:`merge_parts` writes out as it.

Timeline ``sim_time`` is a duration timeline (1 simulation unit = 1 s), written in
whole nanoseconds. Data is logged in column batches (``send_columns``) after the
run; nothing is logged from inside the dynamics.
"""

from __future__ import annotations

import collections
import json
import math
import time
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from .channel import true_sigma
from .errors import RecordingError
from .metrics import Samples, attractor_scale, group_error
from .topology import estimated_distances, three_node_adjacency

APPLICATION_ID = "chaoslink"
TIMELINE = "sim_time"
PROPERTY = "chaoslink"
CLEAR, BLOCKED, FAR = (60, 200, 90, 255), (220, 60, 60, 140), (150, 150, 150, 60)


@dataclass(frozen=True)
class RunInfo:
    """What identifies a run inside its recording."""

    scenario_name: str
    scenario_text: str
    overrides: dict
    mode: str
    version: str
    wall_time: float = 0.0


def _times(t: np.ndarray) -> rr.TimeColumn:
    return _ns_column(np.rint(np.asarray(t) * 1e9).astype(np.int64))


def _ns_column(ns: np.ndarray) -> rr.TimeColumn:
    return rr.TimeColumn(TIMELINE, duration=np.asarray(ns, dtype=np.int64)
                         .astype("timedelta64[ns]"))


def _scalars(rec: rr.RecordingStream, path: str, t: np.ndarray, values: np.ndarray) -> None:
    rec.send_columns(path, indexes=[_times(t)],
                     columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))


def blueprint(n_agents: int, sigma_scale: float | None = None,
              identification: bool = False) -> rrb.Blueprint:
    """Map on the left; x1, σ vs true σ, ρ and the event log on the right.

    ρ = H/r is huge near the zero crossings of r, so its plot is clipped to
    [0, 3·``sigma_scale``] (the largest true σ of the run) when that is known.
    """
    agents = range(n_agents)
    sigma = [f"/vehicles/{i}/sigma" for i in agents] + [f"/vehicles/{i}/sigma_true" for i in agents]
    return rrb.Blueprint(
        rrb.Horizontal(
            # the view sits above /world, whose static transform flips y: the map is y-up
            rrb.Spatial2DView(origin="/", contents="/world/**", name="map"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/vehicles", name="oscillators x1",
                                   contents=[f"/vehicles/{i}/oscillator/x1" for i in agents]),
                rrb.TimeSeriesView(origin="/vehicles", name="σ vs true σ", contents=sigma),
                rrb.TimeSeriesView(origin="/vehicles", name="ρ = H/r",
                                   contents=[f"/vehicles/{i}/rho" for i in agents],
                                   axis_y=rrb.ScalarAxis(range=(0.0, 3.0 * sigma_scale))
                                   if sigma_scale else None),
                *([rrb.TimeSeriesView(origin="/adjacency", name="Â (estimate) vs A (true)",
                                      contents="/adjacency/**")] if identification else []),
                rrb.TextLogView(origin="/events", name="events"),
            ),
            column_shares=[1, 1],
        ),
        collapse_panels=True,
    )


def write(path: Path, trace: Any, summary: dict, info: RunInfo) -> str:
    """Write ``trace`` (a :class:`chaoslink.simulate.Trace`) to ``path``; returns the
    recording id."""
    recording_id = str(uuid.uuid4())
    rec = open_run(path, recording_id, trace.scenario, trace.sigma_true, info,
                   backend=trace.backend)
    sc = trace.scenario
    static_world(rec, sc)
    t = trace.t
    plant_columns(rec, t, trace.p, trace.leader)
    channel_columns(rec, t, trace.p, trace.gains)
    for i in range(sc.n_agents):
        agent_columns(rec, i, t, trace.x[:, i], trace.sigma[:, i], trace.rho[:, i])
    derived_columns(rec, sc, t, trace.x, trace.sigma, trace.p)
    _events(rec, summary["events"])
    rec.flush()
    rec.disconnect()
    return recording_id


def open_run(path: Path, recording_id: str, scenario: Any, sigma_true: np.ndarray,
             info: RunInfo, **extra: Any) -> rr.RecordingStream:
    """The run's recording stream, saving to ``path`` with blueprint, name and properties."""
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id, send_properties=True)
    finite = np.isfinite(sigma_true)
    scale = float(sigma_true[finite].max()) if finite.any() else None
    ident = scenario.identification is not None and scenario.n_agents == 3
    rec.save(str(path), default_blueprint=blueprint(scenario.n_agents, scale, ident))
    rec.send_recording_name(f"{info.scenario_name} seed {scenario.seed}")
    rec.send_property(PROPERTY, rr.AnyValues(
        scenario=info.scenario_name, scenario_toml=info.scenario_text,
        overrides=json.dumps(info.overrides, sort_keys=True), mode=info.mode,
        version=info.version, seed=scenario.seed, dt=scenario.dt,
        duration=scenario.duration, record_interval=scenario.record_interval,
        wall_time=info.wall_time, **extra))
    return rec


def static_world(rec: rr.RecordingStream, sc: Any) -> None:
    """What does not change: the y-up transform, obstacle outlines, vehicle labels."""
    rec.log("world", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)  # y up on screen
    strips = [np.vstack([poly, poly[:1]]) for poly in sc.obstacles.polygons]
    if strips:
        rec.log("world/obstacles", rr.LineStrips2D(strips, colors=[(160, 160, 160)],
                                                   radii=rr.Radius.ui_points(2.0)), static=True)
    count = sc.n_agents
    rec.log("world/vehicles", rr.Points2D.from_fields(
        labels=[str(i) for i in range(count)], radii=[rr.Radius.ui_points(5.0)] * count,
        colors=[_colour(i) for i in range(count)], show_labels=True), static=True)
    if getattr(sc.motion, "kind", None) == "leader":
        rec.log("world/leader", rr.Points2D.from_fields(
            colors=[(240, 200, 40)], radii=[rr.Radius.ui_points(4.0)], labels=["leader"]),
            static=True)
    rec.log("world/links", rr.LineStrips2D.from_fields(radii=rr.Radius.ui_points(1.0)),
            static=True)


def plant_columns(rec: rr.RecordingStream, t: np.ndarray, p: np.ndarray,
                  leader: np.ndarray | None) -> None:
    """Where the vehicles are (T, N, 2) and the virtual leader (T, 2) (a swarm's plant
    writes a compact part instead: :class:`PlantPart`)."""
    count = p.shape[1]
    rec.send_columns("world/vehicles", indexes=[_times(t)],
                     columns=rr.Points2D.columns(positions=p.reshape(-1, 2))
                     .partition([count] * len(t)))
    if leader is not None:
        _leader_columns(rec, t, leader)
    for i in range(count):
        _scalars(rec, f"vehicles/{i}/position/y", t, p[:, i, 0])
        _scalars(rec, f"vehicles/{i}/position/z", t, p[:, i, 1])


def _leader_columns(rec: rr.RecordingStream, t: np.ndarray, leader: np.ndarray) -> None:
    rec.send_columns("world/leader", indexes=[_times(t)],
                     columns=rr.Points2D.columns(positions=leader))


def channel_columns(rec: rr.RecordingStream, t: np.ndarray, p: np.ndarray,
                    gains: np.ndarray) -> None:
    """The true channel (T, N, N) and the links on the map: the medium's share."""
    count = gains.shape[1]
    i, j = np.triu_indices(count, k=1)
    segments = np.stack([p[:, i], p[:, j]], axis=2)  # (T, P, 2, 2)
    linked = gains[:, i, j] > 0
    colours = np.where(linked[..., None], np.array(CLEAR), np.array(BLOCKED)).astype(np.uint8)
    rec.send_columns("world/links", indexes=[_times(t)],
                     columns=rr.LineStrips2D.columns(strips=_strips(segments.reshape(-1, 2, 2)),
                                                     colors=colours.reshape(-1, 4))
                     .partition([len(i)] * len(t)))
    truth = true_sigma(gains)
    neighbours = (gains > 0).sum(axis=-1)
    for k in range(count):
        _scalars(rec, f"vehicles/{k}/neighbours", t, neighbours[:, k])
        defined = np.isfinite(truth[:, k])
        if defined.any():
            _scalars(rec, f"vehicles/{k}/sigma_true", t[defined], truth[defined, k])
    for p_, q in zip(i, j):
        _scalars(rec, f"adjacency/{p_}-{q}/true", t, gains[:, p_, q])


def agent_columns(rec: rr.RecordingStream, i: int, t: np.ndarray, x: np.ndarray,
                  sigma: np.ndarray, rho: np.ndarray) -> None:
    """One agent's oscillator (T, dim), σ_i and ρ_i: the agent's share."""
    for k in range(x.shape[1]):
        _scalars(rec, f"vehicles/{i}/oscillator/x{k + 1}", t, x[:, k])
    _scalars(rec, f"vehicles/{i}/sigma", t, sigma)
    _scalars(rec, f"vehicles/{i}/rho", t, rho)


def derived_columns(rec: rr.RecordingStream, sc: Any, t: np.ndarray, x: np.ndarray,
                    sigma: np.ndarray, p: np.ndarray) -> None:
    """What needs every agent at once: the sync error and, for three agents, every link
    reconstructed from the broadcast σ (the estimate each of them computes)."""
    count = sc.n_agents
    a, b = np.triu_indices(count, k=1)
    if sc.identification is not None and count == 3:
        a_hat = three_node_adjacency(sigma)
        d_hat, linked = estimated_distances(a_hat, sc.channel.tau,
                                            sc.identification.blocked_fraction)
        for p_, q in zip(a, b):
            finite = np.isfinite(a_hat[:, p_, q])
            _scalars(rec, f"adjacency/{p_}-{q}/estimate", t[finite], a_hat[finite, p_, q])
            on = linked[:, p_, q]
            _scalars(rec, f"adjacency/{p_}-{q}/distance", t[on], d_hat[on, p_, q])
            _scalars(rec, f"adjacency/{p_}-{q}/distance_true", t,
                     np.linalg.norm(p[:, p_] - p[:, q], axis=1))
    _scalars(rec, "sync/error", t, group_error(x, np.arange(count), attractor_scale(x)))


def _strips(segments: np.ndarray) -> pa.Array:
    """Two-point line strips as one Arrow array (Rerun converts a Python list strip by
    strip, which costs seconds for a run's worth of links)."""
    points = pa.FixedSizeListArray.from_arrays(pa.array(segments.astype(np.float32).ravel()), 2)
    offsets = pa.array(np.arange(0, 2 * len(segments) + 1, 2, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, points).cast(
        rr.components.LineStrip2DBatch._ARROW_DATATYPE)


def _colour(i: int) -> tuple[int, int, int]:
    palette = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
               (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
    return palette[i % len(palette)]


def event_columns(rec: rr.RecordingStream, events: list[dict]) -> None:
    """Detected link events (dicts with agent, kind, t, t_change) as a text log."""
    if not events:
        return
    text = [f"agent {e['agent']} {e['kind']} a link (change near t = {e['t_change']:.1f})"
            for e in events]
    levels = ["WARN" if e["kind"] == "lost" else "INFO" for e in events]
    rec.send_columns("events", indexes=[_times([e["t"] for e in events])],
                     columns=rr.TextLog.columns(text=text, level=levels))


_events = event_columns


# --------------------------------------------------------------------------- swarm parts


def free_path(path: Path) -> Path:
    """``path``, or if it exists ``NAME.1.rrd``, ``NAME.2.rrd``…: a restarted process
    writes a new part next to the one its predecessor left (never over it)."""
    candidate, n = path, 0
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.stem}.{n}{path.suffix}")
    return candidate


_WARMED: set[type] = set()  # the kinds of part whose logging path is warm in this process
OVERDUE = 4  # × max_age: rows this old are sent on the next wake-up, quiet or not (Part.idle)


class Part:
    """One process's share of a swarm run: its own ``.rrd`` under the run's recording id.

    Rows are buffered and sent as columns when the oldest is ``max_age`` s old (or at
    ``batch`` rows, and on close), each batch flushed to disk, so a process that dies
    loses at most that much. The launcher merges the parts into the run's recording
    (:func:`merge_parts`).

    A batch is compact: one wide entity under ``raw/`` per part (per agent), which
    :func:`_columns` reads back as the layout's entities and :func:`merge_parts` writes
    out as them. Each ``send_columns`` has a fixed cost (about 0.35 ms of CPU here, and
    more on Rerun's own threads): one per signal per batch, the parts cost a swarm some
    6 % of its CPU per period in lockstep (5 sends a batch per agent, 2 N + 1 for the
    plant), one per part a fifth of that or less (docs/PERFORMANCE.md, *Change by
    change*: the recording parts).

    ``add`` only buffers: the service calls :meth:`idle` when it has sent what it had
    to send (its timer), so building columns (milliseconds for a batch) never sits
    between a datagram in and the answer out; and each call sends at most one of a
    batch's sends, so no wake-up carries a whole batch of a part with several.

    Every ``rotate`` batches the part goes on in a new file (``NAME.1.rrd``, …, as a
    restarted process's part): Rerun (0.41) keeps an index entry of every chunk of an
    open ``.rrd`` in memory for the file's footer, about 3.6 KiB a batch, until the file
    is closed; a long real-time run (the plant sends 1.5 batches a second) grew ~20 MiB
    an hour with one file (``tools/soak.py``). The same stream saves to the next file: a
    new stream per file would leak its threads (rerun-io/rerun#2116, open).
    """

    def __init__(self, path: str | Path, recording_id: str, *, batch: int = 500,
                 max_age: float = 0.5, rotate: int = 500) -> None:
        self.first, self.batch, self.max_age, self.rotate = Path(path), batch, max_age, rotate
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id,
                                      send_properties=False)
        self.files: list[Path] = []
        self._next_file()
        self.rows: list[tuple] = []
        self.oldest: float | None = None  # when the oldest unsent row was added
        self.pending: collections.deque = collections.deque()  # a batch's sends still to go
        self.batched: float | None = None  # when the pending sends' batch was taken

    def _next_file(self) -> None:
        self.path = free_path(self.first)
        self.rec.save(str(self.path))  # the previous file's sink is closed, footer and all
        self.files.append(self.path)
        self.sent = 0  # batches in this file

    def add(self, t: float, *values: Any) -> None:
        if not self.rows:
            self.oldest = time.monotonic()
        self.rows.append((t, *values))
        if len(self.rows) >= 4 * self.batch:  # no idle time at all: do not grow unbounded
            self.flush()

    def due(self, now: float | None = None) -> bool:
        """A send of a batch is left, or a full batch or rows older than ``max_age`` s
        wait to be sent (``now``: time.monotonic's, if the caller has it)."""
        return bool(self.pending) or len(self.rows) >= self.batch or \
            (bool(self.rows) and (time.monotonic() if now is None else now) - self.oldest
             > self.max_age)

    def due_at(self) -> float:
        """From when :meth:`due` is true, until rows are added (-inf: now)."""
        if self.pending or len(self.rows) >= self.batch:
            return -math.inf
        return self.oldest + self.max_age if self.rows else math.inf

    def takes_rows(self, now: float | None = None) -> bool:
        """The next :meth:`idle` takes the buffered rows into a new batch (none of the
        last is left to send, and the rows are a full batch or older than ``max_age``)."""
        return not self.pending and self.due(now)

    def idle(self, now: float | None = None, *, quiet: bool = True) -> bool:
        """One send of a batch if one is :meth:`due` (between periods, off the critical
        path): a process killed outright loses at most ``max_age`` s and a few wake-ups.
        One send, not the batch's all: a send costs 0.2-0.5 ms of CPU here, whatever its
        rows, and the emulator's nine or more in one go stood between its datagrams in
        and its answers out (0.7-0.8 ms in memory against 0.2, ``tools/bench_parts.py``;
        more in a loaded swarm). True if it sent.

        ``quiet``: the service has nothing of its exchange due for a while (a real-time
        agent whose period is done, an emulator between relays). When it is not, nothing
        is sent unless :meth:`overdue`: a send takes 0.3-4 ms of wall time in a loaded
        swarm, and one that ran into the next sample's time held up the period of every
        agent (docs/PERFORMANCE.md, *The recording between the exchanges*)."""
        if not self.due(now):
            return False  # nothing due, as most wake-ups find: one test, not three calls
        if not quiet and not self.overdue(now):
            return False
        if self.takes_rows(now):
            self._batch()
        if not self.pending:
            return False
        self._send_one()
        return True

    def overdue(self, now: float | None = None) -> bool:
        """Rows, or a batch's sends, waiting longer than ``OVERDUE`` × ``max_age``: sent
        at the next wake-up, quiet or not (a service that never finds a quiet moment
        still writes its part)."""
        now = time.monotonic() if now is None else now
        since = self.batched if self.pending else self.oldest if self.rows else None
        return since is not None and now - since > OVERDUE * self.max_age

    def flush(self, *, wait: bool = False) -> None:
        """Send the buffered rows, all of their sends (``wait``: and wait until they are
        written).

        Not waiting keeps a real-time loop on time: ``send_columns`` hands the chunk to
        the file sink, whose own thread writes it at once (it does not pass Rerun's
        batcher), so a SIGKILL soon after loses nothing sent. A flush that does not wait
        adds nothing to that and costs the loop a round trip to Rerun's threads, one per
        batch and part (measured: a part killed 50 ms after its last batch kept every
        row either way)."""
        self._batch()
        while self.pending:
            self._send_one(closing=wait)
        if wait:
            self.rec.flush(timeout_sec=1e38)

    def _batch(self) -> None:
        """The buffered rows as the sends that write them, queued behind any left."""
        if self.rows:
            columns = list(zip(*self.rows))
            self.rows = []
            self.batched = time.monotonic()
            self.pending.extend(self.sends(np.array(columns[0], dtype=float), *columns[1:]))
            self.pending.append(None)  # the batch's end

    def _send_one(self, *, closing: bool = False) -> None:
        send = self.pending.popleft()
        if send is not None:
            function, *args = send
            function(self.rec, *args)
            if self.pending[0] is not None:
                return
            self.pending.popleft()
        self.sent += 1
        if self.sent >= self.rotate and not closing:  # (closing: no next file)
            self.rec.flush(timeout_sec=1e38)  # all of it in this file before the next
            self._next_file()

    def warm(self, *row: Any) -> None:
        """Run one row through the logging path into a throwaway in-memory stream: the
        first send costs 10-100 ms (lazy set-up in Rerun and Arrow), which a real-time
        loop must not pay mid-run.

        Once per kind of part and process: the set-up is the process's, not the
        stream's (measured: a second part's first batch costs 0.2-0.5 ms with or
        without a warm-up of its own), and every throwaway stream leaves two of Rerun's
        threads behind (rerun-io/rerun#2116): a process of 25 agents had 50."""
        if type(self) in _WARMED:
            return
        _WARMED.add(type(self))
        stream = rr.RecordingStream(APPLICATION_ID, recording_id="warm-up",
                                    send_properties=False)
        try:
            stream.memory_recording()
            for function, *args in self.sends(np.array([row[0]], dtype=float),
                                              *([value] for value in row[1:])):
                function(stream, *args)
            stream.flush()
        finally:
            stream.disconnect()

    def sends(self, t: np.ndarray, *columns: tuple) -> list[tuple]:  # pragma: no cover
        """A batch as the sends that write it: ``(function, *args)``, each called with
        the part's stream first."""
        raise NotImplementedError

    def close(self) -> None:
        self.flush(wait=True)
        self.rec.disconnect()


class PlantPart(Part):
    """add(t, p (N, 2), leader (2,) or None); ``indices``: the vehicles of p's rows."""

    def __init__(self, path, recording_id, *, indices: list[int] | None = None, **kw) -> None:
        super().__init__(path, recording_id, **kw)
        self.indices = indices

    def sends(self, t, p, leader):
        p = np.array(p, dtype=np.float64)
        out = [(_wide, RAW_PLANT, t, _indexed(p, self.indices))]
        if leader[0] is not None:
            out.append((_leader_columns, t, np.array(leader)))
        return out


class ChannelPart(Part):
    """add(t, positions the medium used (N, 2), gains (N, N), link statistics (N, S):
    ``stats`` names the S columns).

    Compact, because the medium writes it between periods: the gains as one N·N-wide
    entity and each link statistic as one N-wide entity (``channel/raw/...``: a dozen
    sends per batch instead of N² + 10 N). :func:`merge_parts` expands them into the
    layout (``adjacency/<i>-<j>/true``, ``world/links``, ``channel/<i>/<stat>``...).
    """

    def __init__(self, path, recording_id, *, stats: tuple[str, ...],
                 external: list[int] | None = None, **kw) -> None:
        super().__init__(path, recording_id, **kw)
        self.stats = stats
        self.external = external or []  # vehicles no plant of the run records: real ones

    def sends(self, t, p, gains, stats):
        out = []
        if self.external:  # where they were, as their own telemetry said
            p = np.asarray(p, dtype=np.float64)
            out.append((_wide, RAW_EXTERNAL, t, _indexed(p[:, self.external], self.external)))
        gains = np.asarray(gains, dtype=np.float64)
        out.append((_wide, RAW_GAINS, t, gains.reshape(len(t), -1)))
        rows = np.array(stats, dtype=np.float64)  # (T, N, statistics)
        out.extend((_wide, f"{RAW_STATS}/{key}", t, rows[:, :, k])
                   for k, key in enumerate(self.stats))
        return out


RAW_GAINS, RAW_STATS = "channel/raw/gains", "channel/raw/stats"
# the plant's and the agents' compact parts: read back as the layout's entities (_columns)
RAW_PLANT, RAW_EXTERNAL, RAW_AGENT = "raw/plant", "raw/external", "raw/agent"
RAW_AGENTS = "raw/agents"  # a process's agents in one part: raw/agents/<its first>


def _indexed(p: np.ndarray, indices: list[int] | None) -> np.ndarray:
    """(T, N, 2) positions as (T, 3 N) rows of (vehicle index, y, z): a part says which
    vehicles it has (a plant may host some of them)."""
    count = p.shape[1]
    index = np.broadcast_to(np.asarray(range(count) if indices is None else indices,
                                       dtype=np.float64)[None, :, None], (len(p), count, 1))
    return np.concatenate([index, p], axis=2).reshape(len(p), -1)


def _wide(rec: rr.RecordingStream, path: str, t: np.ndarray, values: np.ndarray) -> None:
    """(T, K) values as K scalars per time (one send)."""
    rec.send_columns(path, indexes=[_times(t)],
                     columns=rr.Scalars.columns(scalars=values.reshape(-1))
                     .partition([values.shape[1]] * len(t)))


def _expand_channel(rec: rr.RecordingStream, columns: dict, samples: Samples) -> None:
    """The medium's compact part as the layout entities (see :class:`ChannelPart`)."""
    channel_columns(rec, samples.t, samples.p, samples.gains)
    prefix = f"/{RAW_STATS}/"
    for entity in sorted(e for e in columns if e.startswith(prefix)):
        times, values = _wide_series(columns, entity)
        for i in range(values.shape[1]):
            _scalars(rec, f"channel/{i}/{entity[len(prefix):]}", times / 1e9, values[:, i])


def _wide_series(columns: dict, entity: str) -> tuple[np.ndarray, np.ndarray]:
    parts = columns[entity]
    times = np.concatenate([p[0] for p in parts])
    rows = [_flat_scalars(p[1]["Scalars:scalars"]).reshape(len(p[0]), -1) for p in parts]
    values = np.concatenate(rows)
    order = np.argsort(times, kind="stable")
    return times[order], values[order]


class AgentPart(Part):
    """add(t, x (dim,), σ, ρ); events as the agent detects them."""

    def __init__(self, path, recording_id, index: int, **kw) -> None:
        super().__init__(path, recording_id, **kw)
        self.index = index

    def sends(self, t, x, sigma, rho):
        return [(_wide, f"{RAW_AGENT}/{self.index}", t,
                 np.column_stack([np.array(x, dtype=np.float64), sigma, rho]))]

    def events(self, events: list[dict]) -> None:
        event_columns(self.rec, events)


class GroupPart(Part):
    """The agents of one process in one part: one stream, one file and one send a batch
    for all of them (:meth:`member` is each agent's :class:`AgentPart` face: add, events,
    and the batch policy, which is the group's).

    A part per agent cost a process of 25 agents 25 streams (81 threads in the process)
    and 25 sends a batch, each a fixed 0.3-1 ms of its loop's CPU (the group's ``idle``,
    ``tools/phases.py``). Here a batch is one wide entity, ``raw/agents/<first>``: per
    sample time the width of an agent's slot, then per agent in ``indices`` order its
    slot (its index, x, σ, ρ), NaN for an agent with no row at that time (none of its
    values can be: an agent stops on a non-finite state). :func:`_compact_layout` reads
    it back as each agent's entities, as it reads ``raw/agent/<i>``. The agents of a
    group sample at the same times; a batch leaves the newest time behind until every
    agent has its row there (or the part closes)."""

    def __init__(self, path, recording_id, indices: list[int], **kw) -> None:
        super().__init__(path, recording_id, **kw)
        self.indices = list(indices)
        self.slots = {index: k for k, index in enumerate(self.indices)}
        self.at: dict[float, np.ndarray] = {}  # sample time → its row of self.rows
        self.filled: dict[float, int] = {}  # sample time → how many agents have it

    def member(self, index: int) -> _Member:
        return _Member(self, index)

    def put(self, index: int, t: float, x: np.ndarray, sigma: float, rho: float) -> None:
        k, row = self.slots[index], self.at.get(t)
        new = row is None
        if new:
            row = np.full((len(self.indices), 1 + len(x) + 2), np.nan)
            row[:, 0] = self.indices
            self.at[t], self.filled[t] = row, 0
        if np.isnan(row[k, -1]):
            self.filled[t] += 1
        row[k, 1:-2], row[k, -2], row[k, -1] = x, sigma, rho
        if new:  # last: with no idle time at all, add() flushes (this row with it)
            self.add(t, row)

    def _batch(self, *, whole: bool = True) -> None:
        if not self.rows:
            return
        last = self.rows[-1][0]
        keep = [] if whole or self.filled[last] == len(self.indices) else [self.rows.pop()]
        if self.rows:
            t = np.array([row[0] for row in self.rows], dtype=float)
            slots = np.stack([row[1] for row in self.rows])  # (T, agents, slot width)
            values = np.column_stack([np.full(len(t), float(slots.shape[2])),
                                      slots.reshape(len(t), -1)])
            for row in self.rows:
                del self.at[row[0]], self.filled[row[0]]
            self.pending.extend(self.sends(t, values))
            self.pending.append(None)  # the batch's end
        self.rows = keep
        self.oldest = time.monotonic() if keep else None

    def idle(self, now: float | None = None) -> bool:
        if self.takes_rows(now):
            self._batch(whole=False)
        if not self.pending:
            return False
        self._send_one()
        return True

    def sends(self, t, values):
        return [(_wide, f"{RAW_AGENTS}/{self.indices[0]}", t,
                 np.asarray(values, dtype=np.float64))]

    def warm(self, *row: Any) -> None:
        if type(self) in _WARMED:
            return
        t, x, sigma, rho = row
        slots = np.zeros((len(self.indices), 1 + len(x) + 2))
        slots[:, 1:-2], slots[:, -2], slots[:, -1] = x, sigma, rho
        super().warm(t, np.concatenate([[float(slots.shape[1])], slots.reshape(-1)]))

    def events(self, events: list[dict]) -> None:
        event_columns(self.rec, events)


class _Member:
    """One agent's face of its group's :class:`GroupPart` (what :class:`AgentPart` is
    to an agent alone): its rows and events go to the group's part. The batches are the
    group's to send (``chaoslink.agent.AgentGroup`` runs the part's ``idle``, after
    writing out its agents' tlogs); to its agent a member has none due. Closing is the
    group's too (once, by its owner)."""

    def __init__(self, group: GroupPart, index: int) -> None:
        self.group, self.index = group, index

    def add(self, t: float, x, sigma: float, rho: float) -> None:
        self.group.put(self.index, t, x, sigma, rho)

    def events(self, events: list[dict]) -> None:
        self.group.events(events)

    def warm(self, *row: Any) -> None:
        self.group.warm(*row)

    def due_at(self) -> float:
        return math.inf

    def takes_rows(self, now: float | None = None) -> bool:
        return False

    def idle(self, now: float | None = None, *, quiet: bool = True) -> bool:
        return False

    def overdue(self, now: float | None = None) -> bool:
        return False


def merge_parts(path: Path, recording_id: str, scenario: Any, parts: list[Path],
                info: RunInfo, *, partial: bool = False, gaps: bool = False,
                **extra: Any) -> list[str]:
    """The run's recording from its parts: properties, blueprint, static world, every
    part's chunks and the derived columns. Returns the parts that could not be read.

    ``partial``: a run that was stopped or lost a process; whatever the parts hold is
    kept (property ``complete`` says whether they lined up into whole samples).

    ``gaps``: a run in which processes were restarted. A restarted agent has no samples
    for the time it was down; the derived columns and the summary then use the sample
    times every vehicle has, and property ``gaps`` lists each vehicle's missing spans."""
    chunks, unreadable = [], []
    for part in parts:
        try:
            with warnings.catch_warnings():  # a part whose process was killed has no footer:
                warnings.filterwarnings("ignore", "RRD file has no footer")  # read in full
                reader = RrdReader(str(part))
            stores = [s for s in reader.recordings() if s.recording_id == recording_id]
            if stores:
                chunks.extend(reader.stream(store=stores[0]).to_chunks())
        except Exception:  # noqa: BLE001  a part cut short by a crash: keep the others
            unreadable.append(str(part))
    columns = _stored_columns(chunks)
    layout = _compact_layout(columns)  # once: read below as the layout, then written out
    _add_layout(columns, layout)
    if gaps:
        extra["gaps"] = json.dumps(recorded_gaps(columns))
    try:
        samples = _samples(columns, path, gaps=gaps)
    except RecordingError:
        if not partial:
            raise
        samples = None  # a run cut short: parts of different lengths, kept as they are
    truth = true_sigma(samples.gains) if samples is not None else np.full((1, 1), np.nan)
    rec = open_run(path, recording_id, scenario, truth, info, **extra,
                   **({"complete": samples is not None} if partial else {}))
    static_world(rec, scenario)
    rec.send_chunks([c for c in chunks if not _entity(c).startswith("/raw/") and
                     (samples is None or not _entity(c).startswith("/channel/raw/"))])
    _write_compact(rec, columns, layout)
    if samples is not None:
        if f"/{RAW_GAINS}" in columns:
            _expand_channel(rec, columns, samples)
        derived_columns(rec, scenario, samples.t, samples.x, samples.sigma, samples.p)
    rec.flush()
    rec.disconnect()
    return unreadable


# --------------------------------------------------------------------------- reading back


@dataclass(frozen=True)
class Recorded:
    """A run read back from its .rrd."""

    samples: Samples
    properties: dict
    events: list[tuple[float, str]]
    recording_id: str


def read(path: Path) -> Recorded:
    """Read a chaoslink recording back with Rerun's own reader."""
    try:
        reader = RrdReader(str(path))
        stores = reader.recordings()
        if not stores:
            raise RecordingError(f"{path}: no recording inside")
        chunks = reader.stream(store=stores[0]).to_chunks()
    except RecordingError:
        raise
    except Exception as exc:  # rerun raises its own exception types for unreadable files
        raise RecordingError(f"{path}: not a readable Rerun recording ({exc})") from exc
    columns = _columns(chunks)
    properties = columns.pop(PROPERTIES, {})
    if not properties:
        raise RecordingError(f"{path}: not a chaoslink recording (no {PROPERTY} properties)")
    return Recorded(_samples(columns, path, gaps="gaps" in properties), properties,
                    _read_events(columns),
                    stores[0].recording_id)


PROPERTIES = f"/__properties/{PROPERTY}"


def _columns(chunks: list) -> dict:
    """Scalar-like columns per entity, ``{entity: [(times ns, {column: array})]}``; the
    run properties under ``PROPERTIES``; a compact part's also as the layout's."""
    columns = _stored_columns(chunks)
    _add_layout(columns, _compact_layout(columns))
    return columns


def _stored_columns(chunks: list) -> dict:
    """:func:`_columns` as the chunks hold them (compact parts as they are)."""
    columns: dict[str, Any] = {}
    for chunk in chunks:
        batch = chunk.to_record_batch()
        entity = _entity(chunk, batch)
        if entity == PROPERTIES:
            columns[PROPERTIES] = {f.name.split(":")[-1]: _single(batch.column(f.name)[0].as_py())
                                   for f in batch.schema if not f.name.startswith("rerun.")}
            continue
        if TIMELINE not in batch.schema.names:
            continue
        times = batch.column(TIMELINE).cast(pa.int64()).to_numpy()
        value_col = [n for n in batch.schema.names if n not in (TIMELINE, "rerun.controls.RowId")]
        columns.setdefault(entity, []).append((times, {n: batch.column(n) for n in value_col}))
    return columns


def _add_layout(columns: dict, layout: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """``layout`` (:func:`_compact_layout`) into ``columns`` as the layout's scalars."""
    for entity, (times, values) in layout.items():
        column = pa.ListArray.from_arrays(np.arange(len(values) + 1, dtype=np.int32),
                                          pa.array(values, type=pa.float64()))
        columns.setdefault(entity, []).append((times, {"Scalars:scalars": column}))


def _compact_layout(columns: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The layout's scalar entities that the compact parts (``raw/agent/<i>``,
    ``raw/agents/<i>``, ``raw/plant``, ``raw/external``) hold: ``{entity: (times ns,
    values)}``."""
    out = {}
    for entity in columns:
        if entity.startswith(f"/{RAW_AGENT}/"):
            i = entity.rsplit("/", 1)[1]
            times, values = _wide_series(columns, entity)
            for k in range(values.shape[1] - 2):
                out[f"/vehicles/{i}/oscillator/x{k + 1}"] = (times, values[:, k])
            out[f"/vehicles/{i}/sigma"] = (times, values[:, -2])
            out[f"/vehicles/{i}/rho"] = (times, values[:, -1])
        elif entity.startswith(f"/{RAW_AGENTS}/"):
            times, values = _wide_series(columns, entity)
            width = int(values[0, 0]) if len(values) else 1  # of one agent's slot
            rows = values[:, 1:].reshape(len(times), -1, width)
            for k in range(rows.shape[1]):
                has = np.isfinite(rows[:, k, -1])
                i = int(rows[0, k, 0])
                for d in range(rows.shape[2] - 3):
                    out[f"/vehicles/{i}/oscillator/x{d + 1}"] = (times[has], rows[has, k, 1 + d])
                out[f"/vehicles/{i}/sigma"] = (times[has], rows[has, k, -2])
                out[f"/vehicles/{i}/rho"] = (times[has], rows[has, k, -1])
        elif entity in (f"/{RAW_PLANT}", f"/{RAW_EXTERNAL}"):
            times, indices, p = _positions(columns, entity)
            for column, i in enumerate(indices):
                out[f"/vehicles/{i}/position/y"] = (times, p[:, column, 0])
                out[f"/vehicles/{i}/position/z"] = (times, p[:, column, 1])
    return out


def _positions(columns: dict, entity: str) -> tuple[np.ndarray, list[int], np.ndarray]:
    """A compact part's positions: (times ns, vehicle indices, (T, N, 2))."""
    times, values = _wide_series(columns, entity)
    rows = values.reshape(len(times), -1, 3)
    return times, [int(i) for i in rows[0, :, 0]] if len(rows) else [], rows[:, :, 1:]


def _write_compact(rec: rr.RecordingStream, columns: dict,
                   layout: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """The compact parts' rows as the layout's entities: ``layout``'s scalars
    (:func:`_compact_layout`) and the map's points."""
    for entity, points in ((f"/{RAW_PLANT}", "world/vehicles"),
                           (f"/{RAW_EXTERNAL}", "world/vehicles/external")):
        if entity in columns:
            times, _, p = _positions(columns, entity)
            rec.send_columns(points, indexes=[_ns_column(times)],
                             columns=rr.Points2D.columns(positions=p.reshape(-1, 2))
                             .partition([p.shape[1]] * len(times)))
    for entity, (times, values) in layout.items():
        rec.send_columns(entity, indexes=[_ns_column(times)],
                         columns=rr.Scalars.columns(scalars=values))


def _entity(chunk: Any, batch: Any = None) -> str:
    batch = chunk.to_record_batch() if batch is None else batch
    return (batch.schema.metadata or {}).get(b"rerun:entity_path", b"").decode()


def _single(value: Any) -> Any:
    """AnyValues stores every value as a batch; ours hold exactly one."""
    return value[0] if isinstance(value, list) and len(value) == 1 else value


def _series(columns: dict, entity: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
    parts = columns.get(entity)
    if not parts:
        raise RecordingError(f"{path}: entity {entity} is missing")
    times = np.concatenate([p[0] for p in parts])
    values = np.concatenate([_flat_scalars(p[1]["Scalars:scalars"]) for p in parts])
    order = np.argsort(times, kind="stable")
    return times[order], values[order]


def _flat_scalars(column: pa.ChunkedArray | pa.Array) -> np.ndarray:
    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    return np.asarray(array.flatten().to_numpy(zero_copy_only=False), dtype=np.float64)


def _samples(columns: dict, path: Path, *, gaps: bool = False) -> Samples:
    """Every vehicle's signals at one set of sample times: those of vehicle 0, which every
    signal must have (``gaps``: the times every signal has; see :func:`merge_parts`)."""
    agents = sorted({int(e.split("/")[2]) for e in columns if e.startswith("/vehicles/")})
    if not agents:
        raise RecordingError(f"{path}: no /vehicles/<i> entities")
    count = len(agents)
    ns, _ = _series(columns, "/vehicles/0/sigma", path)
    if gaps:
        for entity in _sampled_entities(columns, agents):
            ns = np.intersect1d(ns, _series(columns, entity, path)[0])
        if not ns.size:
            raise RecordingError(f"{path}: no sample time that every vehicle has")
    t = ns / 1e9
    dims = sorted({e.rsplit("/x", 1)[1] for e in columns if e.startswith("/vehicles/0/oscillator/x")},
                  key=int)
    x = np.zeros((len(t), count, len(dims)))
    sigma, rho = np.zeros((len(t), count)), np.zeros((len(t), count))
    for i in agents:
        for k, dim in enumerate(dims):
            x[:, i, k] = _aligned(columns, f"/vehicles/{i}/oscillator/x{dim}", ns, path,
                                  gaps)
        sigma[:, i] = _aligned(columns, f"/vehicles/{i}/sigma", ns, path, gaps)
        rho[:, i] = _aligned(columns, f"/vehicles/{i}/rho", ns, path, gaps)
    gains = np.zeros((len(t), count, count))
    a, b = np.triu_indices(count, k=1)
    if f"/{RAW_GAINS}" in columns:  # a swarm's channel part, not yet expanded
        times, flat = _wide_series(columns, f"/{RAW_GAINS}")
        if gaps:
            times, flat = _at(times, flat, ns)
        if not np.array_equal(times, ns):
            raise RecordingError(f"{path}: /{RAW_GAINS} is not sampled like /vehicles/0/sigma")
        gains = flat.reshape(len(t), count, count)
    else:
        for p, q in zip(a, b):
            gains[:, p, q] = gains[:, q, p] = _aligned(columns, f"/adjacency/{p}-{q}/true", ns,
                                                       path, gaps)
    positions = np.zeros((len(t), count, 2))
    for i in agents:
        for k, axis in enumerate("yz"):
            positions[:, i, k] = _aligned(columns, f"/vehicles/{i}/position/{axis}", ns,
                                          path, gaps)
    return Samples(t, x, sigma, rho, gains, positions)


def _channel_entity(columns: dict) -> str | None:
    """The entity sampled like the channel's gains: the emulator's part, or once merged
    the first link's true gain."""
    return next((e for e in (f"/{RAW_GAINS}", "/adjacency/0-1/true") if e in columns), None)


def _sampled_entities(columns: dict, agents: list[int]) -> list[str]:
    out = [f"/vehicles/{i}/{name}" for i in agents for name in ("sigma", "position/y")]
    channel = _channel_entity(columns)
    return out + ([channel] if channel is not None else [])


def _at(times: np.ndarray, values: np.ndarray, ns: np.ndarray):
    """The rows of ``times`` at ``ns`` (the first of repeated times); where one is
    missing, times that do not equal ``ns`` (which the caller reports)."""
    times, first = np.unique(times, return_index=True)
    rows = np.minimum(np.searchsorted(times, ns), len(times) - 1)
    return times[rows], values[first][rows]


def recorded_gaps(columns: dict) -> list[dict]:
    """The spans of sample times that some vehicle has and a signal has not: a vehicle's
    (its agent was down) or the channel's (the emulator was down).
    ``[{"signal": "vehicle I" | "channel", "from", "to"}]``, in simulation units."""
    agents = sorted({int(e.split("/")[2]) for e in columns if e.startswith("/vehicles/")})
    signals = {f"vehicle {i}": f"/vehicles/{i}/sigma" for i in agents}
    if (channel := _channel_entity(columns)) is not None:
        signals["channel"] = channel
    axes = {name: np.unique(np.concatenate([p[0] for p in columns.get(entity, [])]
                                           or [np.zeros(0, np.int64)]))
            for name, entity in signals.items()}
    union = np.unique(np.concatenate([axes[f"vehicle {i}"] for i in agents])) if agents \
        else np.zeros(0, np.int64)
    out = []
    for name, times in axes.items():
        missing = np.nonzero(~np.isin(union, times))[0]
        if not missing.size:
            continue
        runs = np.split(missing, np.nonzero(np.diff(missing) > 1)[0] + 1)
        out += [{"signal": name, "from": float(union[r[0]]) / 1e9,
                 "to": float(union[r[-1]]) / 1e9} for r in runs]
    return out


def _aligned(columns: dict, entity: str, ns: np.ndarray, path: Path,
             gaps: bool = False) -> np.ndarray:
    times, values = _series(columns, entity, path)
    if gaps:  # a restarted run's rows (merge_parts)
        times, values = _at(times, values, ns)
    if not np.array_equal(times, ns):
        raise RecordingError(f"{path}: {entity} is not sampled like /vehicles/0/sigma")
    return values


def _read_events(columns: dict) -> list[tuple[float, str]]:
    out = []
    for times, cols in columns.get("/events", []):
        texts = cols["TextLog:text"].combine_chunks().flatten().to_pylist() \
            if isinstance(cols["TextLog:text"], pa.ChunkedArray) else \
            cols["TextLog:text"].flatten().to_pylist()
        out.extend(zip((times / 1e9).tolist(), texts))
    return sorted(out)
