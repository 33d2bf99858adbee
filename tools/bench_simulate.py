"""Benchmark of the in-process simulator, side by side with its baseline in one run.

    python tools/bench_simulate.py [--repeats 3] [--skip-baseline] [--skip-compile]

1. five-robots (800 time units, dt 0.01): the whole run — set-up, compiled
   integration, summary and the written recording — median of ``--repeats``.
2. The baseline a user would write: ``scipy.integrate.solve_ivp`` (RK45,
   rtol 1e-8, atol 1e-10) on the same equations, with chaoslink's own NumPy
   functions inside the right-hand side (gains with line of sight, a range scan at
   every evaluation, leader attraction, the adaptive law). Run once: it is slow.
3. Agent-steps per second on random geometric networks of N = 10, 100, 1000 fixed
   nodes (mean degree ~ 10, continuous coupling, 20 time units).
4. The one-off cost of compiling the kernel, in a fresh process with an empty cache.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from chaoslink import Channel, Scenario, load
from chaoslink import estimator as est
from chaoslink.channel import gains
from chaoslink.motion import control, repulsion, scan
from chaoslink.oscillators import output
from chaoslink.runs import build_summary, write_run
from chaoslink.scenario import Agents
from chaoslink.simulate import prepare


def five_robots_once(out: Path) -> dict:
    from chaoslink.kernel import run_compiled

    sc = load("five-robots")
    started = time.perf_counter()
    setup = prepare(sc)
    prepared = time.perf_counter()
    trace = run_compiled(setup)
    integrated = time.perf_counter()
    summary = build_summary(trace)
    summarized = time.perf_counter()
    write_run(out, trace, summary, scenario_text="", overrides={})
    done = time.perf_counter()
    return {"total": done - started, "simulate": integrated - started,
            "kernel": integrated - prepared, "summary": summarized - integrated,
            "recording": done - summarized}


def baseline_solve_ivp() -> float:
    from scipy.integrate import solve_ivp

    sc = load("five-robots")
    setup = prepare(sc)
    count, dim = sc.n_agents, sc.oscillator.dim
    init = setup.initial
    y0 = np.concatenate([init.p.ravel(), init.v.ravel(), init.x.ravel(), init.m, init.n])
    cut = np.cumsum([2 * count, 2 * count, dim * count, count])

    def rhs(t, y):
        p, v, x, m, n = np.split(y, cut)
        p, v, x = p.reshape(count, 2), v.reshape(count, 2), x.reshape(count, dim)
        a = gains(p, sc.obstacles, sc.channel)
        r = a @ output(x)
        ranges, directions = scan(p, v, sc.motion.sensor, sc.obstacles)
        u = control(t, p, v, repulsion(ranges, directions, sc.motion), setup.offsets, sc.motion)
        dx, dm, dn = est.rhs(sc.oscillator, sc.estimator, x, m, n, r)
        return np.concatenate([v.ravel(), u.ravel(), dx.ravel(), dm, dn])

    started = time.perf_counter()
    solution = solve_ivp(rhs, (0.0, sc.duration), y0, method="RK45", rtol=1e-8, atol=1e-10,
                         t_eval=np.arange(0.0, sc.duration + 1e-9, sc.record_interval))
    elapsed = time.perf_counter() - started
    if not solution.success:
        raise RuntimeError(solution.message)
    return elapsed


def geometric_network(count: int, seed: int = 0) -> Scenario:
    rng = np.random.default_rng(seed)
    side = np.sqrt(count) * 10.0            # density 1 node per 100 units^2
    radius = np.sqrt(10.0 / np.pi) * 10.0   # mean degree ~ 10
    positions = rng.uniform(0.0, side, (count, 2))
    return Scenario(name=f"geometric-{count}", agents=Agents(positions=tuple(map(tuple, positions)),
                                                              m0=0.0, n0=1e-3),
                    duration=20.0, dt=0.01, record_interval=20.0,
                    channel=Channel(range_max=radius))


def agent_steps_per_second(count: int, repeats: int) -> tuple[float, int]:
    from chaoslink.kernel import run_compiled

    setup = prepare(geometric_network(count))
    links = int((setup.base_gains > 0).sum())
    run_compiled(setup, record_gains=False)  # load the compiled code
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        run_compiled(setup, record_gains=False)
        times.append(time.perf_counter() - started)
    return count * setup.n_steps / statistics.median(times), links // count


def compile_seconds() -> float:
    with tempfile.TemporaryDirectory() as cache:
        code = ("import time, chaoslink, chaoslink.kernel as K\n"
                "from chaoslink.simulate import prepare\n"
                "s = prepare(chaoslink.load('static-five'))\n"
                "t = time.perf_counter(); K.run_compiled(s); print(time.perf_counter() - t)")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             env={**os.environ, "NUMBA_CACHE_DIR": cache}, check=True)
        return float(out.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-baseline", action="store_true")
    parser.add_argument("--skip-compile", action="store_true")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        five_robots_once(Path(tmp) / "warm")  # load the compiled kernel once
        runs = [five_robots_once(Path(tmp) / f"run{k}") for k in range(args.repeats)]
    med = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
    print("five-robots, 800 time units, dt 0.01 (80 000 RK4 steps, 5 agents)")
    print(f"  chaoslink (numba)  total {med['total']:.3f} s  = set-up + integration "
          f"{med['simulate']:.3f} s (kernel {med['kernel']:.3f} s) + summary "
          f"{med['summary']:.3f} s + recording {med['recording']:.3f} s   "
          f"[median of {args.repeats}]")
    if not args.skip_baseline:
        base = baseline_solve_ivp()
        print(f"  solve_ivp baseline  {base:.2f} s   [one run]")
        print(f"  ratio               {base / med['total']:.1f}x (whole run)   "
              f"{base / med['simulate']:.1f}x (integration)")
    print("\nrandom geometric networks, continuous coupling, 20 time units (2000 steps)")
    for count in (10, 100, 1000):
        rate, degree = agent_steps_per_second(count, args.repeats)
        print(f"  N = {count:5d}  mean degree {degree:3d}   {rate / 1e6:8.2f} M agent-steps/s")
    if not args.skip_compile:
        print(f"\nfirst run in a fresh environment compiles the kernel: {compile_seconds():.1f} s "
              "(cached on disk afterwards)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
