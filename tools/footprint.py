"""What one service's period costs, counted rather than timed: instructions and cache misses.

    python tools/footprint.py TAPE [--service agent0] [--calls 1000] [--evict 2]
    python tools/footprint.py TAPE --roots /path/to/baseline-checkout .

``TAPE`` is a lockstep run kept by ``tools/replay.py record``. Its calls on one service
(plant, emulator or agent 0) are replayed under Valgrind's callgrind with its cache
simulator set to this machine's first-level caches and its 1 MiB second-level cache as
the last level; only the replayed calls are counted (a client request, from a small C
helper built on first use). Before each call 2 MiB are written (``--evict``): over UDP
the other processes have run on this core in between, and a period starts on a
second-level cache that holds nothing of it. The misses counted are then the lines a
period brings in: what it pays from the shared third level at a good hour, from memory
at a slow one. The writes' own counts are taken in a run with no calls and subtracted.

Why counts: on this machine the wall time of the same replay moves twofold with the
hour (``tools/replay.py``'s figures), which buries changes of a few per cent. The counts
do not move with it: hash seed 0, no address randomisation (``setarch -R``), and each
checkout's numba kernels compiled and cached first, by an uncounted run of the same calls
under valgrind (which shows numba another CPU, so a native run would not do: a run that
compiled them itself counted 0.8 % off one that loaded them); two runs of the
same code agree to 0.05 % or better. ``--roots`` runs each checkout's code (its
``chaoslink`` and ``sitl`` first on the path) on the same tape, side by side, in one
run. Needs ``valgrind`` and a C compiler (Debian: ``apt install valgrind gcc``); one run
of 1000 calls takes about a minute, two run at once.

It is made for an agent, which over UDP wakes once or twice a period for one datagram
each. The plant and the emulator read a wake-up's datagrams in a row, one call each on
the tape: their instructions are counted right, their misses overstated (the writes come
before every call, not every wake-up).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import ctypes
import gc
import os
import pickle
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HELPER_C = """#include <valgrind/callgrind.h>
void start(void) { CALLGRIND_ZERO_STATS; CALLGRIND_START_INSTRUMENTATION; }
void stop(void) { CALLGRIND_STOP_INSTRUMENTATION; CALLGRIND_DUMP_STATS; }
"""
# this machine: L1i 32 KiB 8-way, L1d 48 KiB 12-way, L2 1 MiB 16-way (lscpu, sysfs)
CACHES = ["--I1=32768,8,64", "--D1=49152,12,64", "--LL=1048576,16,64"]
EVENTS = ("Ir", "Dr", "Dw", "I1mr", "D1mr", "D1mw", "ILmr", "DLmr", "DLmw")
WARM = 200  # calls replayed uncounted first: the kernel's first call, the first datagrams


def helper(work: Path) -> Path:
    """The client-request helper, compiled once into ``work``."""
    lib = work / "libfootprint.so"
    if not lib.exists():
        source = work / "footprint.c"
        source.write_text(HELPER_C)
        compiler = shutil.which("cc") or shutil.which("gcc")
        if compiler is None:
            raise SystemExit("footprint: needs a C compiler (apt install gcc)")
        subprocess.run([compiler, "-O1", "-shared", "-fPIC", "-o", str(lib), str(source)],
                       check=True)
    return lib


class _Discard:
    """A socket whose sends go nowhere: the limit's agent counted without system calls,
    as the swarm's agent is (the tape's bus has none)."""

    def sendto(self, data: bytes, address) -> int:
        return len(data)


class _Limit:
    """The benchmark's limit agent (``bench_swarm._LimitAgent``: decode each datagram,
    pack the setpoint and the sample when their inputs are in) on the tape's datagrams."""

    def __init__(self, periods: int) -> None:
        import bench_swarm
        from pymavlink.dialects.v20 import common as mavlink

        from chaoslink.protocol import decode_lean

        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        # (its first two sends, at construction, go to the limit's ports, where nothing
        # listens when no benchmark runs)
        medium = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.agent = bench_swarm._LimitAgent(0, 26000, 26010, mav, bench_swarm.TX_VALUES,
                                             medium)
        self.agent.vehicle.close()
        medium.close()
        self.agent.vehicle = self.agent.medium = _Discard()
        self.mav, self.periods = mav, periods
        self.decode = decode_lean  # the swarm's, as bench_swarm's limit decodes

    def on_datagram(self, link, data, peer, now):
        self.agent.on_message(self.decode(data, self.mav))
        for sample in self.agent.advance(self.periods):  # (a process of one: each its own)
            self.agent.medium.sendto(sample, self.agent.medium_addr)

    def on_timer(self, now):
        return None


