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

Timeline ``sim_time`` is a duration timeline (1 simulation unit = 1 s), written in
whole nanoseconds. Data is logged in column batches (``send_columns``) after the
run; nothing is logged from inside the dynamics.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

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
    ns = np.rint(np.asarray(t) * 1e9).astype(np.int64)
    return rr.TimeColumn(TIMELINE, duration=ns.astype("timedelta64[ns]"))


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
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id, send_properties=True)
    truth = trace.sigma_true
    scale = float(truth[np.isfinite(truth)].max()) if np.isfinite(truth).any() else None
    ident = trace.scenario.identification is not None and trace.scenario.n_agents == 3
    rec.save(str(path), default_blueprint=blueprint(trace.scenario.n_agents, scale, ident))
    rec.send_recording_name(f"{info.scenario_name} seed {trace.scenario.seed}")
    rec.send_property(PROPERTY, rr.AnyValues(
        scenario=info.scenario_name, scenario_toml=info.scenario_text,
        overrides=json.dumps(info.overrides, sort_keys=True), mode=info.mode,
        version=info.version, seed=trace.scenario.seed, dt=trace.scenario.dt,
        duration=trace.scenario.duration, record_interval=trace.scenario.record_interval,
        backend=trace.backend, wall_time=info.wall_time))
    _world(rec, trace)
    _vehicles(rec, trace)
    _events(rec, summary["events"])
    rec.flush()
    rec.disconnect()
    return recording_id


def _world(rec: rr.RecordingStream, trace: Any) -> None:
    sc = trace.scenario
    rec.log("world", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)  # y up on screen
    strips = [np.vstack([poly, poly[:1]]) for poly in sc.obstacles.polygons]
    if strips:
        rec.log("world/obstacles", rr.LineStrips2D(strips, colors=[(160, 160, 160)],
                                                   radii=rr.Radius.ui_points(2.0)), static=True)
    count = sc.n_agents
    rec.log("world/vehicles", rr.Points2D.from_fields(
        labels=[str(i) for i in range(count)], radii=[rr.Radius.ui_points(5.0)] * count,
        colors=[_colour(i) for i in range(count)], show_labels=True), static=True)
    rec.send_columns("world/vehicles", indexes=[_times(trace.t)],
                     columns=rr.Points2D.columns(positions=trace.p.reshape(-1, 2))
                     .partition([count] * len(trace.t)))
    if trace.leader is not None:
        rec.log("world/leader", rr.Points2D.from_fields(
            colors=[(240, 200, 40)], radii=[rr.Radius.ui_points(4.0)], labels=["leader"]),
            static=True)
        rec.send_columns("world/leader", indexes=[_times(trace.t)],
                         columns=rr.Points2D.columns(positions=trace.leader))
    i, j = np.triu_indices(count, k=1)
    segments = np.stack([trace.p[:, i], trace.p[:, j]], axis=2)  # (T, P, 2, 2)
    linked = trace.gains[:, i, j] > 0
    colours = np.where(linked[..., None], np.array(CLEAR), np.array(BLOCKED)).astype(np.uint8)
    n_pairs = len(i)
    rec.log("world/links", rr.LineStrips2D.from_fields(radii=rr.Radius.ui_points(1.0)),
            static=True)
    rec.send_columns("world/links", indexes=[_times(trace.t)],
                     columns=rr.LineStrips2D.columns(strips=_strips(segments.reshape(-1, 2, 2)),
                                                     colors=colours.reshape(-1, 4))
                     .partition([n_pairs] * len(trace.t)))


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


