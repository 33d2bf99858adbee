"""Command line: argument parsing and printing only; the work is done by the library."""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
import time
from pathlib import Path

from .errors import ChaoslinkError

PARTS = {"agent": ("chaoslink.agent", "run one vehicle's agent (or several)"),
         "medium": ("sitl.medium", "run the channel emulator alone"),
         "plant": ("sitl.plant", "run the SITL plant alone")}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in PARTS:
        # each part parses its own options: argparse's REMAINDER would take a leading
        # --option of the part's for one of ours
        return importlib.import_module(PARTS[argv[0]][0]).main(argv[1:])
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except ChaoslinkError as exc:
        print(f"chaoslink: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("chaoslink: interrupted", file=sys.stderr)
        return 130


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: must be at least 1")
    return value


def _rate(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text}: must be a positive number of Hz")
    return value


def _parser() -> argparse.ArgumentParser:
    from sitl.spawn import START_METHODS  # standard library only: cheap to import

    parser = argparse.ArgumentParser(
        prog="chaoslink",
        description="Topology identification of mobile swarms by adaptive synchronization "
                    "of chaos: simulate, inspect.")
    sub = parser.add_subparsers(required=True, metavar="COMMAND")

    listing = sub.add_parser("scenarios", help="list the built-in scenarios")
    listing.set_defaults(handler=_scenarios)

    sim = sub.add_parser("simulate", help="run a scenario in process, write a run directory")
    sim.add_argument("scenario", help="built-in scenario name or path to a scenario .toml")
    sim.add_argument("--seed", type=int, help="random seed (initial states, jitter, noise)")
    sim.add_argument("--duration", type=float, help="simulated time units")
    sim.add_argument("--dt", type=float, help="integration step")
    sim.add_argument("--exchange-period", type=float,
                     help="hold r for this period (sampled coupling, as the swarm does)")
    sim.add_argument("--coupling", choices=["continuous", "sampled"])
    sim.add_argument("--out", type=Path, help="run directory (default runs/<scenario>-<seed>)")
    sim.add_argument("--backend", choices=["auto", "numba", "numpy"], default="auto",
                     help="compiled kernel or the NumPy reference (default: numba if present)")
    sim.add_argument("--no-progress", action="store_true", help="no progress bar")
    sim.set_defaults(handler=_simulate)

    sweep = sub.add_parser("sweep", help="run a scenario over a parameter grid and seeds")
    sweep.add_argument("scenario")
    sweep.add_argument("--param", required=True, metavar="NAME=START:STOP:STEP",
                       help="the grid, e.g. w=0:3:0.1 (a dotted path such as motion.w, or a "
                            "field name that is unique in the scenario)")
    sweep.add_argument("--seeds", type=int, default=1, metavar="K", help="seeds 1..K per point")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on a Dask distributed cluster (tcp://host:8786) instead of a "
                            "local process pool")
    sweep.add_argument("--workers", type=int, help="local pool size (default: CPU count)")
    sweep.add_argument("--duration", type=float)
    sweep.add_argument("--exchange-period", type=float,
                       help="sampled coupling with this period, as the swarm runs")
    sweep.add_argument("--out", type=Path, help="directory for sweep.csv and sweep.png")
    sweep.add_argument("--metrics", help="comma-separated metrics to plot "
                                         "(default: E_d,E_phi or the σ and event figures)")
    sweep.add_argument("--no-progress", action="store_true")
    sweep.set_defaults(handler=_sweep)

    stab = sub.add_parser("stability", help="is every topology of a run inside the (ν, ξ) "
                                            "stability region?")
    stab.add_argument("scenario")
    stab.add_argument("--seed", type=int)
    stab.add_argument("--duration", type=float)
    stab.set_defaults(handler=_stability)

    smap = sub.add_parser("stability-map", help="render the (ν, ξ) stability map to PNG")
    smap.add_argument("--out", type=Path, default=Path("stability-map.png"))
    smap.add_argument("--nu", default="0.1:3.0:0.1", metavar="START:STOP:STEP")
    smap.add_argument("--xi", default="0.1:7.0:0.1", metavar="START:STOP:STEP")
    smap.add_argument("--span", type=float, default=1000.0,
                      help="time units averaged per exponent")
    smap.add_argument("--no-progress", action="store_true")
    smap.set_defaults(handler=_stability_map)

    swarm = sub.add_parser("swarm", help="run a scenario as a SITL swarm: one process per "
                           "vehicle, MAVLink over UDP through the channel emulator")
    swarm.add_argument("scenario", help="built-in scenario name or path to a scenario .toml")
    swarm.add_argument("--seed", type=int)
    swarm.add_argument("--duration", type=float, help="simulated time units (default: the "
                       "scenario's)")
    swarm.add_argument("--exchange-period", type=float,
                       help="period of the H/r exchange (default 0.02 unless the scenario "
                            "sets one)")
    swarm.add_argument("--realtime", action="store_true",
                       help="follow the wall clock instead of lockstep")
    swarm.add_argument("--time-scale", type=float, default=1.0,
                       help="with --realtime: simulation units per wall-clock second")
    swarm.add_argument("--personality", choices=["px4", "ardupilot"], default="px4",
                       help="how the SITL vehicles behave as autopilots")
    swarm.add_argument("--frame", choices=["copter", "rover"], default="copter",
                       help="what the SITL vehicles say they are (ArduPilot: GUIDED is 4 "
                            "on a copter, 15 on a rover)")
    swarm.add_argument("--position-delay", type=float, default=0.0, metavar="S",
                       help="SITL vehicles get a position estimate S s after boot; until "
                            "then they refuse to arm, as autopilots waiting for GPS do")
    swarm.add_argument("--on-ground", action="store_true",
                       help="SITL copters start on the ground: the agents take off first "
                            "(MAV_CMD_NAV_TAKEOFF to the site's altitude)")
    swarm.add_argument("--base-port", type=int, default=14560,
                       help="vehicle i listens on BASE + 10 i (default 14560)")
    swarm.add_argument("--medium-port", type=int, help="the channel emulator's port "
                       "(default BASE + 10 N: the slot above the N vehicles)")
    swarm.add_argument("--loss", type=float, default=0.0, help="medium: loss probability")
    swarm.add_argument("--latency", type=float, default=0.0,
                       help="medium: mean uplink delay (simulation time units)")
    swarm.add_argument("--jitter", type=float, default=0.0,
                       help="medium: std of that delay (simulation time units)")
    swarm.add_argument("--duplicate", type=float, default=0.0,
                       help="medium: duplication probability")
    swarm.add_argument("--out", type=Path, help="run directory (default runs/<scenario>-"
                       "<seed>-swarm)")
    swarm.add_argument("--keep-parts", action="store_true",
                       help="keep each process's recording part beside the merged recording")
    swarm.add_argument("--agents-per-process", type=_positive_int, default=1, metavar="K",
                       help="serve K agents in each agent process (default 1: one process "
                            "per vehicle); each keeps its own sysid and links")
    swarm.add_argument("--telemetry-rate", type=_rate, default=20.0, metavar="HZ",
                       help="real time: each agent's LOCAL_POSITION_NED, dead-reckoned to "
                            "every period (default 20; lockstep: every period)")
    swarm.add_argument("--position-rate", type=_rate, default=20.0, metavar="HZ",
                       help="real time: the emulator's GLOBAL_POSITION_INT of each vehicle, "
                            "dead-reckoned to every r (default 20; lockstep: every period)")
    swarm.add_argument("--setpoint-rate", type=_rate, default=20.0, metavar="HZ",
                       help="real time: the least rate of each agent's setpoints, each "
                            "flown until the next (default 20; lockstep, formation and "
                            "tracks: every period)")
    swarm.add_argument("--key", metavar="FILE",
                       help="MAVLink 2 signing key for every link of the run (chaoslink "
                            "keygen FILE makes one)")
    swarm.add_argument("--require-signing", action="store_true",
                       help="refuse to start without --key")
    swarm.add_argument("--respawn", type=int, default=0, metavar="K",
                       help="real time: restart an agent process or the channel emulator "
                            "that dies, up to K times each; it rejoins the running swarm "
                            "(default 0: a part that dies stops the run)")
    swarm.add_argument("--start-method", choices=START_METHODS,
                       help="fork each child from the launcher, which has its modules and "
                            "kernel loaded (default on Linux: seconds faster), or exec a "
                            "fresh interpreter for each")
    swarm.add_argument("--no-progress", action="store_true")
    swarm.set_defaults(handler=_swarm)

    keygen = sub.add_parser("keygen", help="write a new MAVLink 2 signing key (32 random "
                                           "bytes, hex) to FILE, readable by you only")
    keygen.add_argument("file", type=Path)
    keygen.set_defaults(handler=_keygen)

    for name, (_module, text) in PARTS.items():  # dispatched in main(): listed for --help
        sub.add_parser(name, help=text, add_help=False)

    insp = sub.add_parser("inspect", help="read a run back from its recording and summarize it")
    insp.add_argument("run", type=Path, help="run directory or .rrd file")
    insp.add_argument("--plot", type=Path, metavar="FILE.png",
                      help="also draw σ, sync error and events to this PNG")
    insp.add_argument("--json", action="store_true", help="print the summary as JSON")
    insp.set_defaults(handler=_inspect)
    return parser


def _scenarios(_args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from .scenario import builtin_names, load

    table = Table(title="built-in scenarios")
    for column in ("name", "agents", "duration", "motion", "description"):
        table.add_column(column)
    for name in builtin_names():
        sc = load(name)
        table.add_row(name, str(sc.n_agents), f"{sc.duration:g}",
                      "leader + obstacles" if sc.motion else "static", sc.description)
    Console().print(table)
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from rich.console import Console

    from .runs import build_summary, write_run
    from .scenario import load, source_text, with_overrides
    from .simulate import simulate

    console = Console(stderr=True)
    base = load(args.scenario)
    overrides = {k: v for k, v in (("seed", args.seed), ("duration", args.duration),
                                   ("dt", args.dt), ("exchange_period", args.exchange_period),
                                   ("coupling", args.coupling)) if v is not None}
    scenario = with_overrides(base, **overrides)
    out = args.out or Path("runs") / f"{scenario.name}-{scenario.seed}"
    started = time.perf_counter()
    with _progress(console, not args.no_progress, f"simulating {scenario.name}") as update:
        trace = simulate(scenario, backend=args.backend, progress=update)
    integrated = time.perf_counter() - started
    summary = build_summary(trace)
    files = write_run(out, trace, summary, scenario_text=source_text(args.scenario),
                      overrides=overrides, wall_time=integrated)
    total = time.perf_counter() - started
    _print_summary(summary)
    print(f"\nrecording  {files.recording}\nsummary    {files.summary}")
    print(f"open it    {_rerun_command()} {files.recording}")
    print(f"wall time  {integrated:.2f} s simulating ({trace.backend}), "
          f"{total:.2f} s in all")
    return 0


def _swarm(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from sitl import swarm as sw

    from .scenario import load

    console = Console(stderr=True)
    base = load(args.scenario)
    overrides = {k: v for k, v in (("seed", args.seed), ("duration", args.duration))
                 if v is not None}
    overrides = sw.swarm_overrides(base, overrides, args.exchange_period)
    seed = overrides.get("seed", base.seed)
    out = args.out or Path("runs") / f"{base.name}-{seed}-swarm"
    options = sw.Options(realtime=args.realtime, time_scale=args.time_scale,
                         personality=args.personality, frame=args.frame,
                         position_delay=args.position_delay, base_port=args.base_port,
                         medium_port=args.medium_port, loss=args.loss, latency=args.latency,
                         jitter=args.jitter, duplicate=args.duplicate,
                         keep_parts=args.keep_parts,
                         agents_per_process=args.agents_per_process,
                         telemetry_rate=args.telemetry_rate,
                         position_rate=args.position_rate,
                         setpoint_rate=args.setpoint_rate,
                         on_ground=args.on_ground, key=args.key, respawn=args.respawn,
                         **({"start_method": args.start_method} if args.start_method else {}))
    if args.require_signing and args.key is None:
        print("chaoslink swarm: signing is required (--require-signing) but no key was given "
              "(fix: --key FILE; chaoslink keygen FILE makes one)", file=sys.stderr)
        return 2

    def announce(plan) -> None:
        table = Table(title=f"{base.name}: {len(plan.vehicles)} vehicles, channel emulator on "
                            f"udp {plan.host}:{plan.medium_port}", box=None)
        for column in ("vehicle", "sysid", "port", "MAVProxy", "MAVSDK"):
            table.add_column(column, no_wrap=True)
        for row in plan.table():
            table.add_row(str(row["vehicle"]), str(row["sysid"]), str(row["port"] or "external"),
                          row["mavproxy"], row["mavsdk"])
        Console(width=200).print(table)
        print(f"QGroundControl: Application Settings → Comm Links → UDP, add server "
              f"{plan.host}:PORT (one link per vehicle)\n")

    label = f"swarm {base.name} ({'real time' if args.realtime else 'lockstep'})"
    try:
        with _progress(console, not args.no_progress, label) as update:
            result = sw.run(args.scenario, overrides, out, options, announce=announce,
                            progress=update, notice=lambda text: console.print(
                                f"chaoslink swarm: {text}", markup=False, highlight=False))
    except sw.SwarmError as exc:
        print(f"chaoslink swarm: {exc}", file=sys.stderr)
        if exc.recording is not None:
            print(f"chaoslink swarm: what was recorded until then: {exc.recording} (parts and "
                  f"tlogs kept in {exc.recording.parent})", file=sys.stderr)
        return 128 + exc.signum if isinstance(exc, sw.SwarmInterrupted) else 1
    _print_summary(result.summary)
    channel = result.summary["swarm"]
    lost = sum(link["uplink_lost"] + link["downlink_lost"] for link in channel["links"])
    print(f"\nrecording  {result.recording}\nsummary    {result.out / 'summary.json'}")
    print(f"tlogs      {', '.join(channel['tlogs'])}")
    print(f"channel    {channel['periods']} periods, {lost} datagrams lost to emulated faults, "
          f"drops {channel['drops'] or 'none'}")
    print(f"refused    by the plant and the agents: {_part_drops(channel['part_drops'])}")
    print(f"open it    {_rerun_command()} {result.recording}")
    for restart in channel["restarts"]:
        print(f"restarted  {restart['part']} at period {restart['period']} (it exited with "
              f"code {restart['exit_code']})")
    for gap in channel["gaps"]:
        print(f"gap        {gap['signal']}: no samples from t = {gap['from']:g} to "
              f"{gap['to']:g} ({'the emulator' if gap['signal'] == 'channel' else 'its agent'}"
              " was down)")
    if "realtime" in channel:
        _print_deadlines(channel["realtime"])
    print(f"wall time  {result.wall_time:.1f} s ({channel['clock']})")
    return 0


def _part_drops(drops: dict) -> str:
    """What the plant's and the agents' links dropped (summary ``swarm.part_drops``),
    where and by reason; ``none`` when nothing was."""
    def reasons(counts: dict) -> str:
        return ", ".join(f"{reason} {n}" for reason, n in sorted(counts.items()))

    found = [f"plant vehicle {i}: {reasons(d)}" for i, d in drops["plant"].items() if d]
    for i, links in enumerate(drops["agents"]):
        found += [f"agent {i} {link} link: {reasons(d)}" for link, d in links.items() if d]
    found += [f"agents {p['agents'][0]}-{p['agents'][-1]} shared medium link: "
              f"{reasons(p['drops'])}" for p in drops["agent_processes"] if p["drops"]]
    return "; ".join(found) or "none"


def _print_deadlines(rt: dict) -> None:
    """A real-time run's deadlines: how many were missed, when (the largest spell), and
    which processes' loops stalled (summary.json's ``swarm.realtime``)."""
    line = f"deadlines  {rt['missed_deadlines']} missed of {rt['periods']} periods"
    if rt["latency_ms_p50"] is not None:
        line += f", latency p50 {rt['latency_ms_p50']:g} ms, p99 {rt['latency_ms_p99']:g} ms"
    if rt["missed_spells"]:
        worst = max(rt["missed_spells"], key=lambda s: s["missed"])
        line += (f"; {rt['missed_spell_count']} spell(s), the largest {worst['missed']} at "
                 f"t = {worst['t']:g}–{worst['until']:g} (agents "
                 f"{', '.join(map(str, worst['agents']))})")
    print(line)
    stalled = []
    for name, figures in rt.get("stalls", {}).items():
        for kind, what in (("late", "woke late"), ("long", "busy")):
            if figures[kind]:
                stalled.append(f"{name} {what} {figures[kind]}× (longest "
                               f"{1e3 * figures[f'worst_{kind}_s']:.1f} ms)")
    if stalled:
        print(f"stalls     {'; '.join(stalled)} (loops over 5 ms late or long)")


def _keygen(args: argparse.Namespace) -> int:
    import secrets

    try:
        fd = os.open(args.file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        print(f"chaoslink keygen: {args.file} exists; not overwritten (a key in use would "
              "be lost)", file=sys.stderr)
        return 1
    with os.fdopen(fd, "w") as handle:
        handle.write(secrets.token_bytes(32).hex() + "\n")
    print(f"signing key written to {args.file} (mode 600): give it to every part with --key")
    return 0


def _rerun_command() -> str:
    """The viewer installed beside this interpreter (pip puts it in the same bin/)."""
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else "rerun"


class _progress:
    """A rich progress bar as a context manager yielding the ``progress(done, total)`` callback."""

    def __init__(self, console, enabled: bool, label: str) -> None:
        self.console, self.enabled, self.label = console, enabled, label

    def __enter__(self):
        if not self.enabled:
            return None
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self.bar = Progress(TextColumn("{task.description}"), BarColumn(),
                            TextColumn("{task.percentage:>3.0f}%"), TimeRemainingColumn(),
                            console=self.console, transient=True,
                            auto_refresh=False)  # no thread: `swarm` forks its children
        self.bar.start()
        # the first chunk of a first run includes compiling the numba kernel
        self.task = self.bar.add_task(f"{self.label} (a first run compiles the kernel, ~20 s)",
                                      total=1.0)
        return lambda done, total: self.bar.update(self.task, completed=done / total,
                                                   description=self.label, refresh=True)

    def __exit__(self, *exc) -> None:
        if self.enabled:
            self.bar.stop()


def _print_summary(summary: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    def fmt(value, spec: str = ".4g") -> str:
        return "—" if value is None else format(value, spec)

    table = Table(title=f"{summary['scenario']} · seed {summary['seed']} · {summary['mode']}",
                  show_header=False)
    table.add_column("metric")
    table.add_column("value")
    rows = [
        ("agents", str(summary["n_agents"])),
        ("duration / dt", f"{summary['duration']:g} / {summary['dt']:g}"),
        ("coupling", summary["coupling"] + (f" (exchange {summary['exchange_period']:g})"
                                            if summary["exchange_period"] else "")),
        ("sync time", fmt(summary["sync_time"])),
        ("resync after last change", fmt(summary["resync_time"])),
        ("σ relative error (median)", fmt(summary["sigma_rel_error_median"], ".2e")),
        ("topology changes", str(len(summary["topology_changes"]))),
        ("events detected", str(len(summary["events"]))),
        ("event recall / precision", f"{fmt(summary['event_recall'], '.2f')} / "
                                     f"{fmt(summary['event_precision'], '.2f')}"),
        ("event median delay", fmt(summary["event_median_delay"], ".2f")),
        ("false events (max per agent)", f"{summary['event_false']} "
                                         f"({summary['event_false_max_per_agent']})"),
    ]
    for split in summary["splits"]:
        rows.append((f"split {split['start']:.1f}–{split['end']:.1f}",
                     f"groups {split['groups']}, within {fmt(split['within_group_error'], '.2e')}"
                     f", between {fmt(split['between_group_error'], '.2f')}"))
    for name, value in rows:
        table.add_row(name, value)
    Console().print(table)


def _sweep(args: argparse.Namespace) -> int:
    import os
    from concurrent.futures import ProcessPoolExecutor

    from rich.console import Console

    from .scenario import load, source_text
    from .sweep import parse_grid, plot_sweep, run_sweep, write_csv

    name, values = parse_grid(args.param)
    scenario = load(args.scenario)  # validates the name and the file before anything runs
    text = source_text(args.scenario)
    overrides = {k: v for k, v in (("duration", args.duration),
                                   ("exchange_period", args.exchange_period)) if v is not None}
    seeds = list(range(1, args.seeds + 1))
    out = args.out or Path("runs") / f"sweep-{scenario.name}-{name.split('.')[-1]}"
    out.mkdir(parents=True, exist_ok=True)
    console = Console(stderr=True)
    label = f"{len(values)} x {len(seeds)} runs"
    if args.scheduler:
        try:
            from distributed import Client
        except ImportError:
            print("chaoslink: error: --scheduler needs Dask (fix: pip install "
                  "'chaoslink[dask]')", file=sys.stderr)
            return 2
        with Client(args.scheduler) as client, \
                _progress(console, not args.no_progress, f"{label} on {args.scheduler}") as bar:
            rows = run_sweep(text, args.scenario, name, values, seeds, client.get_executor(),
                             overrides=overrides, progress=bar)
    else:
        workers = args.workers or os.cpu_count() or 1
        with ProcessPoolExecutor(max_workers=workers) as pool, \
                _progress(console, not args.no_progress, f"{label} on {workers} processes") as bar:
            rows = run_sweep(text, args.scenario, name, values, seeds, pool,
                             overrides=overrides, progress=bar)
    metrics = (args.metrics.split(",") if args.metrics else
               [m for m in ("E_d", "E_phi") if m in rows[0]]
               or ["sigma_rel_error_median", "event_recall"])
    csv_path = write_csv(rows, out / "sweep.csv")
    png_path = plot_sweep(rows, name, metrics, out / "sweep.png")
    key = name.split(".")[-1]
    for row in rows:
        print(f"{key} = {row[key]:<8g} seed {row['seed']:<3d} "
              + "  ".join(f"{m} = {row.get(m)!s:>12}" for m in metrics))
    print(f"\ncsv        {csv_path}\nplot       {png_path}")
    return 0


def _stability(args: argparse.Namespace) -> int:
    import numpy as np

    from .scenario import load, with_overrides
    from .simulate import simulate
    from .stability import classify, network_xi, stable_interval
    from .topology import link_pattern_changes

    scenario = with_overrides(load(args.scenario), seed=args.seed, duration=args.duration)
    nu, gamma = scenario.estimator.nu, scenario.estimator.gamma
    interval = stable_interval(nu)
    if interval is None:
        print(f"no stable ξ at ν = {nu}: the synchronous state is never stable")
        return 1
    print(f"stability region at ν = {nu:g}: {interval[0]:.3f} <= ξ <= {interval[1]:.3f} "
          "(largest transverse Lyapunov exponent of the linearized adaptive system < 0; "
          "scan step 0.05, ends bisected to 1e-3, 2000 time units per exponent)")
    trace = simulate(scenario)
    for k in link_pattern_changes(trace.gains):
        t = trace.t[k]
        whole = network_xi(trace.gains[k], gamma)
        connected = not np.any(np.abs(whole) < 1e-9)
        parts = []
        for v in classify(trace.gains[k], gamma, interval):
            if v.stable is None:
                parts.append(f"{list(v.members)} isolated")
            else:
                parts.append(f"{list(v.members)} ξ {[round(x, 2) for x in v.xi]} "
                             f"{'inside' if v.stable else 'OUTSIDE'}")
        print(f"t = {t:7.1f}  {'connected   ' if connected else 'disconnected (a ξ = 0 mode)'}"
              f"  " + ";  ".join(parts))
    return 0


def _stability_map(args: argparse.Namespace) -> int:
    from rich.console import Console

    from .plots import plot_stability_map
    from .stability import stability_map
    from .sweep import parse_grid

    _, nus = parse_grid(f"nu={args.nu}")
    _, xis = parse_grid(f"xi={args.xi}")
    console = Console(stderr=True)
    with _progress(console, not args.no_progress,
                   f"{len(nus)} x {len(xis)} exponents (cached after the first time)") as bar:
        smap = stability_map(nus, xis, span=args.span, progress=bar)
    plot_stability_map(smap, args.out)
    adaptive, classic = smap.interval(0.5), smap.interval(0.5, "classic")
    print(f"map        {args.out}  (ν {nus[0]:g}..{nus[-1]:g}, ξ {xis[0]:g}..{xis[-1]:g}, "
          f"span {args.span:g})")
    if adaptive:
        print(f"ν = 0.5    adaptive {adaptive[0]:.2f}..{adaptive[1]:.2f}, classic MSF "
              f"{classic[0]:.2f}..{classic[1]:.2f} (grid resolution); the paper quotes 0.7..4.8")
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from .runs import summary_from_recording

    summary = summary_from_recording(args.run)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary)
    if args.plot:
        from .plots import plot_run
        from .recording import read
        from .runs import find_recording

        plot_run(read(find_recording(args.run)).samples, summary, args.plot)
        print(f"plot       {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