def child(tape_path: Path, service: str, calls: int, evict_mib: float, lib: Path,
          noop: bool, limit: bool = False) -> None:
    """Inside valgrind: replay ``calls`` calls of ``service``, counted, each after the
    eviction (or the eviction alone: ``noop``; the limit's agent instead: ``limit``)."""
    sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tools")]
    import numpy as np
    import replay

    tape = pickle.loads(tape_path.read_bytes())
    sc = replay.scenario(tape["size"], tape["periods"], tape["scenario"])
    target = _Limit(tape["periods"]) if limit else replay.services(sc)[service]
    taped = tape["calls"][service]
    if len(taped) < WARM + calls:
        raise SystemExit(f"footprint: the tape has {len(taped)} calls of {service}, fewer than "
                         f"{WARM} + {calls}")
    on_datagram, on_timer = target.on_datagram, target.on_timer
    for kind, args, _ in taped[:WARM]:
        on_datagram(*args) if kind == "datagram" else on_timer(*args)
    buffer = np.zeros(int(evict_mib * 2**20) // 8)
    counted = taped[WARM:WARM + calls]
    vg = ctypes.CDLL(str(lib))
    gc.collect()
    gc.disable()  # a collection would land in one variant's count and not the other's
    vg.start()
    for kind, args, _ in counted:
        buffer[::8] += 1.0  # one store per 64-byte line
        if not noop:
            on_datagram(*args) if kind == "datagram" else on_timer(*args)
    vg.stop()


def _env(code_root: Path | None) -> dict[str, str]:
    """A child's environment: hash seed 0, ``code_root``'s packages first on the path."""
    env = dict(os.environ, PYTHONHASHSEED="0")
    if code_root is not None:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(code_root),
                                                          env.get("PYTHONPATH")]))
    return env


def _child(tape: Path, service: str, calls: int, evict: float, lib: Path,
           mode: str = "") -> list[str]:
    """The command line of one replay in a child (:func:`child`), under whatever tool."""
    return [sys.executable, "-P", str(Path(__file__).resolve()), str(tape), "--child",
            "--service", service, "--calls", str(calls), "--evict", str(evict),
            "--helper", str(lib), *([f"--{mode}"] if mode else [])]


