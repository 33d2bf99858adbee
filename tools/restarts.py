"""Parts killed with SIGKILL in a running swarm of real processes, and restarted.

    python tools/restarts.py [--time-scale 2] [--duration 300] [--kill-at 100]
                             [--parts agent medium] [--report]

Each experiment runs ``chaoslink swarm static-five --realtime --respawn 1`` (exchange
period 0.05), waits until vehicle 2 has flown ``--kill-at`` time units (from the
LOCAL_POSITION_NED stamps in its tlog, which its agent writes as it goes), kills one
part with SIGKILL and lets the launcher restart it:

* ``agent``: agent 2's process. Figures: its gap in the recording, how long after the
  gap its σ is back within 2 % of the true σ (median over 50 time units, from then on),
  and the others' median σ error meanwhile.
* ``medium``: the channel emulator. Figures: the channel's gap, each agent's failsafe
  counts (holds of its vehicle for a lost chaos link; mode losses: its autopilot's own
  failsafe took the vehicle), σ just before the kill and just after the gap against the
  true σ, and when every agent's σ is back within 2 %.

Both also report the real-time figures of the run (latency, missed deadlines, periods
run without r). ``--report`` writes them into docs/RELIABILITY.md.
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

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tools")]

from procs import flown, pids
from report import REPORT, write_section

from chaoslink.channel import true_sigma
from chaoslink.metrics import settled_from
from chaoslink.recording import read

LIMIT = 0.02
WINDOW = 100  # samples (record interval 0.5: 50 time units) of the median σ error


def experiment(part: str, args) -> dict:
    out = Path(tempfile.mkdtemp(prefix=f"restart-{part}-")) / "run"
    argv = [sys.executable, "-m", "chaoslink.cli", "swarm", "static-five", "--realtime",
            "--time-scale", f"{args.time_scale:g}", "--duration", f"{args.duration:g}",
            "--exchange-period", "0.05", "--respawn", "1", "--out", str(out),
            "--no-progress", "--base-port", str(args.base_port)]
    launcher = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
    try:
        deadline = time.monotonic() + 120
        while flown(out / "vehicle-2.tlog") < args.kill_at:
            if time.monotonic() > deadline or launcher.poll() is not None:
                raise SystemExit(f"{part}: the swarm did not start flying")
            time.sleep(0.5)
        victim = pids(str(out), "chaoslink.agent", "--id", "2") if part == "agent" else \
            pids(str(out), "sitl.medium")
        killed_wall = time.time()
        os.kill(victim[0], signal.SIGKILL)
        _, stderr = launcher.communicate(timeout=args.duration / args.time_scale + 300)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    if launcher.returncode != 0:
        raise SystemExit(f"{part}: the run failed:\n{stderr[-3000:]}")
    summary = json.loads((out / "summary.json").read_text())
    swarm = summary["swarm"]
    samples = read(out / "static-five.rrd").samples
    truth = true_sigma(samples.gains)
    error = np.abs(samples.sigma - truth) / truth
    [gap] = swarm["gaps"]
    after = samples.t > gap["to"]
    result = {"part": part, "gap": gap, "restarts": swarm["restarts"],
              "killed_wall": killed_wall, "failsafe": swarm["failsafe"],
              "realtime": swarm["realtime"],
              "command": " ".join(["chaoslink", *argv[3:-5], "--out", "RUN"])}
    if part == "agent":
        result["back"] = settled_from(samples.t[after], error[after, 2], limit=LIMIT,
                                      window=WINDOW)
    else:
        before = samples.t <= gap["from"]
        result["before"] = [float(e) for e in error[before][-1]]
        result["just_after"] = [float(e) for e in error[after][0]]
        backs = [settled_from(samples.t[after], error[after, i], limit=LIMIT, window=WINDOW)
                 for i in range(error.shape[1])]
        result["back"] = None if None in backs else max(backs)
    return result


def lines_of(results: list[dict], args) -> list[str]:
    out = [(f"static-five, real time at time scale {args.time_scale:g} (exchange period 0.05: "
           f"{20 * args.time_scale:g} Hz), {args.duration:g} time units, "
           f"`--respawn 1`; the part is killed once vehicle 2 has flown {args.kill_at:g} "
           "time units."), ""]
    for r in results:
        gap, rt = r["gap"], r["realtime"]
        down = gap["to"] - gap["from"]
        back = "never within the run" if r["back"] is None else \
            f"{r['back'] - gap['to']:.1f} time units after the gap"
        if r["part"] == "agent":
            out += [(f"**Agent 2 killed** (`{r['command']}`, then `kill -9` of agent 2): its "
                    f"samples stop at t = {gap['from']:g} and start again at t = "
                    f"{gap['to']:g} ({down:.1f} time units, {down / args.time_scale:.1f} s of "
                    "wall time: a new process, forked from the launcher, and its vehicle's "
                    f"arming and mode handshake). Its σ is back within 2 %: {back}.")]
        else:
            holds = sum(f["holds"] for f in r["failsafe"])
            losses = sum(f["mode_losses"] for f in r["failsafe"])
            out += [(f"**Emulator killed** (`{r['command']}`, then `kill -9` of the medium): "
                    f"no channel from t = {gap['from']:g} to {gap['to']:g} ({down:.1f} time "
                    f"units, {down / args.time_scale:.1f} s of wall time). Vehicles put in "
                    f"their hold mode by their agent: {holds} of 5; taken by their autopilot's "
                    f"own failsafe (mode losses, before or meanwhile): {losses}. σ error just "
                    f"before the kill: {', '.join(f'{100 * e:.1f} %' for e in r['before'])}; "
                    f"just after the gap: "
                    f"{', '.join(f'{100 * e:.1f} %' for e in r['just_after'])} (σ kept "
                    f"while r was missing). Every agent's σ back within 2 %: {back}.")]
        out += ["", (f"  Real time: latency p50 {rt['latency_ms_p50']} ms, p99 "
                    f"{rt['latency_ms_p99']} ms; {rt['missed_deadlines']} of {rt['periods']} "
                    f"agent periods missed their r, {rt.get('periods_without_r', 0)} of them "
                    "run without r (past HOLD_TIME)."), ""]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--parts", nargs="+", choices=("agent", "medium"),
                        default=["agent", "medium"])
    parser.add_argument("--time-scale", type=float, default=2.0)
    parser.add_argument("--duration", type=float, default=300.0)
    parser.add_argument("--kill-at", type=float, default=100.0)  # static-five syncs by ~75
    parser.add_argument("--base-port", type=int, default=27000)
    parser.add_argument("--report", type=Path, nargs="?", const=REPORT)
    args = parser.parse_args()
    results = [experiment(part, args) for part in args.parts]
    lines = lines_of(results, args)
    print("\n".join(lines))
    if args.report is not None:
        command = "python tools/restarts.py " + " ".join(
            [f"--time-scale {args.time_scale:g}", f"--duration {args.duration:g}",
             f"--kill-at {args.kill_at:g}", "--report"])
        write_section(args.report, "restarts", "\n".join([
            "<!-- restarts: generated by tools/restarts.py --report; do not edit by hand -->",
            f"Command: `{command}` (run on {time.strftime('%Y-%m-%d')})", "", *lines]).rstrip())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
