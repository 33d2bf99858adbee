"""Benchmark of the swarm's recording parts, side by side with their baseline in one run.

    python tools/bench_parts.py [--sizes 5 20] [--rows 2000] [--batch 50]

CPU time (user + system, every thread: Rerun encodes and writes on its own) per row
added to a part, batches of ``--batch`` rows:

- the parts as the swarm writes them (``chaoslink.recording``: one wide entity a batch
  per agent, per plant, and the emulator's channel entities);
- the baseline: the same rows through the layout's own writers (``agent_columns``,
  ``plant_columns``: one send per signal, 5 a batch for an agent and 2 N + 1 for the
  plant), which is what the parts sent before they were compact.

Each row is a period's sample: an agent's x, σ and ρ; the plant's N positions; the
emulator's positions, gains and link statistics.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from chaoslink.recording import (
    AgentPart,
    ChannelPart,
    PlantPart,
    agent_columns,
    plant_columns,
)
from sitl.medium import STATS, LinkStats, stats_row


class LayoutAgentPart(AgentPart):
    """The baseline: an agent's rows sent as the layout's entities, one send each."""

    def sends(self, t, x, sigma, rho):
        return [(agent_columns, self.index, t, np.array(x), np.array(sigma), np.array(rho))]


class LayoutPlantPart(PlantPart):
    """The baseline: the plant's rows sent as the layout's entities, one send each."""

    def sends(self, t, p, leader):
        return [(plant_columns, t, np.array(p, dtype=np.float64), None)]


def cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def per_row(part, row: tuple, rows: int) -> float:
    """µs of CPU per row added (and sent when its batch is full), the part closed after."""
    part.warm(0.0, *row)
    started = cpu()
    for k in range(rows):
        part.add(k * 0.1, *row)
        part.idle()
    spent = cpu() - started
    part.close()
    for path in part.files:
        os.remove(path)
    return spent / rows * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 20])
    parser.add_argument("--rows", type=int, default=2000)
    parser.add_argument("--batch", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-parts-"))
    rng = np.random.default_rng(1)
    kw = {"batch": args.batch, "max_age": 1e9}  # batches by rows only: the same for both
    print(f"CPU µs per recorded row (user + system, every thread), batches of {args.batch} "
          f"rows, {args.rows} rows, median of {args.repeats}")
    print(f"{'part':<10} {'N':>4} {'baseline (a send per signal)':>30} {'swarm (compact)':>16} "
          f"{'ratio':>7}")
    x = rng.normal(size=3)
    cases = [("agent", 1, lambda: LayoutAgentPart(work / "a.rrd", "bench", 0, **kw),
              lambda: AgentPart(work / "a.rrd", "bench", 0, **kw), (x, 0.5, 0.7))]
    for n in args.sizes:
        p = rng.normal(size=(n, 2)) * 50
        cases.append(("plant", n,
                      lambda n=n: LayoutPlantPart(work / "p.rrd", "bench",
                                                  indices=list(range(n)), **kw),
                      lambda n=n: PlantPart(work / "p.rrd", "bench", indices=list(range(n)),
                                            **kw), (p, None)))
        cases.append(("emulator", n, None,
                      lambda: ChannelPart(work / "c.rrd", "bench", stats=STATS, **kw),
                      (p, rng.random((n, n)), stats_row([LinkStats() for _ in range(n)]))))
    for name, n, baseline, ours, row in cases:
        base = [per_row(baseline(), row, args.rows) for _ in range(args.repeats)] \
            if baseline is not None else None
        swarm = [per_row(ours(), row, args.rows) for _ in range(args.repeats)]
        b = statistics.median(base) if base else None
        s = statistics.median(swarm)
        baseline_text = f"{b:.1f}" if b else "(compact before)"
        ratio = f"{b / s:.1f}×" if b else ""
        print(f"{name:<10} {n:>4} {baseline_text:>30} {s:>16.1f} {ratio:>7}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
