"""The identification and control figures the README quotes.

    python tools/identification_table.py [--seeds 1-3]

three-ellipses: per-link median and 95th-percentile relative error of Â against the
true A (outside 40 units after each line-of-sight switch), blocked links recognized,
and the lag after a switch; formation: E_d and E_φ with w = 0 and w = 0.1.
"""

from __future__ import annotations

import argparse
import dataclasses

from chaoslink import load, simulate
from chaoslink.metrics import Samples, summarize


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1-3")
    args = parser.parse_args()
    lo, _, hi = args.seeds.partition("-")
    seeds = range(int(lo), int(hi or lo) + 1)
    sc = load("three-ellipses")
    print("three-ellipses (3000 units)")
    print("seed  switches  median |Â/A-1| per link (0-1, 0-2, 1-2)   p95 per link"
          "                 blocked reported   lag median / max")
    for seed in seeds:
        scs = dataclasses.replace(sc, seed=seed)
        s = summarize(Samples.from_trace(simulate(scs)), scs)
        med = s["ahat_rel_error_median_per_link"]
        p95 = s["ahat_rel_error_p95_per_link"]
        blocked = s["ahat_blocked_reported_fraction"]
        print(f"{seed:4d}  {s['ahat_switches']:8d}  "
              + "  ".join(f"{med[k] * 100:5.2f} %" for k in ("0-1", "0-2", "1-2"))
              + "        " + "  ".join(f"{p95[k] * 100:5.2f} %" for k in ("0-1", "0-2", "1-2"))
              + "       " + " ".join(f"{blocked[k]:.3f}" for k in ("0-1", "0-2", "1-2"))
              + f"   {s['ahat_switch_lag_median']:.1f} / {s['ahat_switch_lag_max']:.1f}")
    form = load("formation")
    print("\nformation (paper Sec. 7 parameters), E over t in [100, 200]")
    for w in (0.0, 0.1):
        scw = dataclasses.replace(form, motion=dataclasses.replace(form.motion, w=w))
        s = summarize(Samples.from_trace(simulate(scw)), scw)
        print(f"  w = {w:<4g} E_d = {s['E_d']:.3e}   E_phi = {s['E_phi']:.3e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
