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

Beside the swarm, when rt-tests' ``cyclictest`` is installed (Debian: ``apt install
rt-tests``), a probe of the machine itself: one thread at the normal policy, woken every
``--probe-interval`` µs, which records every wake-up later than ``--probe-spike`` ms and
when (``--laptop``: it leaves /dev/cpu_dma_latency alone). Each spell of missed
deadlines (sitl.swarm.missed_spells) is then put beside the probe's stalls and the
processes' own (chaoslink.transport.Stalls: a wake-up of the plant's, the emulator's or
an agent's loop more than 5 ms late, or more than 5 ms long): a spell that a stall of
the probe's overlaps is the machine's (its other guests, its hypervisor, or every core
busy); one beside a process's long wake-up alone is that process's code to look at. The
agents' missed periods and stalls and the plant's stalls are read from their parts
(``--keep-parts``), the emulator's from ``channel.json``, as wall-clock times.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tools")]

from procs import children, part_name
from report import REPORT, write_section


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def probe_command(seconds: float, interval_us: int, spike_ms: float) -> list[str] | None:
    """cyclictest for ``seconds``, one normal-policy thread, spikes over ``spike_ms``
    listed with their CLOCK_MONOTONIC time (time.monotonic's clock); None if it is not
    installed."""
    binary = shutil.which("cyclictest")
    if binary is None:
        return None
    return [binary, "-t", "1", "--policy=other", "-i", str(interval_us), "-D",
            f"{max(1, round(seconds))}", "-q", "--laptop", f"--spike={round(spike_ms * 1e3)}",
            "--spike-nodes=1000000"]


def probe_stalls(stdout: str) -> list[tuple[float, float]]:
    """The probe's late wake-ups as (when it was due, time.monotonic s; how late, s),
    from cyclictest's ``T: 0 Spike:   12345: TS:   678901234`` lines (µs; TS is when it
    woke)."""
    stalls = []
    for line in stdout.splitlines():
        if "Spike:" in line and "TS:" in line:
            late, ts = line.split("Spike:")[1].split(": TS:")
            stalls.append((round((int(ts) - int(late)) * 1e-6, 6), int(late) * 1e-6))
    return stalls


def process_stalls(out: Path) -> dict[str, list[tuple[float, float]]]:
    """Each process's late and long wake-ups (chaoslink.transport.Stalls, the ones it
    kept) as (began, s), by process and kind (``medium late``, ``agent 2 long``), from
    the run's ``channel.json`` and its plant's and agents' parts."""
    from sitl.swarm import plant_stats
    from sitl.swarm import process_stalls as by_process
    channel = json.loads((out / "channel.json").read_text())
    agents = [json.loads(p.read_text()) for p in sorted((out / "parts").glob("agent-*.json"))]
    found: dict[str, list[tuple[float, float]]] = {}
    for name, figures in by_process(agents, channel, plant_stats(out / "parts"),
                                    kept=True).items():
        for began, kind, seconds in figures["kept"]:
            found.setdefault(f"{name} {kind}", []).append((began, seconds))
    return found


def beside(first: float, last: float, stalls: list[tuple[float, float]], before: float,
           after: float) -> float:
    """The longest of ``stalls`` (began, s) that overlaps [first - before, last + after],
    0 if none: a deadline is missed by a stall of up to a period before it (the sample
    it answers left then) and up to the grace after it."""
    return max((s for began, s in stalls if began <= last + after and
                began + s >= first - before), default=0.0)


def wall_spells(parts: Path, period: float) -> list[dict]:
    """The spells of the agents' missed deadlines (sitl.swarm.missed_spells, the largest
    MAX_SPELLS of them), each with its first and last deadline as time.monotonic s
    (``first``, ``last``): the swarm's clock start (every agent's, restarted ones too)
    plus the spell's swarm time."""
    from sitl.swarm import missed_spells
    agents = [json.loads(p.read_text()) for p in sorted(parts.glob("agent-*.json"))]
    starts = [(a["clock_start"], a["time_scale"]) for a in agents
              if a.get("clock_start") is not None]
    if not starts:
        return []
    start, scale = min(starts)
    return [{**s, "first": start + s["t"] / scale, "last": start + s["until"] / scale}
            for s in missed_spells(agents, period)[0]]


