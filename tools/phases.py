"""Where each swarm process's CPU goes in real time, phase by phase of its loop.

    python tools/phases.py [--size 40] [--per-process N/2] [--duration 15] [--root DIR]

Runs bench_swarm's static ring of ``--size`` vehicles in real time at 100 Hz (plant,
channel emulator and agent processes over UDP on loopback, as ``tools/load.py`` does)
with every process's loop (``chaoslink.transport.serve``) timed: the CPU of its thread
in each call of the service (``on_datagram``, ``on_timer``, ``idle``, ``deadline``,
``passive``, ``done``) and of its links (``read_stamped``, ``read``, ``send``), and the
longest wake-up's CPU (``worst``: the most a process kept its own datagrams waiting).
It prints per process µs of CPU per exchange period and phase, and calls per period;
the worst wake-up is taken after the loop's first ``SETTLE`` s (start-up and the clock's
start cost what they cost once).

The timing is put in from outside, in this process before the launcher forks the
children (they inherit it), so ``--root`` runs another checkout's code the same way (a
``git worktree``): the same figures for the commit before a change, side by side when
interleaved by hand. The wrappers cost a little of their own (about 1 µs a call); the
phases' shares are what to compare, and the totals only between runs of this tool.
Below the table: each process's threads and resident memory as its loop ended.
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SERVICE = ("on_datagram", "on_timer", "idle", "deadline", "passive", "done")
LINK = ("read_stamped", "read", "send")
SETTLE = 5.0  # s of each loop before its worst wake-up counts (start-up, the clock's start)


class Timed:
    """``target`` with ``names`` timed into ``spent`` (CPU s) and ``calls``."""

    def __init__(self, target, names, spent: collections.Counter,
                 calls: collections.Counter) -> None:
        self._target = target
        for name in names:
            method = getattr(target, name, None)
            if method is not None:
                setattr(self, name, self._timed(name, method, spent, calls))

    @staticmethod
    def _timed(name, method, spent, calls):
        @functools.wraps(method)
        def timed(*args, **kw):
            started = time.thread_time()
            try:
                return method(*args, **kw)
            finally:
                spent[name] += time.thread_time() - started
                calls[name] += 1
        return timed

    def __getattr__(self, name):
        return getattr(self._target, name)


def _footprint() -> dict:
    """This process's threads and resident memory (Linux /proc), as its loop ends."""
    try:
        status = dict(line.split(":", 1) for line in
                      Path("/proc/self/status").read_text().splitlines() if ":" in line)
        return {"threads": int(status["Threads"]),
                "rss_mb": int(status["VmRSS"].split()[0]) / 1024}
    except (OSError, KeyError, ValueError):
        return {}


def install(transport_module, out: Path) -> None:
    """Time every ``serve`` loop started from now on (in this process and its forks);
    each writes ``out/<kind>-<pid>.json`` when it ends."""
    serve = transport_module.serve

    def timed_serve(service, transports, **kw):
        spent, calls = collections.Counter(), collections.Counter()
        worst = [0.0]
        timed = Timed(service, SERVICE, spent, calls)
        on_timer = timed.on_timer

        def wake(now):  # a wake-up ends with on_timer (and idle): its CPU since the last
            result = on_timer(now)
            mark = time.thread_time()
            if time.monotonic() > steady:
                worst[0] = max(worst[0], mark - wake.last)
            wake.last = mark
            return result
        wake.last = time.thread_time()
        steady = time.monotonic() + SETTLE
        timed.on_timer = wake
        links = {name: Timed(t, LINK, spent, calls) for name, t in transports.items()}
        started = time.thread_time()
        try:
            return serve(timed, links, **kw)
        finally:
            kind = type(service).__name__
            (out / f"{kind}-{os.getpid()}.json").write_text(json.dumps({
                "kind": kind, "total": time.thread_time() - started, "worst": worst[0],
                "spent": spent, "calls": calls, **_footprint()}))

    transport_module.serve = timed_serve


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=40)
    parser.add_argument("--per-process", type=int, help="agents a process (default N/2)")
    parser.add_argument("--duration", type=float, default=15.0, help="wall s")
    parser.add_argument("--root", type=Path, default=ROOT,
                        help="the checkout whose code runs (default: this one)")
    args = parser.parse_args()
    root = args.root.resolve()
    sys.path[:0] = [str(root / "tools"), str(root / "tests"), str(root)]
    import bench_swarm

    from chaoslink import transport

    work = Path(tempfile.mkdtemp(prefix="phases-"))
    out = work / "phases"
    out.mkdir()
    install(transport, out)
    per = args.per_process or max(1, args.size // 2)
    run = bench_swarm.swarm_rate(bench_swarm.ring_scenario(args.size, work), 0, 24000,
                                 work / "run", realtime=True, duration=args.duration,
                                 exchange=0.01, per_process=per)
    rt = run["summary"]["swarm"]["realtime"]
    periods = rt["periods"] / args.size  # every agent's periods, counted once
    print(f"{args.size} vehicles at 100 Hz, {per} agents a process, {args.duration:g} s, "
          f"code of {root}: p50 {rt['latency_ms_p50']:.2f} ms, p99 "
          f"{rt['latency_ms_p99']:.2f} ms, missed {rt['missed_deadlines']} of {rt['periods']}")
    print("CPU µs per period (this tool's timing of each loop; calls per period in "
          "brackets); worst: the longest wake-up, ms")
    names = SERVICE + LINK
    print(f"{'process':<12} {'all':>6} " + " ".join(f"{n:>14}" for n in names) +
          f" {'worst':>6}")
    loops = [json.loads(path.read_text()) for path in sorted(out.glob("*.json"))]
    for got in loops:
        cells = [f"{got['spent'].get(n, 0) / periods * 1e6:>6.0f} "
                 f"({got['calls'].get(n, 0) / periods:>5.1f})" for n in names]
        print(f"{got['kind']:<12} {got['total'] / periods * 1e6:>6.0f} " + " ".join(cells) +
              f" {got['worst'] * 1e3:>6.2f}")
    print("\nthreads and resident memory of each process as its loop ended:")
    for got in loops:
        if "threads" in got:
            print(f"{got['kind']:<12} {got['threads']:>4} threads {got['rss_mb']:>8.1f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
