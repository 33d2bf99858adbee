"""Faults in the channel emulator, seeded: what they do to synchronization, σ and events.

    python tools/faults.py [--out docs/RELIABILITY.md] [--duration 130] [--quick]

Plant, emulator and five agents run in memory in lockstep (the tests' bus,
``tests/bus.py``) on five-robots with its wall brought near the start (the formation
splits at t ~ 90 instead of ~ 220), exchange period 0.02 (50 Hz; at time scale 1 a
time unit is a second, so 20 ms is one period). The emulator impairs the agent ↔ medium
links (``sitl.medium.Faults``, seeded per link and period): loss, latency with jitter
(a sample delayed d periods is used d periods late; jitter reorders samples),
duplication. For each level: the swarm's sync error (median over t in [50, 85], one
connected group, relative to the attractor's size), the median relative σ error
(``sigma_rel_error_median``), event recall and precision against the true link changes.

It writes the tables and a PNG plot into the report (``--out``) and prints them.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tools")]

from bus import Bus
from report import REPORT, write_section

from chaoslink.agent import Agent
from chaoslink.metrics import Samples, attractor_scale, group_error, summarize
from chaoslink.scenario import loads, with_overrides
from chaoslink.simulate import simulate
from sitl.medium import Faults, Medium
from sitl.plant import Plant

WALL = ("vertices = [[174.293, 175.707], [175.707, 174.293], [455.707, 454.293], "
        "[454.293, 455.707]]")
NEAR = ("vertices = [[79.293, 80.707], [80.707, 79.293], [160.707, 159.293], "
        "[159.293, 160.707]]")
PERIOD = 0.02
SYNC_WINDOW = (50.0, 85.0)  # one connected group: after sync, before the wall cuts it
GOAL = 0.02


def near_wall(duration: float):
    """five-robots with the wall near the start (see the module docstring)."""
    text = (ROOT / "chaoslink" / "scenarios" / "five-robots.toml").read_text(encoding="utf-8")
    assert WALL in text
    text = text.replace(WALL, NEAR).replace('name = "five-robots"', 'name = "near-wall"')
    text = text.replace("duration = 800.0", f"duration = {duration}")
    return with_overrides(loads(text), exchange_period=PERIOD, record_interval=0.1)


def run(scenario, faults: Faults, truth) -> dict:
    """One lockstep run in memory with ``faults``; its figures against ``truth``."""
    bus = Bus()
    plant, medium = Plant(scenario, clock_start=0.0), Medium(scenario, faults=faults)
    agents = [Agent(scenario, i) for i in range(scenario.n_agents)]
    bus.swarm(plant, medium, agents)
    bus.run(lambda: all(a.done() for a in agents) and medium.finished, max_time=1e6)
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    sigma = np.array([a.samples.sigma for a in agents]).T
    rho = np.array([a.samples.rho for a in agents]).T
    # the chaos link's faults do not move the vehicles: the true channel is the clean one
    samples = Samples(truth.t, x, sigma, rho, truth.gains, truth.p)
    summary = summarize(samples, scenario)
    error = group_error(x, np.arange(x.shape[1]), attractor_scale(x))
    window = (truth.t >= SYNC_WINDOW[0]) & (truth.t <= SYNC_WINDOW[1])
    links = medium.summary()["links"]
    lost = sum(link["uplink_lost"] + link["downlink_lost"] for link in links)
    sent = sum(link["uplink_received"] + link["downlink_sent"] for link in links)
    return {"sync_error": float(np.median(error[window])),
            "sigma_error": summary["sigma_rel_error_median"],
            "recall": summary["event_recall"], "precision": summary["event_precision"],
            "sync_time": summary["sync_time"], "lost_fraction": lost / max(1, sent),
            "finite": bool(np.all(np.isfinite(x)) and np.all(np.isfinite(sigma)))}


def sweeps(quick: bool) -> dict[str, list[tuple[float, dict]]]:
    """Fault kind → [(level, Faults kwargs)]."""
    if quick:
        return {"loss": [(v, {"loss": v}) for v in (0.0, 0.2)],
                "jitter": [(v, {"latency": v / 1e3, "jitter": v / 1e3}) for v in (0.0, 20.0)]}
    return {
        "loss": [(v, {"loss": v}) for v in (0.0, 0.05, 0.1, 0.2, 0.3, 0.5)],
        "jitter": [(v, {"latency": v / 1e3, "jitter": v / 1e3})
                   for v in (0.0, 5.0, 10.0, 20.0, 30.0, 50.0)],
        "duplicate": [(v, {"duplicate": v}) for v in (0.0, 0.1, 0.3, 0.5)],
        "loss 20 % + latency/jitter 20 ms": [(20.0, {"loss": 0.2, "latency": 0.02,
                                                     "jitter": 0.02})],
    }


LABELS = {"loss": "loss probability (each direction)",
          "jitter": "latency = jitter std (ms)", "duplicate": "duplication probability",
          "loss 20 % + latency/jitter 20 ms": "the goal point"}


def plot(results: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in results if len(results[k]) > 1]
    fig, axes = plt.subplots(3, len(kinds), figsize=(4.2 * len(kinds), 8.5), squeeze=False)
    for col, kind in enumerate(kinds):
        levels = [level for level, _ in results[kind]]
        rows = [r for _, r in results[kind]]
        for row, (key, name) in enumerate((("sync_error", "sync error (median, t 50-85)"),
                                           ("sigma_error", "σ relative error (median)"),
                                           ("recall", "event recall"))):
            ax = axes[row][col]
            ax.plot(levels, [np.nan if r[key] is None else r[key] for r in rows], "o-")
            if key != "recall":
                ax.axhline(GOAL, color="tab:red", lw=0.8, ls="--", label="2 % goal")
                ax.set_yscale("log")
                ax.legend(fontsize=7)
            else:
                ax.set_ylim(-0.05, 1.05)
            ax.set_xlabel(LABELS[kind], fontsize=8)
            ax.set_ylabel(name, fontsize=8)
            ax.grid(alpha=0.3)
    fig.suptitle("faults in the channel emulator: near-wall five-robots, lockstep, 50 Hz")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _f(value, spec: str) -> str:
    """A figure, or — where the run has none (no sync, no event detected)."""
    return "—" if value is None else format(value, spec)


def table(results: dict) -> list[str]:
    lines = []
    for kind, rows in results.items():
        lines += [f"**{kind}** ({LABELS[kind]})", "",
                  "| level | sync error | σ error | event recall | precision | sync time | "
                  "datagrams lost |", "|---|---|---|---|---|---|---|"]
        for level, r in rows:
            lines.append(f"| {level:g} | {_f(r['sync_error'], '.2e')} | "
                         f"{_f(r['sigma_error'], '.2e')} | {_f(r['recall'], '.2f')} | "
                         f"{_f(r['precision'], '.2f')} | {_f(r['sync_time'], 'g')} | "
                         f"{100 * r['lost_fraction']:.1f} % |")
        lines.append("")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=REPORT)
    parser.add_argument("--duration", type=float, default=130.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="two levels per kind")
    args = parser.parse_args()
    scenario = near_wall(args.duration)
    truth = simulate(scenario)
    started = time.perf_counter()
    results: dict = {}
    for kind, levels in sweeps(args.quick).items():
        results[kind] = []
        for level, kwargs in levels:
            r = run(scenario, Faults(seed=args.seed, **kwargs), truth)
            results[kind].append((level, r))
            print(f"{kind:>34} {level:>6g}: sync {_f(r['sync_error'], '.2e')}  σ "
                  f"{_f(r['sigma_error'], '.2e')}  recall {_f(r['recall'], '.2f')}  precision "
                  f"{_f(r['precision'], '.2f')}", flush=True)
    wall = time.perf_counter() - started
    png = args.out.with_name("reliability-faults.png")
    png.parent.mkdir(parents=True, exist_ok=True)
    plot(results, png)
    goal = results.get("loss 20 % + latency/jitter 20 ms", [(0, None)])[0][1]
    lines = table(results)
    section = "\n".join(["<!-- faults: generated by tools/faults.py; do not edit by hand -->",
                         f"Command: `python tools/faults.py` (seed {args.seed}, "
                         f"{args.duration:g} time units each, {wall:.0f} s in all on this "
                         "machine).", "", *lines, f"![faults]({png.name})", ""])
    if goal is not None:
        ok = goal["sigma_error"] is not None and goal["sync_error"] <= GOAL and \
            goal["sigma_error"] <= GOAL
        section += (f"\nGoal (sync and σ within 2 % at 20 % loss and 20 ms jitter): "
                    f"**{'met' if ok else 'not met'}** — sync error "
                    f"{_f(goal['sync_error'], '.2e')}, σ error {_f(goal['sigma_error'], '.2e')}."
                    "\n")
    write_section(args.out, "faults", section)
    print("\n".join(lines))
    print(f"wrote {args.out} and {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
