"""A long real-time run: resident memory of every process and missed deadlines over time.

    python tools/soak.py [--minutes 30] [--scenario five-robots] [--report]

Runs ``chaoslink swarm SCENARIO --realtime --time-scale 1`` for ``--minutes`` of wall
time (the scenario's duration set to match; five-robots' leader stops at t = 800 and the
swarm holds there) and samples every process's resident set size (``/proc/PID/status``
VmRSS) every ``--every`` s. Memory growth is the last sample against the one at
``--settle`` s (imports, compilation and the first recording batches done by then);
the goal is <= 5 % for every process, and no missed deadline. Beside it, the size at
half-time and the trend (least-squares slope of every sample from ``--settle`` on, MiB
per hour) tell a step that stays from a rate that goes on.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tools")]

from procs import children
from report import REPORT, write_section

from sitl.spawn import argv_of


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def name_of(pid: int) -> str:
    try:
        argv = argv_of(Path(f"/proc/{pid}/cmdline").read_bytes())
    except OSError:
        return "?"
    module = argv[argv.index("-m") + 1] if "-m" in argv else "?"
    ident = argv[argv.index("--id") + 1] if "--id" in argv else ""
    return {"sitl.plant": "plant", "sitl.medium": "medium"}.get(module, f"agent {ident}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--scenario", default="five-robots")
    parser.add_argument("--every", type=float, default=10.0)
    parser.add_argument("--settle", type=float, default=60.0)
    parser.add_argument("--base-port", type=int, default=25000)
    parser.add_argument("--report", type=Path, nargs="?", const=REPORT)
    args = parser.parse_args()
    out = Path(tempfile.mkdtemp(prefix="soak-"))
    seconds = args.minutes * 60.0
    launcher = subprocess.Popen([sys.executable, "-m", "chaoslink.cli", "swarm", args.scenario,
                                 "--realtime", "--time-scale", "1", "--duration", f"{seconds:g}",
                                 "--out", str(out), "--no-progress", "--base-port",
                                 str(args.base_port)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    started = time.monotonic()
    samples: dict[str, list[tuple[float, int]]] = {}
    while launcher.poll() is None:
        now = time.monotonic() - started
        for pid in children(launcher.pid):
            kib = rss_kib(pid)
            if kib is not None:
                samples.setdefault(name_of(pid), []).append((now, kib))
        time.sleep(args.every)
    _, stderr = launcher.communicate()
    if launcher.returncode != 0:
        print(stderr[-3000:], file=sys.stderr)
        return 1
    summary = json.loads((out / "summary.json").read_text())
    rt = summary["swarm"]["realtime"]
    lines = [(f"{args.scenario}, real time at time scale 1, exchange period "
             f"{summary['exchange_period']:g} for {args.minutes:g} min "
             f"({summary['swarm']['wall_time']:.0f} s of wall time in all)"), "",
             (f"| process | RSS at {args.settle:g} s (MiB) | at half-time | at the end | growth "
             "| trend (MiB/h) |"), "|---|---|---|---|---|---|"]
    worst = 0.0
    for name in sorted(samples):
        series = samples[name]
        settled = np.array([(t, kib) for t, kib in series if t >= args.settle] or series,
                           dtype=float)
        base, last = settled[0, 1], settled[-1, 1]
        growth = (last - base) / base
        worst = max(worst, growth)
        half = settled[np.searchsorted(settled[:, 0], (settled[0, 0] + settled[-1, 0]) / 2), 1]
        trend = np.polyfit(settled[:, 0] / 3600.0, settled[:, 1] / 1024, 1)[0] \
            if len(settled) > 2 else float("nan")
        lines.append(f"| {name} | {base / 1024:.1f} | {half / 1024:.1f} | {last / 1024:.1f} | "
                     f"{100 * growth:+.1f} % | {trend:+.1f} |")
    lines += ["", (f"Deadlines: {rt['missed_deadlines']} missed of {rt['periods']} periods, "
              f"{rt['overruns']} overruns; latency p50 {rt['latency_ms_p50']} ms, p99 "
              f"{rt['latency_ms_p99']} ms, max {rt['latency_ms_max']} ms."),
              (f"Goal (growth <= 5 % for every process, no missed deadline): **"
              f"{'met' if worst <= 0.05 and rt['missed_deadlines'] == 0 else 'not met'}**.")]
    print("\n".join(lines))
    if args.report is not None:
        write_section(args.report, "soak", "\n".join([
            "<!-- soak: generated by tools/soak.py --report; do not edit by hand -->",
            f"Command: `python tools/soak.py --minutes {args.minutes:g} --report`", "",
            *lines]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