def measure(index: int, code_root: Path | None, tape: Path, service: str, calls: int,
            evict: float, lib: Path, work: Path, mode: str = "") -> dict[str, int]:
    """Callgrind's totals for one replay (``code_root``: whose chaoslink and sitl)."""
    out = work / f"callgrind-{index}"
    env = _env(code_root)
    command = ["setarch", "-R", "valgrind", "--tool=callgrind", "--instr-atstart=no",
               "--cache-sim=yes", *CACHES, f"--callgrind-out-file={out}",
               *_child(tape, service, calls, evict, lib, mode)]
    done = subprocess.run(command, env=env, capture_output=True, text=True, cwd=work,
                          check=False)
    dumps = sorted(work.glob(out.name + ".*"))
    if done.returncode != 0 or not dumps:
        raise SystemExit(f"footprint: valgrind failed ({done.returncode}):\n"
                         f"{done.stderr[-2000:]}")
    for line in dumps[-1].read_text().splitlines():
        if line.startswith("totals:"):
            return dict(zip(EVENTS, map(int, line.split()[1:])))
    raise SystemExit(f"footprint: no totals in {dumps[-1]}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("tape", type=Path)
    parser.add_argument("--service", default="agent0", choices=("plant", "medium", "agent0"))
    parser.add_argument("--calls", type=int, default=1000)
    parser.add_argument("--evict", type=float, default=2.0, metavar="MIB")
    parser.add_argument("--roots", type=Path, nargs="+", default=[None],
                        help="checkouts whose code to count, side by side (default: this one)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--noop", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--limit", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--helper", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.tape.resolve(), args.service, args.calls, args.evict, args.helper,
              args.noop, args.limit)
        return 0
    tape = args.tape.resolve()
    if not tape.is_file():
        raise SystemExit(f"footprint: no tape at {args.tape} (make one with "
                         "tools/replay.py record)")
    if args.calls < 1:
        raise SystemExit(f"footprint: --calls must be at least 1, got {args.calls}")
    for root in args.roots:
        if root is not None and not (root / "chaoslink").is_dir():
            raise SystemExit(f"footprint: {root} is not a checkout (no chaoslink/ in it)")
    try:
        tape_calls = pickle.loads(tape.read_bytes())
        periods = tape_calls["periods"] * args.calls / len(tape_calls["calls"][args.service])
    except (pickle.UnpicklingError, EOFError, KeyError, TypeError, ZeroDivisionError):
        raise SystemExit(f"footprint: {args.tape} is not a tape of tools/replay.py "
                         "record") from None
    if shutil.which("valgrind") is None or shutil.which("setarch") is None:
        raise SystemExit("footprint: needs valgrind and setarch (apt install valgrind)")
    work = Path(tempfile.mkdtemp(prefix="footprint-"))
    try:
        return _report(args, tape, periods, helper(work), work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def warm(code_root: Path | None, tape: Path, service: str, calls: int, lib: Path,
         work: Path) -> None:
    """The calls of ``service`` on ``code_root``'s code, not counted: every numba kernel
    (and signature) they use compiled and cached before the counted runs. A run that
    compiles and one that loads the cache count differently (0.5-0.8 % apart in a clean
    clone's CI; two runs on a warm cache agree to the instruction). It runs under
    valgrind too (``--tool=none``): valgrind shows the program another CPU (``haswell``
    here, not the host's ``znver5``), numba keys its cache by CPU, and a native warm-up
    fills the cache for a CPU the counted runs never see."""
    env = _env(code_root)
    done = subprocess.run(["setarch", "-R", "valgrind", "--tool=none", "-q",
                           *_child(tape, service, calls, 0, lib)], env=env,
                          capture_output=True, text=True, cwd=work, check=False)
    if done.returncode != 0:
        raise SystemExit(f"footprint: the warm-up failed ({done.returncode}):\n"
                         f"{done.stderr[-2000:]}")


def _report(args, tape: Path, periods: float, lib: Path, work: Path) -> int:
    runs = [(None, "noop")] + [(root.resolve() if root else None, "") for root in args.roots]
    if args.service == "agent0":
        runs.append((None, "limit"))  # the benchmark's baseline, on the same datagrams
    for root in dict.fromkeys(root for root, _ in runs):  # each checkout once, in turn
        warm(root, tape, args.service, args.calls, lib, work)
    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        totals = list(pool.map(lambda k: measure(k, runs[k][0], tape, args.service,
                                                 args.calls, args.evict, lib, work,
                                                 runs[k][1]), range(len(runs))))
    base = totals[0]
    print(f"{args.service}: {args.calls} calls ({periods:.0f} periods) of {args.tape}, each "
          f"after {args.evict:g} MiB written; counts per period, the writes' own taken out")
    print(f"{'code':40s} {'instructions':>12s} {'L1 misses':>10s} {'L2 misses':>10s} "
          f"{'of code':>8s} {'of data':>8s}")
    for (root, mode), total in zip(runs[1:], totals[1:]):
        d = {k: (total[k] - base[k]) / periods for k in EVENTS}
        l1 = d["I1mr"] + d["D1mr"] + d["D1mw"]
        code, data = d["ILmr"], d["DLmr"] + d["DLmw"]
        name = "the limit's agent (tools/bench_swarm.py)" if mode == "limit" else \
            str(root) if root else f"{ROOT} (this checkout)"
        print(f"{name[-40:]:40s} {d['Ir']:12.0f} {l1:10.0f} {code + data:10.0f} {code:8.0f} "
              f"{data:8.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
