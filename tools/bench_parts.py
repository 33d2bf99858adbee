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

Then what a process's idle() costs on one wake-up (``--group``: agents in one process,
as ``--agents-per-process`` puts them; CPU of the calling thread):

- the longest wake-up when every agent's batch falls due at once (they start together)
  and when the emulator's is due: one send a wake-up (``chaoslink.agent.AgentGroup``,
  ``chaoslink.recording.Part``) beside the baseline, every send due in one call (what
  idle() did until 1c14e00 and 183932e);
- the tlogs: CPU a wake-up for the group's agents, two datagrams each a period and two
  wake-ups a period at 100 Hz, written out every ``TLOG_EVERY`` s (``Agent.idle``)
  beside the baseline, on every wake-up (until 9e5c246).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from chaoslink.agent import TLOG_EVERY, Agent, AgentGroup
from chaoslink.recording import (
    AgentPart,
    ChannelPart,
    PlantPart,
    agent_columns,
    plant_columns,
)
from chaoslink.runs import load_scenario
from sitl.medium import STATS, LinkStats, stats_row

sys.path.insert(0, str(ROOT / "tools"))
import bench_swarm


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


def _agents(count: int, work: Path, parts: list | None = None) -> list[Agent]:
    """``count`` real-time agents of bench_swarm's ring at 100 Hz (with ``parts``)."""
    scenario = load_scenario(str(bench_swarm.ring_scenario(count, work)),
                             bench_swarm.sampled(100, 0.01))
    return [Agent(scenario, i, lockstep=False, part=parts[i] if parts else None)
            for i in range(count)]


def longest_wakeup(parts: list, row: tuple, idle) -> tuple[float, int]:
    """ms of CPU of the longest ``idle()`` call (and how many calls) until every part's
    rows, one batch each and all due at once, are sent."""
    for part in parts:
        part.warm(0.0, *row)
        for k in range(5):
            part.add(k * 0.1, *row)
    longest, calls = 0.0, 0
    while any(part.rows or part.pending for part in parts):
        started = time.thread_time()
        idle()
        longest = max(longest, time.thread_time() - started)
        calls += 1
    for part in parts:
        part.close()
        for path in part.files:
            os.remove(path)
    return longest * 1e3, calls


def tlog_cost(count: int, work: Path, every: float, periods: int = 2000) -> float:
    """µs of CPU a wake-up of the group's idle() for its agents' tlogs: two datagrams an
    agent a period, two wake-ups a period of 10 ms; written out every ``every`` s."""
    files = [open(work / f"vehicle-{i}.tlog", "wb") for i in range(count)]  # noqa: SIM115
    agents = _agents(count, work)
    for agent, tlog in zip(agents, files, strict=True):
        agent.tlog = tlog
    frame = bytes(80)
    spent = 0.0
    for k in range(periods):
        for agent in agents:
            agent._log(frame)
            agent._log(frame)
        for wake in range(2):
            now = k * 0.01 + wake * 0.005
            started = time.thread_time()
            for agent in agents:
                if every == 0.0:  # the baseline: every wake-up
                    agent.tlog.flush()
                else:
                    agent.idle(now=now)
            spent += time.thread_time() - started
    for tlog in files:
        tlog.close()
    return spent / (2 * periods) * 1e6


def wakeups(group: int, sizes: list[int], repeats: int, work: Path) -> None:
    rng = np.random.default_rng(2)
    row = (rng.normal(size=3), 0.5, 0.7)
    print(f"\nidle(): CPU ms of the longest wake-up, everything due at once (median of "
          f"{repeats}; calls: wake-ups it takes)")
    print(f"{'due':<22} {'baseline (all in one)':>22} {'one send a wake-up':>19} "
          f"{'calls':>6}")
    base, ours, calls = [], [], 0
    for _ in range(repeats):
        parts = [AgentPart(work / f"a{i}.rrd", "bench", i, max_age=0.0)
                 for i in range(group)]
        base.append(longest_wakeup(parts, row, lambda parts=parts: [p.flush()
                                                                    for p in parts])[0])
        parts = [AgentPart(work / f"a{i}.rrd", "bench", i, max_age=0.0)
                 for i in range(group)]
        got, calls = longest_wakeup(parts, row, AgentGroup(_agents(group, work, parts)).idle)
        ours.append(got)
    print(f"{f'{group} agents a process':<22} {statistics.median(base):>22.2f} "
          f"{statistics.median(ours):>19.2f} {calls:>6}")
    for n in sizes:
        p = rng.normal(size=(n, 2)) * 50
        crow = (p, rng.random((n, n)), stats_row([LinkStats() for _ in range(n)]))
        base, ours = [], []
        for _ in range(repeats):
            part = ChannelPart(work / "c.rrd", "bench", stats=STATS, max_age=0.0)
            base.append(longest_wakeup([part], crow, part.flush)[0])
            part = ChannelPart(work / "c.rrd", "bench", stats=STATS, max_age=0.0)
            got, calls = longest_wakeup([part], crow, part.idle)
            ours.append(got)
        print(f"{f'emulator, N = {n}':<22} {statistics.median(base):>22.2f} "
              f"{statistics.median(ours):>19.2f} {calls:>6}")
    base = statistics.median(tlog_cost(group, work, 0.0) for _ in range(repeats))
    ours = statistics.median(tlog_cost(group, work, TLOG_EVERY) for _ in range(repeats))
    print(f"\ntlogs of {group} agents: CPU µs a wake-up (2 datagrams an agent a period, 2 "
          f"wake-ups a period), median of {repeats}")
    print(f"{'every wake-up':>14} {f'every {TLOG_EVERY * 1e3:g} ms':>12} {'ratio':>7}")
    print(f"{base:>14.1f} {ours:>12.1f} {base / ours:>6.1f}×")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 20])
    parser.add_argument("--rows", type=int, default=2000)
    parser.add_argument("--batch", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--group", type=int, default=25,
                        help="agents in one process, for idle()'s wake-ups (default 25)")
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
    wakeups(args.group, args.sizes, args.repeats, work)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
