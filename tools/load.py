"""The largest swarm that runs in real time at 100 Hz exchange on this machine.

    python tools/load.py [--rate 100] [--sizes 5 10 15 20 30 40 50] [--duration 30]
                         [--per-process K] [--report]
    python tools/load.py --limit 20 50 [--periods 1000] [--repeats 3] [--report]

Each size runs bench_swarm's static ring of N SITL vehicles (``tools/bench_swarm.py``:
plant, channel emulator and agents as processes over UDP on loopback) for
``--duration`` s of wall time at time scale 1, with the agents shared out over two agent
processes (``--per-process``: N/2 by default, one per core; each agent still its own
MAVLink identity and links). A size *runs in real time* when no period of any agent
missed its deadline (r in by half a period after it was due); overruns (a period
computed more than a period late: a scheduling hiccup) are reported beside. Sizes are
tried in order; it stops after the first that does not.

``--limit N ...`` measures instead what the message pattern alone allows here:
bench_swarm's limit (the swarm's message pattern per period, packed and decoded as the
swarm does — the chaos frames by protocol.chaos_frame and decode_lean, the others
pymavlink's messages by protocol.decode and protocol.Lean — over UDP, with no
dynamics, estimator, recording or logs, as fast as the lockstep dependencies allow)
with one process per vehicle and with the agents in two processes (``--per-process``), beside the swarm itself in lockstep with its agents in
the same two processes; medians of ``--repeats`` interleaved runs of ``--periods``
periods per N, beside the periods per second real time at ``--rate`` needs (a swarm
that cannot keep that pace even in lockstep, with no deadline to meet, cannot run in
real time); then what each of the five messages costs to pack and decode, and what a
chaos frame costs over UDP on loopback one a datagram and bundled 25 to one (a process
of 25 agents' samples, chaoslink.transport.bundled).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tools")]

import bench_swarm
from report import REPORT, write_section

LIMIT_PERIODS, LIMIT_REPEATS = 1000, 3  # --limit's defaults (the report names others)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=int, default=100, help="exchange rate, Hz")
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 10, 15, 20, 30, 40, 50])
    parser.add_argument("--duration", type=float, default=30.0, help="wall s per size")
    parser.add_argument("--per-process", type=int, help="agents per agent process "
                        "(default: N/2, two agent processes)")
    parser.add_argument("--limit", type=int, nargs="+", metavar="N",
                        help="measure the bare message pattern's limit at these sizes")
    parser.add_argument("--periods", type=int, default=LIMIT_PERIODS,
                        help="--limit: lockstep periods per run")
    parser.add_argument("--repeats", type=int, default=LIMIT_REPEATS,
                        help="--limit: runs per figure")
    parser.add_argument("--report", type=Path, nargs="?", const=REPORT)
    args = parser.parse_args()
    if args.limit:
        return limit(args)
    work = Path(tempfile.mkdtemp(prefix="load-"))
    lines = [(f"real time at {args.rate} Hz exchange, time scale 1, {args.duration:g} s per "
             "size; static ring; agents over two processes unless told"), "",
             ("| N | agents/process | p50 ms | p99 ms | max ms | missed | overruns | "
             "real time |"), "|---|---|---|---|---|---|---|---|"]
    print("\n".join(lines), flush=True)
    largest, stalls = None, []
    for count in args.sizes:
        per = _per_process(args, count)
        run = bench_swarm.swarm_rate(bench_swarm.ring_scenario(count, work), 0, 24000,
                                     work / f"load-{count}", realtime=True,
                                     duration=args.duration, exchange=1.0 / args.rate,
                                     per_process=per)
        rt = run["summary"]["swarm"]["realtime"]
        ok = rt["missed_deadlines"] == 0
        line = (f"| {count} | {per} | {rt['latency_ms_p50']:.2f} | {rt['latency_ms_p99']:.2f} "
                f"| {rt['latency_ms_max']:.2f} | {rt['missed_deadlines']}/{rt['periods']} | "
                f"{rt['overruns']} | {'yes' if ok else 'no'} |")
        lines.append(line)
        print(line, flush=True)
        stalls.append(stall_note(count, rt.get("stalls", {})))
        if not ok:
            break
        largest = count
    verdict = (f"Largest N in real time at {args.rate} Hz: **{largest}** (goal: 50)"
               if largest is not None else f"No size ran in real time at {args.rate} Hz")
    lines += ["", ("Stalls (loops' wake-ups over 5 ms late or long, chaoslink.transport."
                   "Stalls; count and longest, ms):"), "", *(f"- {note}" for note in stalls)]
    print("\n".join(lines[-len(stalls) - 3:]))
    print(verdict)
    if args.report is not None:
        write_section(args.report, "load", "\n".join([
            "<!-- load: generated by tools/load.py --report; do not edit by hand -->",
            (f"Command: `python tools/load.py --rate {args.rate} --duration {args.duration:g} "
            f"--sizes {' '.join(map(str, args.sizes))} --report`"), "", *lines, "", verdict]))
    return 0


def stall_note(count: int, stalls: dict) -> str:
    """One size's stalls per process: ``N = 40: medium late 3 (6.1), long 0; ...``."""
    return f"N = {count}: " + "; ".join(
        f"{name} late {f['late']} ({1e3 * f['worst_late_s']:.1f}), long {f['long']} "
        f"({1e3 * f['worst_long_s']:.1f})" for name, f in stalls.items())


