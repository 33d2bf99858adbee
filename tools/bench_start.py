"""Swarm start-up: children forked from the launcher (the default) vs fresh interpreters.

    python tools/bench_start.py [--runs 5] [--scenario static-five] [--duration 1]

Runs ``chaoslink swarm SCENARIO --duration D`` (lockstep) ``--runs`` times with each
``--start-method``, interleaved (fork, exec, fork, ...), and prints per method the
median of

* *to first period*: from starting the launcher to the plant's log line "simulation
  clock starts" (every part imported, built, connected, every vehicle armed and in its
  guided mode);
* *total*: the launcher's whole run, to its exit (the run itself, the emulator's
  linger, merging the recording parts and the summary included);
* CPU seconds of the launcher and all its children (user + system; the launcher waits
  for its children, so ``os.times`` counts them);

and the ratios exec / fork. Ports from 26500 (``--base-port``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

MARK = "simulation clock starts"


def one(method: str, args, port: int) -> tuple[float, float]:
    """(to first period, total) in s of wall time, for one run."""
    out = Path(tempfile.mkdtemp(prefix=f"start-{method}-"))
    started = time.time()
    result = subprocess.run([sys.executable, "-m", "chaoslink.cli", "swarm", args.scenario,
                             "--duration", str(args.duration), "--start-method", method,
                             "--base-port", str(port), "--no-progress", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            check=False)
    total = time.time() - started
    if result.returncode != 0:
        raise SystemExit(f"{method}: exit {result.returncode}\n{result.stderr[-2000:]}")
    line = next(t for t in (out / "logs" / "plant.log").read_text().splitlines() if MARK in t)
    first = datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp() - started
    return first, total


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--scenario", default="static-five")
    parser.add_argument("--duration", type=float, default=1.0)
    parser.add_argument("--base-port", type=int, default=26500)
    args = parser.parse_args()
    figures: dict[str, list[tuple[float, float, float]]] = {"fork": [], "exec": []}
    for k in range(args.runs):
        for method, rows in figures.items():
            before = os.times()
            first, total = one(method, args, args.base_port + 100 * (k % 5))
            after = os.times()
            cpu = (after.children_user - before.children_user
                   + after.children_system - before.children_system)
            rows.append((first, total, cpu))
            print(f"run {k + 1} {method:4s}  to first period {first:5.2f} s  total "
                  f"{total:5.2f} s  cpu {cpu:5.2f} s", flush=True)
    print(f"\n{args.scenario}, --duration {args.duration:g}, lockstep, {args.runs} runs each, "
          "medians")
    print(f"{'':6s} {'to first period':>16s} {'total':>8s} {'cpu':>8s}")
    med = {m: [statistics.median(col) for col in zip(*rows, strict=True)]
           for m, rows in figures.items()}
    for method, (first, total, cpu) in med.items():
        print(f"{method:6s} {first:14.2f} s {total:6.2f} s {cpu:6.2f} s")
    print(f"{'exec/fork':6s} {med['exec'][0] / med['fork'][0]:14.2f}x "
          f"{med['exec'][1] / med['fork'][1]:6.2f}x {med['exec'][2] / med['fork'][2]:6.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
