"""Two checkouts' lockstep swarms in turns: what a change does to the swarm over UDP.

    python tools/ab_swarm.py --roots OLD NEW [--sizes 20] [--repeats 3] [--rounds 10]
                             [--slice 1]

Each checkout's swarm (its own launcher, plant, emulator and agents: real processes,
real UDP) runs the benchmark's static ring of N vehicles at the same time as the other's,
and each is stopped while the other runs its slice: the method of ``tools/bench_swarm.py``
(its *lockstep in turns*), with the second checkout in the limit's place. Each round's
ratio NEW / OLD compares neighbouring seconds of the machine, whose speed moves twofold
within seconds here; the figures are medians over ``--repeats`` runs of ``--rounds``
rounds, the ratio's quartiles beside it, and each part's CPU per period. The same
checkout on both sides should come out near 100 % (``tests/test_tools.py`` checks it).

A checkout is a directory with ``chaoslink/`` and ``sitl/`` (``git worktree add``); its
launcher runs with it first on the path, and its children run its code.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tools")]

import bench_swarm as bench
from procs import children, part_name

# a checkout's launcher: its sitl.swarm.run, a line "at PERIOD" on each progress report
DRIVER = """import json, sys
from pathlib import Path
from sitl import swarm as sw
scenario, overrides, out, port = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3], sys.argv[4]
try:
    sw.run(scenario, overrides, Path(out), sw.Options(realtime=False, time_scale=1.0,
           base_port=int(port)), progress=lambda tick, total: print("at", tick, flush=True))
except getattr(sw, "SwarmInterrupted", ()):  # the SIGTERM that ends its measurement
    pass
"""


def _launch(root: Path, scenario: Path, out: Path, port: int) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        filter(None, [str(root), os.environ.get("PYTHONPATH")])))
    return subprocess.Popen([sys.executable, "-P", "-c", DRIVER, str(scenario),
                             json.dumps(bench.sampled(bench.PAIRED_PERIODS)), str(out),
                             str(port)], env=env, cwd=tempfile.gettempdir(),
                            stdout=subprocess.PIPE, text=True)


def _parts(launcher: int, count: int, until: float) -> dict[int, str]:
    """The launcher's children that are swarm parts, by role, once all N + 2 are there."""
    while True:
        roles = {pid: role for pid in children(launcher)
                 if (role := bench._role_of(part_name(pid))) is not None}
        if len(roles) >= count + 2:
            return roles
        if time.monotonic() > until:
            raise RuntimeError(f"the swarm of launcher {launcher} has {len(roles)} parts "
                               f"of {count + 2}")
        time.sleep(0.1)


def _stop(launcher: subprocess.Popen, side: bench._Side) -> None:
    side.send(signal.SIGCONT)
    launcher.send_signal(signal.SIGTERM)  # it stops its children (sitl.swarm)
    try:
        launcher.wait(30)
    except subprocess.TimeoutExpired:
        launcher.kill()
        launcher.wait()
    if side.reader is not None:
        side.reader.join()
    launcher.stdout.close()


def paired_checkouts(count: int, roots: tuple[Path, Path], work: Path, *, rounds: int = 10,
                     slice_s: float = 1.0, ports: tuple[int, int] = (24000, 25000)
                     ) -> list[tuple[dict, dict]]:
    """Each round's figures of the two checkouts' swarms in turns, (first's, second's)."""
    sides, launchers = [], []
    try:
        for k, (root, port) in enumerate(zip(roots, ports)):
            (work / f"side-{k}").mkdir(parents=True, exist_ok=True)
            scenario = bench.ring_scenario(count, work / f"side-{k}")
            launcher = _launch(root, scenario, work / f"side-{k}" / "run", port)
            side = bench._Side()
            launchers.append(launcher)
            sides.append(side)
            bench._follow(side, launcher)
        until = time.monotonic() + 180
        for side, launcher in zip(sides, launchers):
            if not bench._reached(side, 50, until):
                raise RuntimeError(f"the swarm of {launcher.args[5]} did not reach period 50")
            side.roles = _parts(launcher.pid, count, until)
            side.send(signal.SIGSTOP)
        return bench._take_turns(sides[0], sides[1], rounds, slice_s)
    finally:
        for side, launcher in zip(sides, launchers):
            _stop(launcher, side)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--roots", type=Path, nargs=2, required=True, metavar=("OLD", "NEW"))
    parser.add_argument("--sizes", type=int, nargs="+", default=[20])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--slice", type=float, default=1.0, metavar="S")
    args = parser.parse_args()
    roots = tuple(root.resolve() for root in args.roots)
    for root in roots:
        if not (root / "chaoslink").is_dir() or not (root / "sitl").is_dir():
            parser.error(f"{root} is not a checkout (no chaoslink/ and sitl/ in it)")
    if args.repeats < 1 or args.rounds < 1 or not args.slice > 0:
        parser.error("--repeats and --rounds must be at least 1, --slice more than 0")
    work = Path(tempfile.mkdtemp(prefix="ab-swarm-"))
    print(f"lockstep in turns, {args.slice:g} s slices, {args.repeats} runs of {args.rounds} "
          f"rounds, medians over the rounds: OLD {roots[0]}, NEW {roots[1]}")
    print(f"{'N':>4} {'OLD periods/s':>14} {'NEW periods/s':>14} {'NEW/OLD':>8} "
          f"{'its q1-q3':>14}")
    cpu = []
    for count in args.sizes:
        figures = bench.pooled([(b, a) for r in range(args.repeats) for a, b in  # NEW/OLD
                                paired_checkouts(count, roots, work / f"{count}-{r}",
                                                 rounds=args.rounds, slice_s=args.slice)])
        new, old = figures["first"], figures["second"]
        print(f"{count:>4} {old['periods_per_s']:>14.1f} {new['periods_per_s']:>14.1f} "
              f"{figures['ratio']:>8.1%} {bench._quartiles(figures):>14}", flush=True)
        cpu += [(count, "OLD", old), (count, "NEW", new)]
    print("\nCPU per period over the slices (µs, user + system of every thread), medians")
    print(f"{'N':>4} {'':>4} {'plant':>8} {'emulator':>9} {'agents':>8} {'per agent':>10}")
    for count, name, side in cpu:
        c = side["cpu_per_period"]
        print(f"{count:>4} {name:>4} {c['plant']:>8.0f} {c['medium']:>9.0f} "
              f"{c['agents']:>8.0f} {c['agents'] / count:>10.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