def codec_costs(repeat: int = 20000) -> list[tuple[str, float, float]]:
    """(message, µs to pack, µs to decode) for the five messages of a vehicle's period,
    through chaoslink's endpoints as the swarm encodes and decodes them (the chaos
    frames by Endpoint.encode_chaos and a chaos link's decode_lean, the others by
    pymavlink's messages), one at a time."""
    from pymavlink.dialects.v20 import common as mavlink

    from chaoslink import protocol

    sender, receiver = protocol.Endpoint(3), protocol.Endpoint(5, lean=True)
    local = mavlink.MAVLink_local_position_ned_message(100, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3)
    position = mavlink.MAVLink_global_position_int_message(
        100, 350000000, -1060000000, 1000, 10, 1, 2, 3, 0)
    setpoint = mavlink.MAVLink_set_position_target_local_ned_message(
        100, 1, 1, 1, 0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.1, 0.2, 0.3, 0.0, 0.0)
    packs = {
        "LOCAL_POSITION_NED": lambda: sender.encode(local),
        "GLOBAL_POSITION_INT": lambda: sender.encode(position),
        "chaos sample (DEBUG_FLOAT_ARRAY)": lambda: sender.encode_chaos(
            protocol.TX, 2, 1_000_000, protocol.tx_values(0.5, 0.3)),
        "its r (DEBUG_FLOAT_ARRAY)": lambda: sender.encode_chaos(
            protocol.RX, 2, 1_000_000, protocol.rx_values(0.5)),
        "SET_POSITION_TARGET_LOCAL_NED": lambda: sender.encode(setpoint),
    }
    out = []
    for name, pack in packs.items():
        data = pack()
        packing = timeit.timeit(pack, number=repeat) / repeat
        decode = timeit.timeit(lambda d=data: receiver.receive(d), number=repeat) / repeat
        out.append((name, packing * 1e6, decode * 1e6))
    return out


def datagram_costs(frames: int = 25, repeat: int = 2000) -> tuple[float, float]:
    """µs of CPU a chaos frame costs over UDP on loopback, sent and received one a
    datagram (a send, a receive, the check for more), against ``frames`` of them bundled
    in one datagram (chaoslink.transport.bundled) and cut apart by the receiver: what a
    period's samples, or r's, of an agent process of ``frames`` agents cost either way.
    Both ends in this process, as the swarm's receiving reads them (chaoslink.transport
    .UdpTransport)."""
    from chaoslink import protocol
    from chaoslink.transport import BUNDLE, UdpTransport, _send, parse

    receiver = UdpTransport(parse("udpin:127.0.0.1:0"))
    sender = UdpTransport(parse(f"udpout:127.0.0.1:{receiver.port}"), bundle=BUNDLE)
    endpoints = [protocol.Endpoint(i + 1, 191) for i in range(frames)]
    outgoing = [("chaos", endpoints[i].encode_chaos(protocol.TX, i, 1_000_000,
                                                    protocol.tx_values(0.5, 0.3)), None)
                for i in range(frames)]

    def once(limits):
        _send({"chaos": sender}, outgoing, limits)
        got, deadline = 0, time.monotonic() + 1.0
        while got < frames:
            got += sum(len(protocol.split_frames(data)[0]) for data, _ in receiver.read())
            if time.monotonic() > deadline:
                raise RuntimeError(f"{got} of {frames} frames came back on loopback")

    try:
        out = []
        for limits in (None, {"chaos": BUNDLE}):
            once(limits)
            started = time.process_time()
            for _ in range(repeat):
                once(limits)
            out.append((time.process_time() - started) / repeat / frames * 1e6)
        return out[0], out[1]
    finally:
        sender.close()
        receiver.close()


