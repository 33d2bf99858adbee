"""CPU time per exchange period of each swarm service, in memory (no sockets, no scheduler).

    python tools/profile_services.py [--sizes 5 20] [--periods 1000] [--evict 64]

Plant, channel emulator and agents are wired on the tests' in-memory bus
(``tests/bus.py``) on bench_swarm's static rings, in lockstep; each service's
``on_datagram``/``on_timer``/``idle`` is timed. Beside ``tools/bench_swarm.py`` (the
same services as processes over UDP) the difference is what the operating system
costs: syscalls, wake-ups, context switches and cold caches.

Each size runs twice: warm (one process, its caches hot), and with the caches evicted
(``--evict`` MiB written, untimed, whenever the bus turns from one service to another:
where, over UDP, another process would have run between the two on this core). The
default, 64 MiB, is more than all of this machine's caches: every switch starts cold,
the most the services' own work can cost when they run as processes (which pay their
system calls and loops on top); the evicted runs are 200 periods (the cost per period
does not drift, and writing 64 MiB a switch takes minutes).
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tools")]

import bench_swarm
from bus import Bus

from chaoslink.agent import Agent
from chaoslink.runs import load_scenario
from sitl.medium import Medium
from sitl.plant import Plant


class Evictor:
    """Writes ``mib`` MiB, one store per cache line, when called for another service
    than the last: what it had in the caches is gone, as after a context switch."""

    def __init__(self, mib: float) -> None:
        self.buffer = np.zeros(int(mib * 2**20) // 8) if mib > 0 else None
        self.last: object = None

    def __call__(self, service: object) -> None:
        if self.buffer is not None and service is not self.last:
            self.buffer[::8] += 1.0  # 8 doubles: one 64-byte line
        self.last = service


class Timed:
    """A service whose callbacks add their time to ``spent[name]``."""

    def __init__(self, name: str, service, spent: collections.Counter,
                 evict: Evictor) -> None:
        self.name, self.service, self.spent, self.evict = name, service, spent, evict

    def __getattr__(self, attr: str):
        method = getattr(self.service, attr)
        if attr not in ("on_datagram", "on_timer", "idle"):
            return method

        def timed(*args):
            self.evict(self.service)
            start = time.perf_counter()
            try:
                return method(*args)
            finally:
                self.spent[self.name] += time.perf_counter() - start
        return timed


def profile(count: int, periods: int, work: Path, evict: float = 0.0) -> dict[str, float]:
    """µs of CPU per exchange period: plant, medium, and per agent (``evict``: MiB
    written between two different services' calls; 0: none)."""
    scenario = load_scenario(str(bench_swarm.ring_scenario(count, work)),
                             bench_swarm.sampled(periods))
    spent: collections.Counter = collections.Counter()
    evictor = Evictor(evict)
    bus = Bus()
    medium = Medium(scenario)
    agents = [Agent(scenario, i) for i in range(count)]
    bus.swarm(Timed("plant", Plant(scenario, clock_start=0.0), spent, evictor),
              Timed("medium", medium, spent, evictor),
              [Timed("agent", agent, spent, evictor) for agent in agents])
    bus.run(lambda: all(a.done() for a in agents) and medium.finished, max_time=1e5)
    return {"plant": spent["plant"] / periods * 1e6, "medium": spent["medium"] / periods * 1e6,
            "agent": spent["agent"] / periods / count * 1e6}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 20])
    parser.add_argument("--periods", type=int, default=1000)
    parser.add_argument("--evict", type=float, default=64.0, metavar="MIB",
                        help="MiB written between two services' calls in the second run of "
                             "each size (default 64: more than this machine's caches); 0: "
                             "warm runs only")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="profile-services-"))
    print(f"in memory, lockstep: µs of CPU per exchange period; caches warm ({args.periods} "
          f"periods), or evicted ({args.evict:g} MiB written) whenever another service runs "
          f"({min(args.periods, 200)} periods)")
    print(f"{'N':>4} {'caches':>8} {'plant':>9} {'medium':>9} {'per agent':>10} {'all':>9}")
    profile(min(args.sizes), 20, work)  # untimed: the kernel's first call loads it
    for count in args.sizes:
        for evict in [0.0, args.evict] if args.evict > 0 else [0.0]:
            cost = profile(count, min(args.periods, 200) if evict else args.periods, work,
                           evict)
            total = cost["plant"] + cost["medium"] + count * cost["agent"]
            print(f"{count:>4} {'evicted' if evict else 'warm':>8} {cost['plant']:>9.0f} "
                  f"{cost['medium']:>9.0f} {cost['agent']:>10.0f} {total:>9.0f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
