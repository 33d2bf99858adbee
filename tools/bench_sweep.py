"""Benchmark of the sweep: the formation w grid (31 values x 3 seeds), serial vs the pool.

    python tools/bench_sweep.py [--workers 2]

Both runs use the same code path (a ProcessPoolExecutor), with 1 worker and with
``--workers``; the rows must be identical, and the ratio of the wall times is printed.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from chaoslink.sweep import run_sweep

ROOT = Path(__file__).resolve().parents[1]


def timed(workers: int) -> tuple[float, list[dict]]:
    text = (ROOT / "chaoslink" / "scenarios" / "formation.toml").read_text()
    values = [round(0.1 * k, 1) for k in range(31)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        pool.submit(int).result()  # start the workers before the clock
        started = time.perf_counter()
        rows = run_sweep(text, "formation.toml", "w", values, [1, 2, 3], pool)
        return time.perf_counter() - started, rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    serial, rows_serial = timed(1)
    parallel, rows_parallel = timed(args.workers)
    if rows_serial != rows_parallel:
        raise SystemExit("the pool gave different rows than the serial run")
    print(f"formation w sweep, 31 values x 3 seeds = {len(rows_serial)} runs of 250 time units")
    print(f"  1 worker (serial)   {serial:6.1f} s")
    print(f"  {args.workers} workers (pool)    {parallel:6.1f} s")
    print(f"  ratio               {serial / parallel:.2f}x   (rows identical)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
