"""Command line: argument parsing and printing only; the work is done by the library."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .errors import ChaoslinkError


def main(argv: list[str] | None = None) -> int:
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


def _parser() -> argparse.ArgumentParser:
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
    from .scenario import load, with_overrides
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
    files = write_run(out, trace, summary, scenario_text=_source_text(args.scenario),
                      overrides=overrides, wall_time=integrated)
    total = time.perf_counter() - started
    _print_summary(summary)
    print(f"\nrecording  {files.recording}\nsummary    {files.summary}")
    print(f"open it    {_rerun_command()} {files.recording}")
    print(f"wall time  {integrated:.2f} s simulating ({trace.backend}), "
          f"{total:.2f} s in all")
    return 0


def _rerun_command() -> str:
    """The viewer installed beside this interpreter (pip puts it in the same bin/)."""
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else "rerun"


def _source_text(name_or_path: str) -> str:
    from importlib import resources

    path = Path(name_or_path)
    if path.is_file():
        return path.read_text(encoding="utf-8")
    return (resources.files("chaoslink") / "scenarios" / f"{name_or_path}.toml").read_text(
        encoding="utf-8")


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
                            console=self.console, transient=True)
        self.bar.start()
        # the first chunk of a first run includes compiling the numba kernel
        self.task = self.bar.add_task(f"{self.label} (a first run compiles the kernel, ~20 s)",
                                      total=1.0)
        return lambda done, total: self.bar.update(self.task, completed=done / total,
                                                   description=self.label)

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
