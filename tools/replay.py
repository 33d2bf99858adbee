"""Record a lockstep swarm in memory, replay it on the current code: same answers? how fast?

    python tools/replay.py record TAPE [--size 5] [--periods 2000] [--scenario NAME]
    python tools/replay.py replay TAPE [--repeats 5] [--service plant medium agent0]

``record`` wires plant, channel emulator and agents on the tests' in-memory bus
(``tests/bus.py``, as ``tools/profile_services.py`` does; bench_swarm's static ring of
``--size`` vehicles unless ``--scenario`` names another) and keeps every call the bus
makes on the plant, the emulator and agent 0 — each datagram in, each timer tick — with
what the service answered. ``replay`` feeds a fresh copy of each service, built from the
code checked out now, the same calls in the same order, and

- compares its answers with the recorded ones, datagram for datagram and byte for byte
  (lockstep is deterministic: a change that leaves the wire as it was passes, one that
  changes a single bit anywhere in a run is reported, with the first call it differs at);
- times the replay: µs of wall time per vehicle and period (agent 0: per period),
  minimum and median of ``--repeats``; one process, caches warm, no sockets.

Record on one commit, replay on another (``git worktree``, ``PYTHONPATH``): the first
line says whether an optimization changed anything on the wire, the second what it
saved. Exit status 1 if any answer differs.
"""

from __future__ import annotations

import argparse
import gc
import pickle
import statistics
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

SERVICES = ("plant", "medium", "agent0")


def scenario(size: int, periods: int, name: str | None):
    source = name or str(bench_swarm.ring_scenario(size, Path(tempfile.mkdtemp())))
    return load_scenario(source, bench_swarm.sampled(periods))


def services(sc) -> dict:
    return {"plant": Plant(sc, clock_start=0.0), "medium": Medium(sc), "agent0": Agent(sc, 0)}


class Tape:
    """A service whose calls, and its answers to them, are kept."""

    def __init__(self, inner) -> None:
        self.inner, self.calls = inner, []

    def on_datagram(self, link, data, peer, now):
        out = list(self.inner.on_datagram(link, data, peer, now))
        self.calls.append(("datagram", (link, data, peer, now), out))
        return out

    def on_timer(self, now):
        out = list(self.inner.on_timer(now))
        self.calls.append(("timer", (now,), out))
        return out

    def deadline(self):
        return self.inner.deadline()

    def done(self):
        return self.inner.done()


def record(path: Path, size: int, periods: int, name: str | None) -> dict:
    sc = scenario(size, periods, name)
    kept = services(sc)
    taped = {key: Tape(service) for key, service in kept.items()}
    agents = [kept["agent0"], *(Agent(sc, i) for i in range(1, sc.n_agents))]
    bus = Bus()
    bus.swarm(taped["plant"], taped["medium"], [taped["agent0"], *agents[1:]])
    bus.run(lambda: all(a.done() for a in agents) and kept["medium"].finished, max_time=1e5)
    tape = {"size": sc.n_agents, "periods": periods, "scenario": name,
            "calls": {key: t.calls for key, t in taped.items()}}
    path.write_bytes(pickle.dumps(tape))
    return {key: len(calls) for key, calls in tape["calls"].items()}


def replay(path: Path, repeats: int, which: list[str]) -> tuple[dict, dict]:
    """({service: (calls answered differently, first such call or None)},
    {service: [µs per vehicle and period, one per repeat]})."""
    tape = pickle.loads(path.read_bytes())
    sc = scenario(tape["size"], tape["periods"], tape["scenario"])
    differ, times = {}, {key: [] for key in which}
    for repeat in range(repeats):
        fresh = services(sc)
        for key in which:
            calls, service = tape["calls"][key], fresh[key]
            on_datagram, on_timer = service.on_datagram, service.on_timer
            answers = []
            gc.collect()
            started = time.perf_counter()
            for kind, args, _ in calls:
                answers.append(on_datagram(*args) if kind == "datagram" else on_timer(*args))
            elapsed = time.perf_counter() - started
            if repeat == 0:
                bad = [k for k, (call, got) in enumerate(zip(calls, answers))
                       if list(got) != call[2]]
                differ[key] = (len(bad), bad[0] if bad else None)
            per = 1 if key == "agent0" else tape["size"]
            times[key].append(elapsed / tape["periods"] / per * 1e6)
    return differ, times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record")
    rec.add_argument("tape", type=Path)
    rec.add_argument("--size", type=int, default=5)
    rec.add_argument("--periods", type=int, default=2000)
    rec.add_argument("--scenario", help="a scenario name or file instead of the ring")
    rep = sub.add_parser("replay")
    rep.add_argument("tape", type=Path)
    rep.add_argument("--repeats", type=int, default=5)
    rep.add_argument("--service", nargs="+", choices=SERVICES, default=list(SERVICES))
    args = parser.parse_args(argv)
    if args.command == "record":
        counts = record(args.tape, args.size, args.periods, args.scenario)
        print(f"recorded {args.tape}: calls {counts}")
        return 0
    differ, times = replay(args.tape, args.repeats, args.service)
    print(f"replay of {args.tape} on this code, {args.repeats} repeats; µs of wall time per "
          "vehicle and period (agent0: per period), caches warm")
    print(f"{'service':8s} {'answers':>28s} {'min':>8s} {'median':>8s}")
    for key in args.service:
        count, first = differ[key]
        said = "byte for byte the same" if not count else \
            f"{count} differ (first: call {first})"
        print(f"{key:8s} {said:>28s} {min(times[key]):8.1f} {statistics.median(times[key]):8.1f}")
    return 1 if any(count for count, _ in differ.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