def _vehicles(rec: rr.RecordingStream, trace: Any) -> None:
    t = trace.t
    sigma, rho, truth = trace.sigma, trace.rho, trace.sigma_true
    neighbours = trace.neighbours
    for i in range(trace.scenario.n_agents):
        for k in range(trace.x.shape[2]):
            _scalars(rec, f"vehicles/{i}/oscillator/x{k + 1}", t, trace.x[:, i, k])
        _scalars(rec, f"vehicles/{i}/sigma", t, sigma[:, i])
        _scalars(rec, f"vehicles/{i}/rho", t, rho[:, i])
        _scalars(rec, f"vehicles/{i}/neighbours", t, neighbours[:, i])
        _scalars(rec, f"vehicles/{i}/position/y", t, trace.p[:, i, 0])
        _scalars(rec, f"vehicles/{i}/position/z", t, trace.p[:, i, 1])
        defined = np.isfinite(truth[:, i])
        if defined.any():
            _scalars(rec, f"vehicles/{i}/sigma_true", t[defined], truth[defined, i])
    a, b = np.triu_indices(trace.scenario.n_agents, k=1)
    for p, q in zip(a, b):
        _scalars(rec, f"adjacency/{p}-{q}/true", t, trace.gains[:, p, q])
    sc = trace.scenario
    if sc.identification is not None and sc.n_agents == 3:
        a_hat = three_node_adjacency(sigma)
        d_hat, linked = estimated_distances(a_hat, sc.channel.tau,
                                            sc.identification.blocked_fraction)
        for p, q in zip(a, b):
            finite = np.isfinite(a_hat[:, p, q])
            _scalars(rec, f"adjacency/{p}-{q}/estimate", t[finite], a_hat[finite, p, q])
            on = linked[:, p, q]
            _scalars(rec, f"adjacency/{p}-{q}/distance", t[on], d_hat[on, p, q])
            _scalars(rec, f"adjacency/{p}-{q}/distance_true", t,
                     np.linalg.norm(trace.p[:, p] - trace.p[:, q], axis=1))
    scale = attractor_scale(trace.x)
    _scalars(rec, "sync/error", t, group_error(trace.x, np.arange(trace.x.shape[1]), scale))


def _events(rec: rr.RecordingStream, events: list[dict]) -> None:
    if not events:
        return
    text = [f"agent {e['agent']} {e['kind']} a link (change near t = {e['t_change']:.1f})"
            for e in events]
    levels = ["WARN" if e["kind"] == "lost" else "INFO" for e in events]
    rec.send_columns("events", indexes=[_times([e["t"] for e in events])],
                     columns=rr.TextLog.columns(text=text, level=levels))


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
    columns: dict[str, list[tuple[np.ndarray, Any]]] = {}
    properties: dict = {}
    for chunk in chunks:
        batch = chunk.to_record_batch()
        entity = (batch.schema.metadata or {}).get(b"rerun:entity_path", b"").decode()
        if entity == f"/__properties/{PROPERTY}":
            properties = {f.name.split(":")[-1]: _single(batch.column(f.name)[0].as_py())
                          for f in batch.schema if not f.name.startswith("rerun.")}
            continue
        if TIMELINE not in batch.schema.names:
            continue
        times = batch.column(TIMELINE).cast(pa.int64()).to_numpy()
        value_col = [n for n in batch.schema.names if n not in (TIMELINE, "rerun.controls.RowId")]
        columns.setdefault(entity, []).append((times, {n: batch.column(n) for n in value_col}))
    if not properties:
        raise RecordingError(f"{path}: not a chaoslink recording (no {PROPERTY} properties)")
    return Recorded(_samples(columns, path), properties, _read_events(columns),
                    stores[0].recording_id)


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


def _samples(columns: dict, path: Path) -> Samples:
    agents = sorted({int(e.split("/")[2]) for e in columns if e.startswith("/vehicles/")})
    if not agents:
        raise RecordingError(f"{path}: no /vehicles/<i> entities")
    count = len(agents)
    ns, _ = _series(columns, "/vehicles/0/sigma", path)
    t = ns / 1e9
    dims = sorted({e.rsplit("/x", 1)[1] for e in columns if e.startswith("/vehicles/0/oscillator/x")},
                  key=int)
    x = np.zeros((len(t), count, len(dims)))
    sigma, rho = np.zeros((len(t), count)), np.zeros((len(t), count))
    for i in agents:
        for k, dim in enumerate(dims):
            x[:, i, k] = _aligned(columns, f"/vehicles/{i}/oscillator/x{dim}", ns, path)
        sigma[:, i] = _aligned(columns, f"/vehicles/{i}/sigma", ns, path)
        rho[:, i] = _aligned(columns, f"/vehicles/{i}/rho", ns, path)
    gains = np.zeros((len(t), count, count))
    a, b = np.triu_indices(count, k=1)
    for p, q in zip(a, b):
        gains[:, p, q] = gains[:, q, p] = _aligned(columns, f"/adjacency/{p}-{q}/true", ns, path)
    positions = np.zeros((len(t), count, 2))
    for i in agents:
        for k, axis in enumerate("yz"):
            positions[:, i, k] = _aligned(columns, f"/vehicles/{i}/position/{axis}", ns, path)
    return Samples(t, x, sigma, rho, gains, positions)


def _aligned(columns: dict, entity: str, ns: np.ndarray, path: Path) -> np.ndarray:
    times, values = _series(columns, entity, path)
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
