"""The command line, run as a user runs it (a real subprocess)."""

import json
import subprocess
import sys
from pathlib import Path


def _run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "chaoslink.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=600)


def test_scenarios_lists_the_builtins():
    out = _run("scenarios")
    assert out.returncode == 0
    assert "five-robots" in out.stdout and "static-five" in out.stdout


def test_simulate_then_inspect(tmp_path):
    out = _run("simulate", "static-five", "--duration", "30", "--seed", "3",
               "--out", str(tmp_path), "--no-progress")
    assert out.returncode == 0, out.stderr
    assert "sync time" in out.stdout and "rerun " in out.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["seed"] == 3 and summary["duration"] == 30.0
    insp = _run("inspect", str(tmp_path), "--json", "--plot", str(tmp_path / "plot.png"))
    assert insp.returncode == 0, insp.stderr
    assert json.loads(insp.stdout.split("\nplot")[0]) == summary
    assert (tmp_path / "plot.png").stat().st_size > 10_000


def test_simulate_with_an_exchange_period_is_sampled(tmp_path):
    out = _run("simulate", "static-five", "--duration", "10", "--exchange-period", "0.05",
               "--out", str(tmp_path), "--no-progress")
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["coupling"] == "sampled" and summary["exchange_period"] == 0.05


def test_errors_are_one_clear_line_and_exit_2(tmp_path):
    out = _run("simulate", "five-robot")
    assert out.returncode == 2 and "unknown scenario" in out.stderr and "five-robots" in out.stderr
    assert "Traceback" not in out.stderr
    out = _run("simulate", "static-five", "--dt", "0.3")
    assert out.returncode == 2 and "dt" in out.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("version = 1\nname = 'x'\n[agents]\npositions = [[0, 0]]\n")
    out = _run("simulate", str(bad))
    assert out.returncode == 2 and str(bad) in out.stderr and "agents.positions" in out.stderr
    out = _run("inspect", str(tmp_path))
    assert out.returncode == 2 and "expected one .rrd" in out.stderr


def test_the_entry_point_is_installed():
    exe = Path(sys.executable).parent / "chaoslink"
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "simulate" in out.stdout


def test_sweep_writes_csv_and_plot(tmp_path):
    out = _run("sweep", "formation", "--param", "w=0:0.1:0.1", "--duration", "200",
               "--workers", "2", "--out", str(tmp_path), "--no-progress")
    assert out.returncode == 0, out.stderr
    rows = (tmp_path / "sweep.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("w,seed,") and "E_d" in rows[0]
    assert (tmp_path / "sweep.png").stat().st_size > 10_000
    out = _run("sweep", "formation", "--param", "w=0:1")
    assert out.returncode == 2 and "START:STOP:STEP" in out.stderr


def test_stability_reports_every_topology(tmp_path):
    out = _run("stability", "five-robots", "--duration", "300")
    assert out.returncode == 0, out.stderr
    assert "stability region at ν = 0.5" in out.stdout
    assert "disconnected (a ξ = 0 mode)" in out.stdout and "inside" in out.stdout


def test_stability_map_renders_and_caches(tmp_path):
    env_args = ("stability-map", "--nu", "0.5:1.0:0.5", "--xi", "1:6:5", "--span", "200",
                "--out", str(tmp_path / "map.png"), "--no-progress")
    import os
    env = {**os.environ, "CHAOSLINK_CACHE": str(tmp_path)}
    first = subprocess.run([sys.executable, "-m", "chaoslink.cli", *env_args], capture_output=True,
                           text=True, env=env, timeout=600)
    assert first.returncode == 0, first.stderr
    assert (tmp_path / "map.png").stat().st_size > 10_000
    assert len(list((tmp_path / "chaoslink").glob("stability-*.npz"))) == 1


def test_one_agent_process_for_several_vehicles_refuses_ambiguous_arguments(tmp_path):
    base = ["agent", "--scenario", "static-five", "--medium", "udpout:127.0.0.1:9"]
    out = _run(*base, "--id", "0", "--id", "1", "--vehicle", "udpout:127.0.0.1:9")
    assert out.returncode == 2 and "2 --id but 1 --vehicle" in out.stderr
    two = ["--id", "0", "--vehicle", "udpout:127.0.0.1:9", "--id", "1", "--vehicle",
           "udpout:127.0.0.1:19"]
    out = _run(*base, *two, "--tlog", str(tmp_path / "vehicle.tlog"))
    assert out.returncode == 2 and "put {id} in the path" in out.stderr
    out = _run(*base, *two[:4], *two[:4])
    assert out.returncode == 2 and "given twice" in out.stderr
    assert not list(tmp_path.iterdir())  # refused before any file was opened


def test_telemetry_position_and_setpoint_rates_not_positive_numbers_are_refused(tmp_path):
    agent = ["agent", "--scenario", "static-five", "--medium", "udpout:127.0.0.1:9",
             "--id", "0", "--vehicle", "udpout:127.0.0.1:9", "--realtime"]
    out = _run(*agent, "--telemetry-rate", "0")
    assert out.returncode == 2 and "--telemetry-rate 0: must be a positive" in out.stderr
    out = _run(*agent, "--setpoint-rate", "-5")
    assert out.returncode == 2 and "--setpoint-rate -5: must be a positive" in out.stderr
    for option in ("--telemetry-rate", "--position-rate", "--setpoint-rate"):
        out = _run("swarm", "static-five", "--realtime", option, "nan", "--out",
                   str(tmp_path / "run"))
        assert out.returncode == 2 and option in out.stderr and "positive" in out.stderr
    assert not (tmp_path / "run").exists()  # refused before anything started


def test_the_swarms_default_rates_are_the_agents_and_the_emulators():
    from chaoslink import exchange as ex
    from chaoslink.agent import SETPOINT_RATE, TELEMETRY_RATE
    from chaoslink.cli import _parser
    from sitl.medium import POSITION_RATE
    from sitl.swarm import Options

    args = _parser().parse_args(["swarm", "static-five"])
    assert args.telemetry_rate == args.position_rate == Options().telemetry_rate == \
        Options().position_rate == TELEMETRY_RATE == POSITION_RATE == ex.TELEMETRY_RATE
    assert args.setpoint_rate == Options().setpoint_rate == SETPOINT_RATE == ex.SETPOINT_RATE
