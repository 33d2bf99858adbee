"""What the live services of a lockstep swarm run each period: Python opcodes by function.

    python tools/live_counts.py [--size 20] [--periods 1000] [--top 25]
                                [--services agent0 plant medium] [--base-port 23000]

A real swarm (``sitl.swarm.run``: plant, emulator and one agent per vehicle, each its own
process, real UDP) on the benchmark's static ring of ``--size`` vehicles, in lockstep.
Its children are forked from this process (the launcher's default on Linux), so the
loop they run, ``chaoslink.transport.serve``, is the one wrapped here: in each service
named, every opcode Python executes in it is counted by function (``sys.settrace`` with
``f_trace_opcodes``), and so are its garbage collections (``gc.callbacks``). It prints
per period of the run: opcodes in all, by file, and the ``--top`` functions.

Beside ``tools/replay.py`` and ``tools/footprint.py``, which replay one service's calls
in one process, this counts what the services do as processes: the loop, the
recording's checks and every wake-up, as many as the run had. The counts are of
Python's work, not its cost: a period over UDP costs 4 to 7 times what the same opcodes
cost with the caches warm (docs/PERFORMANCE.md, *Where an agent's period goes over
UDP*). Tracing makes every traced process several times slower, so the run's timing,
and with it how many datagrams a wake-up finds, is not the untraced run's.
"""

from __future__ import annotations

import argparse
import collections
import gc
import pickle
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tools"), str(ROOT)]

import bench_swarm

SERVICES = ("agent0", "plant", "medium")


def service_name(service) -> str:
    """``agent0`` … for an agent (its index), ``plant``, ``medium``; else its class."""
    kind = type(service).__name__
    if kind == "Agent":
        return f"agent{service.i}"
    return {"Plant": "plant", "Medium": "medium"}.get(kind, kind)


def counted(serve, wanted: set[str], out: Path):
    """``serve`` that counts the opcodes and collections of the services ``wanted``, each
    written to ``out`` / NAME.pickle when its loop ends."""

    def wrapper(service, transports, **options):
        name = service_name(service)
        if name not in wanted:
            return serve(service, transports, **options)
        opcodes: collections.Counter = collections.Counter()
        collections_run = [0, 0, 0]

        def trace(frame, event, arg):
            frame.f_trace_opcodes = True
            if event == "opcode":  # (every opcode: nothing here but the count)
                opcodes[frame.f_code] += 1
            return trace

        def collected(phase, info):
            if phase == "stop":
                collections_run[info["generation"]] += 1

        gc.callbacks.append(collected)
        sys.settrace(trace)
        try:
            return serve(service, transports, **options)
        finally:
            sys.settrace(None)
            gc.callbacks.remove(collected)
            by_function = collections.Counter()
            for code, n in opcodes.items():
                by_function[(Path(code.co_filename).name, code.co_name,
                             code.co_firstlineno)] += n
            with open(out / f"{name}.pickle", "wb") as f:
                pickle.dump({"opcodes": by_function, "collections": collections_run,
                             "periods": getattr(service, "tick", 0)}, f)

    return wrapper


def run(size: int, periods: int, services: set[str], work: Path, base_port: int = 23000
        ) -> dict[str, dict]:
    """Each service's counts from one lockstep run of the ring (by service name)."""
    from chaoslink import transport
    from sitl import swarm as sw
    from sitl.spawn import can_fork

    why = can_fork()
    if why is not None:  # its children would run a fresh serve, not the one counted
        raise SystemExit(f"live_counts: the launcher cannot fork its children: {why}")

    counts = work / "counts"
    counts.mkdir(parents=True, exist_ok=True)
    original = transport.serve
    transport.serve = counted(original, services, counts)
    try:
        scenario = bench_swarm.ring_scenario(size, work)
        sw.run(str(scenario), bench_swarm.sampled(periods), work / "run",
               sw.Options(realtime=False, time_scale=1.0, base_port=base_port,
                          start_method="fork"))
    finally:
        transport.serve = original
    out = {}
    for path in sorted(counts.glob("*.pickle")):
        with open(path, "rb") as f:
            out[path.stem] = pickle.load(f)
    return out


def report(name: str, figures: dict, top: int) -> None:
    periods = max(1, figures["periods"])
    opcodes = figures["opcodes"]
    by_file: collections.Counter = collections.Counter()
    for (file, _, _), n in opcodes.items():
        by_file[file] += n
    print(f"{name}: {sum(opcodes.values()) / periods:.0f} opcodes a period over "
          f"{figures['periods']} periods; garbage collections by generation "
          f"{figures['collections']}")
    print("  by file: " + ", ".join(f"{file} {n / periods:.0f}"
                                    for file, n in by_file.most_common(8)))
    for (file, function, line), n in opcodes.most_common(top):
        print(f"  {n / periods:9.1f}  {file}:{line} {function}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=20)
    parser.add_argument("--periods", type=int, default=1000)
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--services", nargs="+", default=list(SERVICES),
                        help="agent0 … agentN-1, plant, medium")
    parser.add_argument("--base-port", type=int, default=23000)
    args = parser.parse_args()
    if sys.platform != "linux":
        parser.error("the counts need the launcher to fork its children (Linux)")
    if args.size < 1 or args.periods < 60:
        parser.error("--size at least 1, --periods at least 60")
    began = time.monotonic()
    found = run(args.size, args.periods, set(args.services),
                Path(tempfile.mkdtemp(prefix="live-counts-")), args.base_port)
    print(f"lockstep ring of {args.size}, {args.periods} periods, traced "
          f"({time.monotonic() - began:.0f} s)")
    for name in args.services:
        if name in found:
            report(name, found[name], args.top)
        else:
            print(f"{name}: not counted (no such service in this swarm)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