def cpu_seconds(pid: int) -> float | None:
    """A process's user + system CPU time so far (/proc/PID/stat), s."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stall_lines(probe_cpu: float | None, machine: list[tuple[float, float]],
                processes: dict[str, list[tuple[float, float]]], spells: list[dict],
                period: float, wall: float, args) -> list[str]:
    """The report's lines on the stalls of the machine and of the processes, and on
    each spell of missed deadlines the stalls beside it (the 20 largest spells)."""
    grace = 0.5 * period
    if probe_cpu is None:
        lines = ["", "Machine stalls: not measured (cyclictest not installed: rt-tests)."]
    else:
        late = sorted(s for _, s in machine)
        lines = ["", (f"Machine stalls (cyclictest, one normal-policy thread woken every "
                      f"{args.probe_interval} µs): {len(late)} wake-ups later than "
                      f"{args.probe_spike:g} ms, {sum(x > grace for x in late)} later than "
                      f"the grace of {grace * 1e3:g} ms"
                      + (f", the longest {late[-1] * 1e3:.1f} ms" if late else "")
                      + f"; the probe took {100 * probe_cpu / wall:.1f} % of a core.")]
    lines.append("Processes' stalls (wake-ups more than 5 ms late or long): " + (", ".join(
        f"{name} {len(found)} (longest {1e3 * max(s for _, s in found):.1f} ms)"
        for name, found in sorted(processes.items())) or "none") + ".")
    if not spells:
        return lines
    shown = sorted(sorted(spells, key=lambda s: -s["missed"])[:20], key=lambda s: s["first"])
    lines += ["", f"Spells of missed deadlines: {len(spells)} ({len(shown)} largest below).",
              "", "| at (swarm time) | missed | agents | the machine's probe | processes |",
              "|---|---|---|---|---|"]
    for spell in shown:
        probe = beside(spell["first"], spell["last"], machine, period, grace)
        named = {name: beside(spell["first"], spell["last"], found, period, grace)
                 for name, found in processes.items()}
        lines.append(
            f"| {spell['t']:g}–{spell['until']:g} | {spell['missed']} | "
            f"{','.join(map(str, spell['agents']))} | "
            + (("late %.1f ms" % (1e3 * probe) if probe else "none")
               if probe_cpu is not None else "not run") + " | "
            + (", ".join(f"{n} {1e3 * s:.1f} ms" for n, s in sorted(named.items()) if s)
               or "none") + " |")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--scenario", default="five-robots")
    parser.add_argument("--every", type=float, default=10.0)
    parser.add_argument("--settle", type=float, default=60.0)
    parser.add_argument("--base-port", type=int, default=25000)
    parser.add_argument("--report", type=Path, nargs="?", const=REPORT)
    parser.add_argument("--probe-interval", type=int, default=1000, help="µs")
    parser.add_argument("--probe-spike", type=float, default=5.0, help="ms")
    args = parser.parse_args()
    out = Path(tempfile.mkdtemp(prefix="soak-"))
    seconds = args.minutes * 60.0
    launcher = subprocess.Popen([sys.executable, "-m", "chaoslink.cli", "swarm", args.scenario,
                                 "--realtime", "--time-scale", "1", "--duration", f"{seconds:g}",
                                 "--out", str(out), "--no-progress", "--keep-parts",
                                 "--base-port", str(args.base_port)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    started = time.monotonic()
    command = probe_command(seconds + 120.0, args.probe_interval, args.probe_spike)
    probe = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                             text=True) if command else None
    samples: dict[str, list[tuple[float, int]]] = {}
    while launcher.poll() is None:
        now = time.monotonic() - started
        for pid in children(launcher.pid):
            kib = rss_kib(pid)
            if kib is not None:
                samples.setdefault(part_name(pid) or "?", []).append((now, kib))
        time.sleep(args.every)
    _, stderr = launcher.communicate()
    probe_out, probe_cpu = "", None
    if probe is not None:
        probe_cpu = cpu_seconds(probe.pid)
        probe.send_signal(signal.SIGINT)  # cyclictest prints what it has and ends
        probe_out = probe.communicate(timeout=30)[0]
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
              *stall_lines(probe_cpu, probe_stalls(probe_out), process_stalls(out),
                           wall_spells(out / "parts", summary["exchange_period"]),
                           summary["exchange_period"], time.monotonic() - started, args),
              "",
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
