"""Run directories: one ``.rrd`` recording plus ``summary.json``, written and read back.

``summary.json`` is deterministic: same scenario and seed, same file. Wall-clock
figures live in the recording's properties and on the command line only.

The recording module is imported where it is used, not here: importing Rerun starts
its threads, and a swarm launcher forks its children from a process that must not
have any (``sitl.swarm``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from . import __version__
from .metrics import Samples, summarize
from .scenario import Scenario, loads, with_overrides
from .simulate import Trace

SUMMARY = "summary.json"


def load_scenario(name_or_path: str, overrides: dict | None = None) -> Scenario:
    """A built-in or file scenario with command-line overrides applied."""
    from .scenario import load

    return with_overrides(load(name_or_path), **(overrides or {}))


def identity(scenario: Scenario, mode: str) -> dict:
    """The keys of the run contract that say what was run."""
    return {
        "scenario": scenario.name,
        "seed": scenario.seed,
        "duration": scenario.duration,
        "dt": scenario.dt,
        "coupling": scenario.coupling,
        "exchange_period": (scenario.exchange_steps * scenario.dt
                            if scenario.coupling == "sampled" else None),
        "record_interval": scenario.record_interval,
        "mode": mode,
        "version": __version__,
    }


def build_summary(trace: Trace, mode: str = "simulate") -> dict:
    return {**identity(trace.scenario, mode),
            **summarize(Samples.from_trace(trace), trace.scenario)}


@dataclass(frozen=True)
class RunFiles:
    directory: Path
    recording: Path
    summary: Path
    recording_id: str


def write_run(out_dir: Path, trace: Trace, summary: dict, *, scenario_text: str,
              overrides: dict, mode: str = "simulate", wall_time: float = 0.0) -> RunFiles:
    """Write the recording and ``summary.json`` into ``out_dir`` (created if needed)."""
    from .recording import RunInfo, write  # not at module level: see the docstring

    out_dir.mkdir(parents=True, exist_ok=True)
    rrd = out_dir / f"{trace.scenario.name}.rrd"
    info = RunInfo(trace.scenario.name, scenario_text, overrides, mode, __version__, wall_time)
    recording_id = write(rrd, trace, summary, info)
    target = out_dir / SUMMARY
    target.write_text(json.dumps(summary, indent=2, sort_keys=False) + "\n", encoding="utf-8")
    return RunFiles(out_dir, rrd, target, recording_id)


def find_recording(path: Path) -> Path:
    """The ``.rrd`` of a run directory, or ``path`` itself if it is one."""
    if path.is_dir():
        found = sorted(path.glob("*.rrd"))
        if len(found) != 1:
            from .errors import RecordingError
            raise RecordingError(f"{path}: expected one .rrd file, found {len(found)}")
        return found[0]
    return path


def summary_from_recording(path: Path) -> dict:
    """Re-derive the summary from a recording alone, with Rerun's reader."""
    from .recording import read

    recorded = read(find_recording(path))
    props = recorded.properties
    scenario = with_overrides(loads(props["scenario_toml"], source=f"{path} (embedded)"),
                              **json.loads(props["overrides"]))
    out = {**identity(scenario, props["mode"]) | {"version": props["version"]},
           **summarize(recorded.samples, scenario)}
    if "gaps" in props:  # a swarm run with restarts: each vehicle's time without samples
        out["gaps"] = json.loads(props["gaps"])
    return out
