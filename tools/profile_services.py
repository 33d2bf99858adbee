"""CPU time per exchange period of each swarm service, in memory (no sockets, no scheduler).

    python tools/profile_services.py [--sizes 5 20] [--periods 1000]

Plant, channel emulator and agents are wired on the tests' in-memory bus
(``tests/bus.py``) on bench_swarm's static rings, in lockstep; each service's
``on_datagram``/``on_timer``/``idle`` is timed. Beside ``tools/bench_swarm.py`` (the
same services as processes over UDP) the difference is what the operating system
costs: syscalls, wake-ups, context switches and cold caches.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tools")]

import bench_swarm
from bus import Bus

from chaoslink.agent import Agent
from chaoslink.runs import load_scenario
from sitl.medium import Medium
from sitl.plant import Plant


class Timed:
    """A service whose callbacks add their time to ``spent[name]``."""

    def __init__(self, name: str, service, spent: collections.Counter) -> None:
        self.name, self.service, self.spent = name, service, spent

    def __getattr__(self, attr: str):
        method = getattr(self.service, attr)
        if attr not in ("on_datagram", "on_timer", "idle"):
            return method

        def timed(*args):
            start = time.perf_counter()
            try:
                return method(*args)
            finally:
                self.spent[self.name] += time.perf_counter() - start
        return timed


def profile(count: int, periods: int, work: Path) -> dict[str, float]:
    """µs of CPU per exchange period: plant, medium, and per agent."""
    scenario = load_scenario(str(bench_swarm.ring_scenario(count, work)),
                             {"duration": periods * 0.05, "coupling": "sampled",
                              "exchange_period": 0.05})
    spent: collections.Counter = collections.Counter()
    bus = Bus()
    medium = Medium(scenario)
    agents = [Agent(scenario, i) for i in range(count)]
    bus.add("plant", Timed("plant", Plant(scenario, clock_start=0.0), spent))
    bus.add("medium", Timed("medium", medium, spent))
    for i, agent in enumerate(agents):
        bus.add(f"agent{i}", Timed("agent", agent, spent))
        bus.connect((f"agent{i}", "vehicle"), ("plant", f"vehicle-{i}"))
        bus.connect((f"agent{i}", "medium"), ("medium", "agents"))
        bus.connect(("medium", f"vehicle-{i}"), ("plant", f"vehicle-{i}"))
    bus.run(lambda: all(a.done() for a in agents) and medium.finished, max_time=1e5)
    return {"plant": spent["plant"] / periods * 1e6, "medium": spent["medium"] / periods * 1e6,
            "agent": spent["agent"] / periods / count * 1e6}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 20])
    parser.add_argument("--periods", type=int, default=1000)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="profile-services-"))
    print(f"in memory, lockstep, {args.periods} periods: µs of CPU per exchange period")
    print(f"{'N':>4} {'plant':>9} {'medium':>9} {'per agent':>10} {'all':>9}")
    for count in args.sizes:
        cost = profile(count, args.periods, work)
        total = cost["plant"] + cost["medium"] + count * cost["agent"]
        print(f"{count:>4} {cost['plant']:>9.0f} {cost['medium']:>9.0f} {cost['agent']:>10.0f} "
              f"{total:>9.0f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
