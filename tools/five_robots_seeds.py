"""The five-robot experiment over many seeds: the table the README quotes.

    python tools/five_robots_seeds.py [--seeds 1-12] [--oscillator rossler|harmonic]

One line per seed (sync time, split, group errors, resync, σ error, events) and the
pooled event recall/precision at the end.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np


from chaoslink import load, simulate
from chaoslink.metrics import Samples, summarize
from chaoslink.oscillators import OSCILLATORS


def seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1-12", type=seeds)
    parser.add_argument("--oscillator", default="rossler", choices=sorted(OSCILLATORS))
    args = parser.parse_args()
    base = load("five-robots")
    base = dataclasses.replace(base, oscillator=OSCILLATORS[args.oscillator]())
    print("seed  sync   split         within   between  resync  σ err(med)  "
          "recall  precision  false(max/agent)  σ0 split/before  σ0 after/before")
    scorable = detected = events = false = 0
    worst = 0
    for seed in args.seeds:
        sc = dataclasses.replace(base, seed=seed)
        trace = simulate(sc)
        s = summarize(Samples.from_trace(trace), sc)
        t, sigma0 = trace.t, trace.sigma[:, 0]
        before = float(np.median(sigma0[(t > 150) & (t < 200)]))
        during = float(np.median(sigma0[(t > 300) & (t < 600)]))
        after = float(np.median(sigma0[t > 750]))
        split = s["splits"][0] if s["splits"] else None

        def fmt(v, spec=".4g"):
            return "   —  " if v is None else format(v, spec)

        print(f"{seed:4d}  {fmt(s['sync_time'], '5.1f')}  "
              + (f"{split['start']:5.1f}-{split['end']:5.1f}  {fmt(split['within_group_error'], '.1e')}"
                 f"  {fmt(split['between_group_error'], '6.3f')}" if split else " " * 30)
              + f"  {fmt(s['resync_time'], '6.1f')}  {fmt(s['sigma_rel_error_median'], '.2e')}"
              f"    {fmt(s['event_recall'], '.2f')}    {fmt(s['event_precision'], '.2f')}"
              f"       {s['event_false']} ({s['event_false_max_per_agent']})"
              f"            {during / before:5.2f}            {after / before:5.3f}")
        scorable += s["event_scorable_changes"]
        detected += round((s["event_recall"] or 0) * s["event_scorable_changes"])
        events += len(s["events"])
        false += s["event_false"]
        worst = max(worst, s["event_false_max_per_agent"])
    print(f"\npooled over {len(args.seeds)} seeds: recall {detected}/{scorable} = "
          f"{detected / max(scorable, 1):.3f}, precision {events - false}/{events} = "
          f"{(events - false) / max(events, 1):.3f}, at most {worst} false event(s) per agent "
          f"per run, {false / (len(args.seeds) * base.n_agents):.2f} per agent-run on average")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
