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


def _commands(data: bytes) -> list:
    """The COMMAND_LONGs in a datagram."""
    from pymavlink.dialects.v20 import common as mavlink

    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return [m for m in parser.parse_buffer(data) or [] if m.get_type() == "COMMAND_LONG"]


def _asks_for(data: bytes, msg_id: int) -> bool:
    """Whether a datagram is a SET_MESSAGE_INTERVAL for ``msg_id``."""
    return any(m.command == SET_MESSAGE_INTERVAL and m.param1 == msg_id
               for m in _commands(data))


LOCAL_POSITION_NED, GLOBAL_POSITION_INT = 32, 33  # common.xml's ids
SET_MESSAGE_INTERVAL, REQUEST_MESSAGE = 511, 512
ONE_BY_ONE = 25  # requests by one part for past messages: a quarter of the run's periods
CASES = {  # name → drop(bus, src, dst, data): src and dst are (service, link)
    "plant up 1.5 s late": lambda bus, s, d, _: "plant" in (s[0], d[0]) and bus.now < 1.5,
    "emulator up once the plant is 2 periods on":
        lambda bus, s, d, _: "medium" in (s[0], d[0]) and bus.services["plant"].tick < 2,
    "emulator up 3 s late": lambda bus, s, d, _: "medium" in (s[0], d[0]) and bus.now < 3.0,
    "agent 2 up 2 s late": lambda bus, s, d, _: "agent2" in (s[0], d[0]) and bus.now < 2.0,
    "emulator → plant lost for 1.2 s":
        lambda bus, s, d, _: (s[0], d[0]) == ("medium", "plant") and bus.now < 1.2,
    "plant → emulator lost for 1.2 s":
        lambda bus, s, d, _: (s[0], d[0]) == ("plant", "medium") and bus.now < 1.2,
    "agents → emulator lost until the plant is 2 periods on":
        lambda bus, s, d, _: s[0].startswith("agent") and d[0] == "medium"
        and bus.services["plant"].tick < 2,
    "agent 2's telemetry stream requests lost for 0.5 s":
        lambda bus, s, d, data: (s[0], d[0]) == ("agent2", "plant") and bus.now < 0.5
        and _asks_for(data, LOCAL_POSITION_NED),
    "the emulator's position stream requests lost for 1.2 s":
        lambda bus, s, d, data: (s[0], d[0]) == ("medium", "plant") and bus.now < 1.2
        and _asks_for(data, GLOBAL_POSITION_INT),
}


def run_case(drop, name: str, personality: str) -> tuple[bool, bool, float, int]:
    """(finished, equal to the in-process run bit for bit, virtual s it took, the most
    REQUEST_MESSAGEs sent to one vehicle: a part that gets its inputs by asking for them
    one period at a time, its stream not set, shows there)."""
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
    asked: dict[str, int] = {}

    def tap(src, dst, data) -> bool:
        if drop(bus, src, dst, data):
            return False
        if dst[0] == "plant":
            requests = sum(m.command == REQUEST_MESSAGE for m in _commands(data))
            asked[dst[1]] = asked.get(dst[1], 0) + requests  # per vehicle link
        return True

    bus.tap = tap
    bus.run(lambda: medium.finished and all(a.done() for a in agents), max_time=60.0)
    finished = medium.finished and all(a.done() for a in agents)
    same = False
    if finished:
        trace = simulate(scenario)
        x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
        sigma = np.array([a.samples.sigma for a in agents]).T
        same = np.array_equal(x, trace.x) and np.array_equal(sigma, trace.sigma)
    return finished, same, bus.now, max(asked.values(), default=0)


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
    print("| case | scenario | personality | finished | bit for bit | virtual s | "
          "requests to a vehicle |")
    print("|---|---|---|---|---|---|---|")
    stalled = slowed = total = 0
    logging.disable(logging.WARNING)  # the stall reports of the cases that stall
    try:
        for case, drop in CASES.items():
            for name in args.scenarios:
                for personality in ("px4", "ardupilot"):
                    finished, same, took, asked = run_case(drop, name, personality)
                    total += 1
                    stalled += not finished
                    slowed += finished and asked > ONE_BY_ONE
                    print(f"| {case} | {name} | {personality} | "
                          f"{'yes' if finished else '**no**'} | "
                          f"{'yes' if same else '-' if not finished else '**no**'} | "
                          f"{took:.2f} | {asked}{' **one by one**' if asked > ONE_BY_ONE else ''}"
                          " |", flush=True)
    finally:
        logging.disable(logging.NOTSET)
    print(f"\n{stalled} of {total} cases stalled; {slowed} finished asking for their inputs "
          f"one period at a time (more than {ONE_BY_ONE} requests to a vehicle)")
    return 1 if stalled or slowed else 0


if __name__ == "__main__":
    raise SystemExit(main())
