"""Start-up races of a lockstep swarm: each part coming up late, or its first datagrams
lost, and whether the run still finishes as the in-process one.

    python tools/startup_races.py [--root CHECKOUT] [--scenarios static-five five-robots]

The launcher starts plant, emulator and agents together, and nothing orders which is
listening first. Each case here runs the swarm's sans-I/O services wired in memory
(``tests/bus.py``: a virtual clock, no sockets, so a case takes a second and gives the
same answer every time) for 5 time units at exchange period 0.05, with the PX4 and the
ArduPilot personality, and drops the datagrams the case names. A case passes when the
run finishes within 60 virtual seconds with the trajectories of ``chaoslink simulate
--coupling sampled``, bit for bit.

``--root`` runs another checkout's code with these cases, e.g. the commit before a fix:
``git worktree add /tmp/before COMMIT && python tools/startup_races.py --root /tmp/before``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CASES = {  # name → drop(bus, src, dst): src and dst are (service, link)
    "plant up 1.5 s late": lambda bus, s, d: "plant" in (s[0], d[0]) and bus.now < 1.5,
    "emulator up once the plant is 2 periods on":
        lambda bus, s, d: "medium" in (s[0], d[0]) and bus.services["plant"].tick < 2,
    "emulator up 3 s late": lambda bus, s, d: "medium" in (s[0], d[0]) and bus.now < 3.0,
    "agent 2 up 2 s late": lambda bus, s, d: "agent2" in (s[0], d[0]) and bus.now < 2.0,
    "emulator → plant lost for 1.2 s":
        lambda bus, s, d: (s[0], d[0]) == ("medium", "plant") and bus.now < 1.2,
    "plant → emulator lost for 1.2 s":
        lambda bus, s, d: (s[0], d[0]) == ("plant", "medium") and bus.now < 1.2,
    "agents → emulator lost until the plant is 2 periods on":
        lambda bus, s, d: s[0].startswith("agent") and d[0] == "medium"
        and bus.services["plant"].tick < 2,
}


def run_case(drop, name: str, personality: str) -> tuple[bool, bool, float]:
    """(finished, equal to the in-process run bit for bit, virtual s it took)."""
    import numpy as np
    from bus import Bus

    from chaoslink.agent import Agent
    from chaoslink.runs import load_scenario
    from chaoslink.simulate import simulate
    from sitl.medium import Medium
    from sitl.plant import Plant

    scenario = load_scenario(name, {"duration": 5.0, "coupling": "sampled",
                                    "exchange_period": 0.05, "record_interval": 0.5})
    plant = Plant(scenario, personality=personality, lockstep=True, clock_start=0.0)
    medium = Medium(scenario, lockstep=True)
    agents = [Agent(scenario, i, lockstep=True) for i in range(scenario.n_agents)]
    bus = Bus()
    bus.swarm(plant, medium, agents)
    bus.tap = lambda src, dst, data: not drop(bus, src, dst)
    bus.run(lambda: medium.finished and all(a.done() for a in agents), max_time=60.0)
    finished = medium.finished and all(a.done() for a in agents)
    same = False
    if finished:
        trace = simulate(scenario)
        x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
        sigma = np.array([a.samples.sigma for a in agents]).T
        same = np.array_equal(x, trace.x) and np.array_equal(sigma, trace.sigma)
    return finished, same, bus.now


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=ROOT,
                        help="the checkout whose code runs the cases (default: this one)")
    parser.add_argument("--scenarios", nargs="+", default=["static-five", "five-robots"])
    args = parser.parse_args(argv)
    root = args.root.resolve()
    sys.path[:0] = [str(root), str(ROOT / "tests")]  # its packages; this checkout's bus
    import chaoslink

    print(f"code: {Path(chaoslink.__file__).parent.parent}")
    print("| case | scenario | personality | finished | bit for bit | virtual s |")
    print("|---|---|---|---|---|---|")
    stalled = total = 0
    logging.disable(logging.WARNING)  # the stall reports of the cases that stall
    try:
        for case, drop in CASES.items():
            for name in args.scenarios:
                for personality in ("px4", "ardupilot"):
                    finished, same, took = run_case(drop, name, personality)
                    total += 1
                    stalled += not finished
                    print(f"| {case} | {name} | {personality} | "
                          f"{'yes' if finished else '**no**'} | "
                          f"{'yes' if same else '-' if not finished else '**no**'} | "
                          f"{took:.2f} |", flush=True)
    finally:
        logging.disable(logging.NOTSET)
    print(f"\n{stalled} of {total} cases stalled")
    return 1 if stalled else 0


if __name__ == "__main__":
    raise SystemExit(main())
