"""Parameter sweeps over a scenario, through any ``concurrent.futures`` executor.

A sweep is a grid ``NAME = START:STOP:STEP`` times ``seeds``. Every grid point is an
independent, deterministic run (same scenario text, value and seed, same result),
so the executor decides only where it runs: a local process pool by default, or a
Dask distributed cluster (``Client(address).get_executor()``), whose results are
identical. One row per run: the parameter, the seed and every scalar metric of the
run's summary.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Callable, Iterable
from concurrent.futures import Executor
from pathlib import Path

import numpy as np

from .errors import ScenarioError


def parse_grid(spec: str) -> tuple[str, list[float]]:
    """``"w=0:3:0.1"`` → ("w", [0.0, 0.1, ..., 3.0]) (STOP included when on the grid)."""
    name, sep, span = spec.partition("=")
    parts = span.split(":")
    if not sep or not name or len(parts) != 3:
        raise ScenarioError(f"bad grid {spec!r}", key="--param",
                            fix="write NAME=START:STOP:STEP, e.g. w=0:3:0.1")
    try:
        start, stop, step = (float(p) for p in parts)
    except ValueError:
        raise ScenarioError(f"bad numbers in {spec!r}", key="--param",
                            fix="START, STOP and STEP are numbers") from None
    if not (step > 0 and stop >= start and math.isfinite(start + stop + step)):
        raise ScenarioError(f"empty or endless grid {spec!r}", key="--param",
                            fix="use STEP > 0 and STOP >= START")
    count = int(math.floor((stop - start) / step + 1e-9)) + 1
    return name.strip(), [round(start + k * step, 12) for k in range(count)]


def set_param(scenario, name: str, value: float):
    """The scenario with the (possibly nested, possibly short) parameter set to ``value``.

    ``name`` is a dotted path (``motion.w``, ``estimator.gamma``) or a field name that
    occurs exactly once in the scenario (``w``).
    """
    path = name.split(".") if "." in name else _find(scenario, name)
    return _replace(scenario, path, value)


def _find(obj, name: str, prefix: tuple[str, ...] = ()) -> list[str]:
    hits = _search(obj, name, prefix)
    if len(hits) != 1:
        raise ScenarioError(f"{'no' if not hits else 'several'} parameter(s) named {name!r}"
                            + (f": {', '.join('.'.join(h) for h in hits)}" if hits else ""),
                            key="--param", fix="give the dotted path, e.g. motion.w")
    return list(hits[0])


def _search(obj, name: str, prefix: tuple[str, ...]) -> list[tuple[str, ...]]:
    if not dataclasses.is_dataclass(obj):
        return []
    hits = []
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        value = getattr(obj, f.name)
        if f.name == name and isinstance(value, (int, float)) and not isinstance(value, bool):
            hits.append(prefix + (f.name,))
        hits.extend(_search(value, name, prefix + (f.name,)))
    return hits


def _replace(obj, path: list[str], value: float):
    head, rest = path[0], path[1:]
    if not dataclasses.is_dataclass(obj) or head not in {f.name for f in dataclasses.fields(obj)}:
        raise ScenarioError(f"no parameter {head!r} here", key="--param",
                            fix="check the dotted path against the scenario format")
    current = getattr(obj, head)
    if rest:
        return dataclasses.replace(obj, **{head: _replace(current, rest, value)})
    cast = int(value) if isinstance(current, int) and not isinstance(current, bool) else value
    return dataclasses.replace(obj, **{head: cast})


def run_point(job: tuple[str, str, dict, str, float, int]) -> dict:
    """One grid point, picklable for any executor:
    (scenario text, its source, overrides, parameter name, value, seed)."""
    from .metrics import Samples, summarize
    from .scenario import loads, with_overrides
    from .simulate import simulate

    text, source, overrides, name, value, seed = job
    base = with_overrides(loads(text, source=source), **{**overrides, "seed": seed})
    scenario = set_param(base, name, value)
    summary = summarize(Samples.from_trace(simulate(scenario)), scenario)
    return {name.split(".")[-1]: value, "seed": seed, **scalar_metrics(summary)}


def scalar_metrics(summary: dict) -> dict:
    """Every number of a summary, dictionaries of numbers flattened to ``key_sub``."""
    out = {}
    for key, value in summary.items():
        if isinstance(value, bool) or key in ("seed",):
            continue
        if value is None or isinstance(value, (int, float)):
            out[key] = value
        elif isinstance(value, dict) and all(isinstance(v, (int, float, type(None)))
                                             for v in value.values()):
            out.update({f"{key}_{sub}": v for sub, v in value.items()})
    return out


def run_sweep(text: str, source: str, name: str, values: Iterable[float], seeds: Iterable[int],
              executor: Executor, *, overrides: dict | None = None,
              progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """Rows in grid order (value-major, then seed) whatever order the executor finishes."""
    jobs = [(text, source, dict(overrides or {}), name, float(v), int(s))
            for v in values for s in seeds]
    futures = [executor.submit(run_point, job) for job in jobs]
    rows = []
    for done, future in enumerate(futures, start=1):
        rows.append(future.result())
        if progress is not None:
            progress(done, len(futures))
    return rows


def write_csv(rows: list[dict], path: Path) -> Path:
    columns = list(dict.fromkeys(k for row in rows for k in row))
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    return path


def plot_sweep(rows: list[dict], name: str, metrics: list[str], path: Path) -> Path:
    """Each metric against the parameter: mean over seeds, min-max band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    key = name.split(".")[-1]
    values = sorted({row[key] for row in rows})
    fig, axes = plt.subplots(len(metrics), 1, figsize=(8, 2.8 * len(metrics)), sharex=True,
                             squeeze=False)
    for ax, metric in zip(axes[:, 0], metrics):
        data = [[row[metric] for row in rows if row[key] == v and row.get(metric) is not None]
                for v in values]
        mean = [np.mean(d) if d else np.nan for d in data]
        ax.fill_between(values, [min(d) if d else np.nan for d in data],
                        [max(d) if d else np.nan for d in data], alpha=0.25)
        ax.plot(values, mean, "o-", ms=3)
        ax.set_ylabel(metric)
        ax.set_yscale("log" if all(m > 0 for m in mean if np.isfinite(m)) else "linear")
    axes[-1, 0].set_xlabel(key)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
