"""`chaoslink swarm` with real processes over real UDP on loopback.

The full default five-robots run is made once (about three minutes) and read back
from its run directory: the invariant against the in-process sampled run, the
paper's thresholds, the summary and the tlogs. The other runs are short.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from procs import children, part_name, udp_ports
from pymavlink import mavutil
from rerun.chunk import RrdReader

from chaoslink import load
from chaoslink.recording import _columns, _series, read
from chaoslink.runs import build_summary, load_scenario
from chaoslink.simulate import simulate
from sitl import swarm as sw
from sitl.spawn import argv_of

CLI = [sys.executable, "-m", "chaoslink.cli"]
# each test its own ports (CI may run several suites on one host: keep clear of 14560)
PORTS = iter(range(24000, 40000, 500))


def _swarm(*args, timeout=900, cwd=None):
    cli = CLI if cwd is None else [sys.executable, "-P", *CLI[1:]]  # not cwd's packages
    return subprocess.run([*cli, "swarm", *args, "--no-progress", "--base-port",
                           str(next(PORTS))], capture_output=True, text=True, timeout=timeout,
                          check=False, cwd=cwd)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("swarm") / "five-robots"
    result = _swarm("five-robots", "--out", str(out))
    assert result.returncode == 0, result.stderr[-3000:]
    return out, result


@pytest.fixture(scope="module")
def in_process():
    base = load("five-robots")
    return simulate(load_scenario("five-robots", sw.swarm_overrides(base, {}, None)))


def test_lockstep_swarm_equals_the_in_process_sampled_run(full_run, in_process):
    out, _ = full_run
    samples = read(out / "five-robots.rrd").samples
    trace = in_process
    assert samples.x.shape == trace.x.shape
    first = trace.t <= 50.0
    for got, want in ((samples.x, trace.x), (samples.sigma, trace.sigma),
                      (samples.p, trace.p), (samples.rho, trace.rho)):
        assert np.max(np.abs(got[first] - want[first])) <= 1e-9
        assert np.max(np.abs(got - want)) <= 1e-9  # and over the whole run
    summary = json.loads((out / "summary.json").read_text())
    expected = build_summary(trace)
    assert summary["events"] == expected["events"] and len(expected["events"]) > 5
    assert set(summary) - set(expected) == {"swarm"} and not set(expected) - set(summary)


def test_five_robots_through_the_swarm_meets_the_papers_thresholds(full_run):
    out, result = full_run
    s = json.loads((out / "summary.json").read_text())
    assert s["sync_time"] is not None and s["sync_time"] <= 150
    (split,) = s["splits"]
    assert split["groups"] == [[0, 1], [2, 3, 4]] and split["within_group_error"] < 0.1
    assert s["resync_time"] is not None and s["resync_time"] < 790
    assert s["sigma_rel_error_median_per_agent"][0] <= 0.01
    assert s["event_recall"] >= 0.9 and s["event_false_max_per_agent"] <= 1
    assert "progress" not in result.stdout and "sync time" in result.stdout
    assert s["mode"] == s["swarm"]["clock"] == "lockstep"
    assert s["swarm"]["start_method"] == ["fork"]  # forked from the launcher (sitl.spawn)
    assert s["swarm"]["periods"] == 40001  # t = 0 … 800 every 0.02


def test_one_recording_id_and_a_tlog_per_vehicle_link_that_pymavlink_reads(full_run):
    out, _ = full_run
    assert not (out / "parts").exists()
    rec = read(out / "five-robots.rrd")
    stores = RrdReader(str(out / "five-robots.rrd")).recordings()
    assert [s.recording_id for s in stores] == [rec.recording_id]  # one recording, one id
    assert rec.properties["mode"] == "lockstep" and rec.properties["backend"] == "swarm"
    assert rec.samples.x.shape[1] == 5
    for i in range(5):
        log = mavutil.mavlink_connection(str(out / f"vehicle-{i}.tlog"))
        kinds, stamps, sources = {}, [], set()
        while (m := log.recv_match()) is not None:
            kinds[m.get_type()] = kinds.get(m.get_type(), 0) + 1
            stamps.append(m._timestamp)
            sources.add((m.get_srcSystem(), m.get_srcComponent()))
        log.close()
        assert kinds["HEARTBEAT"] >= 2 and kinds["LOCAL_POSITION_NED"] >= 1000
        assert kinds["SET_POSITION_TARGET_LOCAL_NED"] >= 40000 and kinds["COMMAND_ACK"] >= 2
        assert kinds.get("BAD_DATA", 0) == 0 and np.all(np.diff(stamps) >= 0)
        assert sources == {(i + 1, 1), (i + 1, 191)}  # the vehicle and its agent
    dump = subprocess.run([sys.executable, str(Path(sys.executable).parent / "mavlogdump.py"),
                           "--types", "HEARTBEAT", str(out / "vehicle-0.tlog")],
                          capture_output=True, text=True, timeout=120, check=False)
    assert dump.returncode == 0 and dump.stdout.count("HEARTBEAT") >= 2


def test_faults_in_the_medium_do_not_stop_the_run_and_are_counted(tmp_path):
    result = _swarm("static-five", "--duration", "20", "--exchange-period", "0.05",
                    "--loss", "0.1", "--jitter", "0.02",
                    "--duplicate", "0.05", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr[-3000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    links = s["swarm"]["links"]
    assert s["swarm"]["faults"]["loss"] == 0.1 and len(links) == 5
    sent = sum(link["downlink_sent"] for link in links)
    lost = sum(link["uplink_lost"] + link["downlink_lost"] for link in links)
    assert sent == 5 * 401 and 0.05 * 2 * sent < lost < 0.15 * 2 * sent
    assert sum(link["uplink_delayed"] for link in links) > 0
    duplicated = sum(link["downlink_duplicated"] for link in links)
    assert 0.02 * sent < duplicated < 0.08 * sent
    assert np.all(np.isfinite(read(tmp_path / "static-five.rrd").samples.sigma))
    assert "datagrams lost to emulated faults" in result.stdout
    # the per-link counts are in the recording too, as the run went
    reader = RrdReader(str(tmp_path / "static-five.rrd"))
    columns = _columns(reader.stream(store=reader.recordings()[0]).to_chunks())
    for i, link in enumerate(links):
        times, lost = _series(columns, f"/channel/{i}/uplink_lost", tmp_path)
        assert times[-1] == 20 * 10**9 and np.all(np.diff(lost) >= 0)
        assert 0 < lost[-1] <= link["uplink_lost"]
    # the parts' compact entities are written out as the layout's, and not kept
    assert not [e for e in columns if e.startswith(("/channel/raw", "/raw/"))]
    for i in range(5):
        assert {f"/vehicles/{i}/{name}" for name in ("sigma", "rho", "oscillator/x1",
                                                     "position/y", "position/z")} <= set(columns)
    assert "/world/vehicles" in columns


def test_plan_refuses_duplicate_sysids_and_taken_ports():
    with pytest.raises(sw.SwarmError, match="share system id 3"):
        sw.check(sw.plan(4, base_port=31000, sysids=[1, 3, 3, 4]))
    with pytest.raises(sw.SwarmError, match="reserved for the channel emulator"):
        sw.check(sw.plan(2, base_port=31000, sysids=[1, 250]))
    with pytest.raises(sw.SwarmError, match="both want UDP port 31020"):
        sw.check(sw.plan(5, base_port=31000, medium_port=31020))
    with pytest.raises(sw.SwarmError, match="outside 1024-65535"):
        sw.check(sw.plan(5, base_port=65500))
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        port = taken.getsockname()[1]
        with pytest.raises(sw.SwarmError, match=f"port {port} .* already in use"):
            sw.check(sw.plan(3, base_port=port - 10))
    finally:
        taken.close()
    the_plan = sw.plan(5)
    assert [s.port for s in the_plan.vehicles] == [14560, 14570, 14580, 14590, 14600]
    assert the_plan.medium_port == 14610
    row = the_plan.table()[2]
    assert row["sysid"] == 3 and row["mavproxy"] == "mavproxy.py --master=udpout:127.0.0.1:14580"


def test_a_hybrid_plan_binds_no_external_port_and_refuses_bad_links_and_lockstep(tmp_path):
    from chaoslink.scenario import ScenarioError, VehicleLink

    links = (VehicleLink(), VehicleLink("udpout:10.0.0.7:14550", "udpout:10.0.0.7:14551"))
    the_plan = sw.plan(2, base_port=31000, links=links)
    assert the_plan.sitl == [0] and the_plan.external == [1]
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 31010))  # vehicle 1's SITL port: not used, it is external
    try:
        sw.check(the_plan)
    finally:
        taken.close()
    assert the_plan.agent_link(the_plan.vehicles[1]) == "udpout:10.0.0.7:14550"
    assert the_plan.medium_link(the_plan.vehicles[1]) == "udpout:10.0.0.7:14551"
    assert the_plan.agent_link(the_plan.vehicles[0]) == "udpout:127.0.0.1:31000"
    bad = (VehicleLink(), VehicleLink("udpout:10.0.0.7", "udpout:10.0.0.7"))
    with pytest.raises(sw.SwarmError, match=r"vehicle 1 \(agent\): bad connection string"):
        sw.check(sw.plan(2, base_port=31000, links=bad))
    scenario = _hybrid_scenario(tmp_path / "hybrid.toml", 32000, 10.0)
    with pytest.raises(sw.SwarmError, match="fix: --realtime"):
        sw.run(str(scenario), {}, tmp_path / "run", sw.Options(base_port=31000))
    text = scenario.read_text().replace('"sitl", "sitl", "sitl",', '"sitl", "sitl",')
    with pytest.raises(ScenarioError, match="4 vehicle links for 5 agents"):
        load(str(_write(tmp_path / "short.toml", text)))
    with pytest.raises(ScenarioError, match="bad vehicle link 'radio'"):
        load(str(_write(tmp_path / "radio.toml", text.replace('"sitl", "sitl",',
                                                              '"sitl", "sitl", "radio",'))))


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_the_cli_refuses_a_taken_port_before_starting_anything(tmp_path):
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        port = taken.getsockname()[1]
        out = subprocess.run([*CLI, "swarm", "static-five", "--no-progress", "--base-port",
                              str(port - 20), "--out", str(tmp_path / "run")],
                             capture_output=True, text=True, timeout=60, check=False)
    finally:
        taken.close()
    assert out.returncode == 1 and "vehicle 2" in out.stderr and "already in use" in out.stderr
    assert not (tmp_path / "run").exists()


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start(tmp_path, *extra, processes=7):
    process = subprocess.Popen([*CLI, "swarm", "static-five", "--duration", "100000",
                                "--base-port", str(next(PORTS)), "--out", str(tmp_path),
                                "--no-progress", *extra],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        kids = children(process.pid)
        tlog = tmp_path / "vehicle-4.tlog"
        if len(kids) == processes and tlog.exists() and tlog.stat().st_size > 50_000:
            time.sleep(1.0)  # flying: a few hundred periods logged already
            return process, children(process.pid)
        time.sleep(0.2)
    process.kill()
    raise AssertionError("the swarm did not start")


def _name_of(pid: int) -> str:
    return " ".join(argv_of(Path(f"/proc/{pid}/cmdline").read_bytes())) + " "


def _kept(out: Path, stderr: str) -> dict[int, np.ndarray]:
    """A run that was stopped: every tlog reads to its end with stock pymavlink, and the
    parts are merged into one readable recording. Returns the times (s of the swarm's
    clock) of the σ samples kept per agent."""
    assert f"what was recorded until then: {out / 'static-five.rrd'}" in stderr
    for i in range(5):
        log = mavutil.mavlink_connection(str(out / f"vehicle-{i}.tlog"))
        frames = 0
        while log.recv_match() is not None:
            frames += 1
        log.close()
        assert frames > 100
    columns = _columns(RrdReader(str(out / "static-five.rrd")).stream().to_chunks())
    return {i: _series(columns, f"/vehicles/{i}/sigma", out)[0] * 1e-9 for i in range(5)}


def _wall_seconds_lost(tlog: Path, kept_until: float) -> float:
    """Wall-clock seconds between the moment an agent's clock passed ``kept_until`` and
    its last record in its vehicle link's tlog: the agent writes the tlog out on every
    wake-up, so that record is the moment it was killed (within one period)."""
    log = mavutil.mavlink_connection(str(tlog))
    passed = last = None
    while (message := log.recv_match()) is not None:
        last = message._timestamp
        if passed is None and getattr(message, "time_boot_ms", -1) >= kept_until * 1000:
            passed = message._timestamp
    log.close()
    assert passed is not None and last is not None
    return last - passed


@pytest.mark.parametrize("per_process, processes, name, start", [
    (1, 7, "agent 2", "fork"), (2, 5, "agents 2-3", "exec")])
def test_a_dead_child_stops_the_swarm_and_is_named(tmp_path, per_process, processes, name,
                                                   start):
    """SIGKILL to an agent: the others are stopped, the launcher names it, and what was
    recorded is kept: the killed agent loses the rows its part had not yet sent (younger
    than its max_age, half a second) and what Rerun's writer thread had not yet written.
    Timed in wall-clock seconds: how many rows that is depends on the machine's speed.
    Children forked from the launcher (the default) or started as fresh interpreters."""
    process, kids = _start(tmp_path, "--agents-per-process", str(per_process),
                           "--start-method", start, processes=processes)
    victim = next(k for k in kids if "--id 2 " in _name_of(k))
    os.kill(victim, signal.SIGKILL)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 1
    assert f"{name} (pid {victim}) exited with code -9" in stderr
    assert not any(_alive(k) for k in kids)
    kept = _kept(tmp_path, stderr)
    assert len(kept[2]) > 50 and kept[2][-1] <= kept[0][-1]  # a record every 0.1
    # 0.02-0.42 s measured (idle and with two CPU hogs); room for a loaded CI host
    assert _wall_seconds_lost(tmp_path / "vehicle-2.tlog", kept[2][-1]) < 1.0


def test_agents_sharing_a_process_fly_the_same_run(tmp_path):
    """Two agents per process (three agent processes for five vehicles): each is still its
    own MAVLink identity with its own tlog, and the run is the in-process one. (Started as
    fresh interpreters, ``--start-method exec``: the full run forks, and gives it too.)
    Launched beside another checkout whose packages do not import: the children run the
    launcher's code all the same (a ``python -m`` child would take the working
    directory's)."""
    beside = tmp_path / "beside"
    for package in ("chaoslink", "sitl"):
        (beside / package).mkdir(parents=True)
        (beside / package / "__init__.py").write_text(
            f"raise ImportError('{package} of a checkout beside the run')\n")
    overrides = {"duration": 20.0, "coupling": "sampled", "exchange_period": 0.05}
    result = _swarm("static-five", "--duration", "20", "--exchange-period", "0.05",
                    "--agents-per-process", "2", "--start-method", "exec",
                    "--out", str(tmp_path), cwd=beside)
    assert result.returncode == 0, result.stderr[-3000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["swarm"]["agent_processes"] == 3 and s["swarm"]["start_method"] == ["exec"]
    assert s["swarm"]["tlogs"] == [f"vehicle-{i}.tlog" for i in range(5)]
    samples = read(tmp_path / "static-five.rrd").samples
    trace = simulate(load_scenario("static-five", overrides))
    assert samples.x.shape == trace.x.shape == (201, 5, 3)
    assert np.max(np.abs(samples.x - trace.x)) <= 1e-9
    assert np.max(np.abs(samples.sigma - trace.sigma)) <= 1e-9
    for i in (0, 3):
        log = mavutil.mavlink_connection(str(tmp_path / f"vehicle-{i}.tlog"))
        sources = set()
        while (m := log.recv_match()) is not None:
            sources.add((m.get_srcSystem(), m.get_srcComponent()))
        log.close()
        assert sources == {(i + 1, 1), (i + 1, 191)}  # its vehicle and its own agent only


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_agents_run_under_the_batch_policy_and_nothing_else_does(tmp_path, mode):
    """A woken agent does not preempt the plant or the emulator halfway through sending a
    period's datagrams (SCHED_BATCH: README, *Clocks*), in either clock: in real time
    the agents' clocks start on r_0's arrival, and an emulator preempted after each r_0
    gave them clocks milliseconds apart."""
    extra = ["--realtime", "--time-scale", "1"] if mode == "realtime" else []
    process = subprocess.Popen([*CLI, "swarm", "static-five", "--duration", "100000",
                                "--base-port", str(next(PORTS)), "--out", str(tmp_path),
                                "--no-progress", *extra],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        tlogs = [tmp_path / f"vehicle-{i}.tlog" for i in range(5)]
        while not all(t.exists() and t.stat().st_size > 2000 for t in tlogs):
            assert time.monotonic() < deadline and process.poll() is None, "did not start"
            time.sleep(0.2)  # every agent in its loop: its tlog grows
        policies = {part_name(k): os.sched_getscheduler(k) for k in children(process.pid)}
    finally:
        process.send_signal(signal.SIGTERM)
        process.communicate(timeout=60)
    assert policies == {"plant": os.SCHED_OTHER, "medium": os.SCHED_OTHER,
                        **{f"agent {i}": os.SCHED_BATCH for i in range(5)}}, policies


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_and_ctrl_c_stop_every_child(tmp_path, signum):
    process, kids = _start(tmp_path)
    process.send_signal(signum)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 128 + signum
    assert f"stopped by {signal.Signals(signum).name}" in stderr
    assert not any(_alive(k) for k in kids)
    rows = [len(times) for times in _kept(tmp_path, stderr).values()]
    assert min(rows) > 50 and max(rows) - min(rows) <= 2


def test_realtime_swarm_follows_the_wall_clock_and_reports_its_deadlines(tmp_path):
    """static-five at 2 simulation units per second: 20 units in about 10 s of flight
    (40 Hz: a 2-core machine with other guests missed 2.45 % of the deadlines at 80 Hz;
    what this machine can do at most is the benchmark's and tools/load.py's to say)."""
    result = _swarm("static-five", "--realtime", "--time-scale", "2", "--duration", "20",
                    "--exchange-period", "0.05", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr[-3000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    rt = s["swarm"]["realtime"]
    assert s["mode"] == "realtime" and s["swarm"]["time_scale"] == 2.0
    assert s["swarm"]["telemetry_rate"] == s["swarm"]["position_rate"] == \
        s["swarm"]["setpoint_rate"] == 20.0
    assert rt["periods"] == 5 * 400 and rt["replies"] >= 0.95 * rt["periods"]
    assert 0 < rt["latency_ms_p50"] < 12.5  # well inside the 25 ms a period lasts here
    assert rt["missed_deadlines"] <= 0.02 * rt["periods"]
    samples = read(tmp_path / "static-five.rrd").samples
    assert samples.sigma.shape == (201, 5) and np.all(np.isfinite(samples.sigma))
    # the same estimator as lockstep: σ heads for 32 = 1/Σ_j A_ij in both
    assert np.all(np.abs(samples.sigma[-1] - 32.0) < 0.5 * 32.0)


def test_a_stalled_emulator_is_one_spell_of_missed_deadlines_of_every_agent(tmp_path):
    """The emulator stopped (SIGSTOP) for 0.6 s mid-flight, 24 periods at 40 Hz: every
    agent misses those periods, and the summary says when, as one spell naming all five,
    and which process stalled; the run goes on to its end. Then the plant stopped for
    0.3 s: its own loop counts that (no period waits on it: the agents fly on the latest
    telemetry)."""
    process = subprocess.Popen([*CLI, "swarm", "static-five", "--realtime", "--time-scale",
                                "2", "--duration", "30", "--exchange-period", "0.05",
                                "--base-port", str(next(PORTS)), "--out", str(tmp_path),
                                "--no-progress"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        tlog = tmp_path / "vehicle-4.tlog"
        while not (tlog.exists() and tlog.stat().st_size > 20_000):
            assert time.monotonic() < deadline and process.poll() is None, "did not start"
            time.sleep(0.2)
        time.sleep(1.0)  # flying
        medium = next(k for k in children(process.pid) if part_name(k) == "medium")
        os.kill(medium, signal.SIGSTOP)
        time.sleep(0.6)
        os.kill(medium, signal.SIGCONT)
        time.sleep(2.0)
        plant = next(k for k in children(process.pid) if part_name(k) == "plant")
        os.kill(plant, signal.SIGSTOP)
        time.sleep(0.3)
        os.kill(plant, signal.SIGCONT)
        stdout, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, stderr[-3000:]
    rt = json.loads((tmp_path / "summary.json").read_text())["swarm"]["realtime"]
    stall = max(rt["missed_spells"], key=lambda s: s["missed"])
    assert stall["agents"] == [0, 1, 2, 3, 4]
    assert 5 * 10 <= stall["missed"] <= rt["missed_deadlines"]
    assert 0 < stall["t"] < stall["until"] < 30 and stall["until"] - stall["t"] < 5
    assert rt["missed_spell_count"] >= 1
    assert sum(s["missed"] for s in rt["missed_spells"]) <= rt["missed_deadlines"]
    # and the emulator's loop saw its own stall: woken 0.6 s late, or busy 0.6 s
    medium = rt["stalls"]["medium"]
    assert max(medium["worst_late_s"], medium["worst_long_s"]) >= 0.5, rt["stalls"]
    assert set(rt["stalls"]) == {"plant", "medium", *(f"agent {i}" for i in range(5))}
    plant = rt["stalls"]["plant"]
    assert max(plant["worst_late_s"], plant["worst_long_s"]) >= 0.25, rt["stalls"]
    # and the launcher says so
    assert f"deadlines  {rt['missed_deadlines']} missed of {rt['periods']} periods" in stdout
    assert "(agents 0, 1, 2, 3, 4)" in stdout and "stalls     " in stdout
    assert "medium woke late" in stdout or "medium busy" in stdout


def test_what_every_part_drops_is_counted_in_the_summary_by_part_and_reason(tmp_path):
    """Garbage sent mid-flight to every UDP socket of the plant and of the agent processes
    (two agents a process: two groups and agent 4 alone) is dropped and counted where it
    came, and the summary says so: the plant's per vehicle, each agent's per link, each
    group's shared chaos link; every datagram sent exactly once. The run goes on."""
    process = subprocess.Popen([*CLI, "swarm", "static-five", "--realtime", "--time-scale",
                                "2", "--duration", "12", "--exchange-period", "0.05",
                                "--agents-per-process", "2", "--base-port", str(next(PORTS)),
                                "--out", str(tmp_path), "--no-progress"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    garbage, count, sent = b"not a mavlink frame", 40, {}
    try:
        deadline = time.monotonic() + 120
        while not (tmp_path / "vehicle-4.tlog").exists() or \
                (tmp_path / "vehicle-4.tlog").stat().st_size < 5_000:
            assert time.monotonic() < deadline and process.poll() is None, "did not start"
            time.sleep(0.2)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for pid in children(process.pid):
                name = part_name(pid)
                if name is None or name == "medium":
                    continue
                sent[name] = udp_ports(pid)
                for port in sent[name]:
                    for _ in range(count):
                        sock.sendto(garbage, ("127.0.0.1", port))
        stdout, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, stderr[-3000:]
    # the plant: a socket per vehicle; agents 0-1 and 2-3: one a vehicle and the shared
    # chaos link; agent 4: its two links
    assert {k: len(v) for k, v in sent.items()} == {"plant": 5, "agent 0-1": 3,
                                                   "agent 2-3": 3, "agent 4": 2}, sent
    s = json.loads((tmp_path / "summary.json").read_text())
    drops = s["swarm"]["part_drops"]
    assert {i: d.get("garbage") for i, d in drops["plant"].items()} == \
        {str(i): count for i in range(5)}
    agents = drops["agents"]
    assert [a["vehicle"].get("garbage") for a in agents] == [count] * 5
    assert [a["medium"].get("garbage", 0) for a in agents] == [0, 0, 0, 0, count]
    assert drops["agent_processes"] == [{"agents": [0, 1], "drops": {"garbage": count}},
                                        {"agents": [2, 3], "drops": {"garbage": count}}]
    assert not s["swarm"]["drops"]  # the emulator was sent none
    assert s["swarm"]["realtime"]["periods"] == 5 * 240
    assert f"plant vehicle 3: garbage {count}" in stdout  # and the launcher says so
    assert f"agent 4 medium link: garbage {count}" in stdout
    assert f"agents 2-3 shared medium link: garbage {count}" in stdout


def test_children_do_not_outlive_a_killed_launcher(tmp_path):
    """SIGKILL leaves the launcher no chance to clean up: PR_SET_PDEATHSIG does it."""
    process, kids = _start(tmp_path)
    process.kill()
    process.communicate(timeout=30)
    deadline = time.monotonic() + 20
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(k) for k in kids)


def _hybrid_scenario(path: Path, external_base: int, duration: float) -> Path:
    """five-robots with the wall brought near the start (the formation splits at t ~ 90
    instead of ~ 220), vehicles 3 and 4 reached by connection string."""
    text = (Path(sw.__file__).parents[1] / "chaoslink" / "scenarios" / "five-robots.toml"
            ).read_text(encoding="utf-8")
    wall = ("vertices = [[174.293, 175.707], [175.707, 174.293], [455.707, 454.293], "
            "[454.293, 455.707]]")
    assert wall in text
    text = text.replace(wall, "vertices = [[79.293, 80.707], [80.707, 79.293], "
                              "[160.707, 159.293], [159.293, 160.707]]")
    text = text.replace('name = "five-robots"', 'name = "hybrid-five"')
    text = text.replace("duration = 800.0", f"duration = {duration}")
    links = ", ".join(['"sitl"'] * 3 + [f'"udpout:127.0.0.1:{external_base + 10 * i}"'
                                        for i in (3, 4)])
    path.write_text(text + f"\n[swarm]\nvehicles = [{links}]\n", encoding="utf-8")
    return path


def test_a_hybrid_swarm_flies_sitl_and_external_vehicles_on_one_channel(tmp_path):
    """Vehicles 0-2 are the swarm's own SITL plant; 3 and 4 are "external": a plant
    process started separately on other ports (booted five minutes earlier, so its
    clock is not the swarm's), reached only by connection string, in real time. The run
    synchronizes and reports the split like the in-process run, in one recording.
    (Time scale 2, 40 Hz, for eight processes on two cores: at 80 Hz a loaded machine
    here lost so many periods that the swarm did not synchronize.)"""
    base, external = next(PORTS), next(PORTS)
    scenario = _hybrid_scenario(tmp_path / "hybrid-five.toml", external, 130.0)
    overrides = {"coupling": "sampled", "exchange_period": 0.05}
    with open(tmp_path / "external.log", "wb") as log:
        plant = subprocess.Popen([*CLI, "plant", "--scenario", str(scenario), "--overrides",
                                  json.dumps(overrides), "--realtime", "--time-scale", "2",
                                  "--base-port", str(external), "--vehicles", "3,4",
                                  "--uptime", "300"], stdout=subprocess.DEVNULL, stderr=log)
    try:
        out = tmp_path / "run"
        result = subprocess.run([*CLI, "swarm", str(scenario), "--realtime", "--time-scale", "2",
                                 "--exchange-period", "0.05", "--out", str(out), "--no-progress",
                                 "--base-port", str(base)], capture_output=True, text=True,
                                timeout=600, check=False)
    finally:
        plant.terminate()
        plant.wait(10)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "external" in result.stderr + result.stdout  # the table says which are not ours
    s = json.loads((out / "summary.json").read_text())
    vehicles = s["swarm"]["vehicles"]
    assert [v.get("agent_link") for v in vehicles] == \
        [None] * 3 + [f"udpout:127.0.0.1:{external + 10 * i}" for i in (3, 4)]
    assert s["sync_time"] is not None and s["sync_time"] < 80.0
    assert s["sigma_rel_error_median"] < 0.05
    samples = read(out / "hybrid-five.rrd").samples
    assert samples.p.shape[1] == 5 and np.all(np.isfinite(samples.p))
    moved = np.hypot(*(samples.p[-1] - samples.p[0]).T)
    assert np.all(moved > 50.0)  # all five followed the leader, external ones too
    # the split, against this run's own true links (a real-time run flies its own path:
    # which agent loses which link, and when, is not the in-process run's to the second)
    lost = [e for e in s["events"] if e["kind"] == "lost" and 80.0 <= e["t"] <= 115.0]
    assert len({e["agent"] for e in lost}) >= 4, s["events"]
    assert s["event_recall"] >= 0.8 and s["event_precision"] >= 0.8


def test_missed_deadlines_are_grouped_into_spells_of_which_the_summary_keeps_the_largest(
        monkeypatch):
    """One stall of the emulator misses the same periods of every agent: one spell naming
    them all; periods SPELL_GAP or more apart are spells of their own; past MAX_SPELLS,
    the largest are kept, in time order, and the count says how many there were."""
    agents = [{"missed_ticks": [100, 101, 102, 400]}, {"missed_ticks": [101, 102]},
              {"missed_ticks": [100 + sw.SPELL_GAP + 2]}, {}]
    spells, count = sw.missed_spells(agents, 0.02)
    assert count == 3
    assert spells == [{"t": 2.0, "until": 2.04, "missed": 5, "agents": [0, 1]},
                      {"t": 3.04, "until": 3.04, "missed": 1, "agents": [2]},
                      {"t": 8.0, "until": 8.0, "missed": 1, "agents": [0]}]
    monkeypatch.setattr(sw, "MAX_SPELLS", 2)
    kept, count = sw.missed_spells(agents, 0.02)
    assert count == 3 and [s["missed"] for s in kept] == [5, 1] and kept[0]["t"] == 2.0
    assert sw.missed_spells([{}, {}], 0.02) == ([], 0)


def test_a_relay_too_large_for_one_chaos_message_is_refused_before_anything_starts(tmp_path):
    """Identification relays every σ_j and bearing with r in one CL_RX (58 floats): 28
    agents fit, 29 do not. The launcher says so before it starts a process or makes the
    run directory, and the emulator itself refuses such a scenario."""
    from chaoslink.errors import ScenarioError
    from chaoslink.protocol import RELAY_AGENTS, RX, Endpoint, rx_values
    from sitl.medium import Medium

    assert RELAY_AGENTS == 28
    values = rx_values(0.5, np.ones(28), np.ones(28))
    assert len(Endpoint(250).encode_chaos(RX, 0, 0, values)) > 0  # (57 floats: they fit)
    lines = [f"[{50 + 2 * (i % 6)}, {50 + 2 * (i // 6)}]" for i in range(29)]
    path = tmp_path / "ring-29.toml"
    path.write_text(f"""version = 1
name = "ring-29"
duration = 1.0
dt = 0.01
workspace = [0, 0, 100, 100]
[identification]
[agents]
positions = [{", ".join(lines)}]
""")
    out = tmp_path / "run"
    with pytest.raises(ScenarioError, match="room for 28 agents"):
        sw.run(str(path), {}, out, sw.Options())
    assert not out.exists()
    with pytest.raises(ScenarioError, match="room for 28 agents"):
        Medium(load_scenario(str(path), {"coupling": "sampled", "exchange_period": 0.05}))
    path.write_text(path.read_text().replace("[identification]\n", ""))
    Medium(load_scenario(str(path), {"coupling": "sampled", "exchange_period": 0.05}))
    # (without identification nothing is relayed: 29 agents are fine)