def _cpu_row(count: int, what: str, runs: list[dict]) -> str:
    cpu = [run["cpu_per_period"] for run in runs if run["cpu_per_period"] is not None]
    if not cpu:
        return f"| {count} | {what} | - | - | - | - |"
    part = {k: statistics.median(c[k] for c in cpu) for k in ("plant", "medium", "agents")}
    return (f"| {count} | {what} | {part['plant'] / count:.0f} | {part['medium'] / count:.0f} "
            f"| {part['agents'] / count:.0f} | {sum(part.values()):.0f} |")


def _per_process(args, count: int) -> int:
    """Agents per agent process: ``--per-process``, or half of them (two processes)."""
    return args.per_process or max(1, math.ceil(count / 2))


def limit(args) -> int:
    grouping = "agents in two processes" if args.per_process is None else \
        f"agents {args.per_process} to a process"
    lines = [(f"the bare message pattern (tools/bench_swarm.py's limit: pymavlink pack and "
              "decode, UDP on loopback, no dynamics) with one process per vehicle and with "
              f"the {grouping}, beside the swarm itself in lockstep with its "
              f"{grouping}; {args.periods} lockstep periods, median of "
              f"{args.repeats}, interleaved"), "",
             (f"| N | limit, a process per vehicle | limit, {grouping} | swarm, "
              f"{grouping} | swarm / its limit | real time at "
              f"{args.rate} Hz needs |"), "|---|---|---|---|---|---|"]
    print("\n".join(lines), flush=True)
    work = Path(tempfile.mkdtemp(prefix="load-limit-"))
    cpu_rows = []
    for count in args.limit:
        group = _per_process(args, count)
        single, grouped, swarm = [], [], []
        for r in range(args.repeats):
            single.append(bench_swarm.limit_rate(count, args.periods, 26000))
            grouped.append(bench_swarm.limit_rate(count, args.periods, 26000,
                                                  per_process=group))
            swarm.append(bench_swarm.swarm_rate(
                bench_swarm.ring_scenario(count, work), args.periods, 24000,
                work / f"swarm-{count}-{r}", per_process=group))
        a, b, c = (statistics.median(run["periods_per_s"] for run in runs)
                   for runs in (single, grouped, swarm))
        verdict = "within the swarm's reach" if c >= args.rate else \
            ("within the limit, beyond the swarm" if max(a, b) >= args.rate
             else "**beyond the limit**")
        lines.append(f"| {count} | {a:.1f} | {b:.1f} | {c:.1f} | {c / b:.0%} | "
                     f"{args.rate} periods/s: {verdict} |")
        print(lines[-1], flush=True)
        cpu_rows += [_cpu_row(count, f"limit, {grouping}", grouped),
                     _cpu_row(count, f"swarm, {grouping}", swarm)]
    lines += ["", ("CPU per vehicle and period (µs, user + system of every thread, from "
                   "period 50 on; medians), and what a period costs in all against the "
                   f"{2e6 / args.rate:.0f} µs two cores offer at {args.rate} Hz:"), "",
              "| N | | plant | emulator | agent | a period in all |", "|---|---|---|---|---|---|",
              *cpu_rows]
    print("\n".join(lines[-len(cpu_rows) - 4:]), flush=True)
    costs = codec_costs()
    total = sum(pack + decode for _, pack, decode in costs)
    lines += ["", "| message (one of each per vehicle and period) | pack µs | decode µs |",
              "|---|---|---|", *(f"| {name} | {pack:.1f} | {decode:.1f} |"
                                 for name, pack, decode in costs),
              f"| all five | {sum(c[1] for c in costs):.1f} | {sum(c[2] for c in costs):.1f} |",
              "", (f"Pack + decode: {total:.0f} µs per vehicle and period, "
              f"{total * 1e-6 * 50 * args.rate:.2f} of a core for 50 vehicles at {args.rate} Hz.")]
    alone, bundled = datagram_costs()
    lines += ["", (f"A chaos frame over UDP on loopback, sent and received: {alone:.1f} µs of "
                   f"CPU one a datagram, {bundled:.1f} µs bundled 25 to a datagram "
                   "(chaoslink.transport.bundled).")]
    print("\n".join(lines[-(len(costs) + 7):]), flush=True)
    if args.report is not None:
        write_section(args.report, "load-limit", "\n".join([
            ("<!-- load-limit: generated by tools/load.py --limit --report; do not edit by "
            "hand -->"), (f"Command: `python tools/load.py --rate {args.rate} --limit "
            f"{' '.join(map(str, args.limit))}"
            + (f" --periods {args.periods}" if args.periods != LIMIT_PERIODS else "")
            + (f" --repeats {args.repeats}" if args.repeats != LIMIT_REPEATS else "")
            + (f" --per-process {args.per_process}" if args.per_process else "")
            + " --report`"), "", *lines]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
