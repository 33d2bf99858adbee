"""The benchmarks' own measurements: what tools/bench_swarm.py and
tools/profile_services.py count is what ran (real processes, real /proc)."""

import importlib.util
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl.medium import POSITION_RATE

TOOLS = Path(__file__).resolve().parents[1] / "tools"
BASE_PORT = 22800  # the tests' port scheme: this range is the tools test's


def _tool(name: str):
    spec = importlib.util.spec_from_file_location(f"{name}_tool", TOOLS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("per_process", [1, 2])
def test_the_limit_reports_the_rate_and_every_part_s_cpu_per_period(per_process):
    """The bare message pattern in real processes over UDP (two vehicles: an agent
    process each, or one for both): a rate, and CPU per period for plant, emulator and
    agents that add up to no more than two cores."""
    result = _tool("bench_swarm").limit_rate(2, 300, BASE_PORT, per_process=per_process)
    rate, cpu = result["periods_per_s"], result["cpu_per_period"]
    assert rate > 10
    assert set(cpu) == {"plant", "medium", "agents"}
    assert all(us > 0 for us in cpu.values()), cpu
    # what four processes spend per period fits in the period's wall time on 2 cores
    assert sum(cpu.values()) <= 2.2 * 1e6 / rate, (cpu, rate)


def test_the_datagram_costs_send_every_frame_both_ways_and_report_both():
    """tools/load.py --limit's line on bundling: every frame of 25 comes back over
    loopback, one a datagram and bundled, and each way has its CPU figure."""
    alone, bundled = _tool("load").datagram_costs(frames=25, repeat=50)
    assert alone > 0 and bundled > 0


def test_parts_cpu_names_the_parts_by_their_command_lines_and_counts_their_cpu():
    bench = _tool("bench_swarm")
    burn = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.3: pass\n" \
           "time.sleep(30)"
    children = [subprocess.Popen([sys.executable, "-c", burn, "-m", module, *ids])
                for module, ids in [("sitl.plant", []), ("chaoslink.agent", ["--id", "3"]),
                                    ("chaoslink.agent", ["--id", "4", "--id", "7"])]]
    try:
        deadline = time.monotonic() + 20
        while True:
            cpu = bench.parts_cpu(os.getpid())
            if set(cpu) >= {"plant", "agent 3", "agent 4-7"} and \
                    min(cpu[k] for k in ("plant", "agent 3", "agent 4-7")) >= 0.25:
                break
            if time.monotonic() > deadline:
                pytest.fail(f"parts_cpu saw {cpu}")
            time.sleep(0.1)
        assert all(seconds < 5 for seconds in cpu.values()), cpu
    finally:
        for child in children:
            child.kill()
            child.wait()


def test_the_evicted_profile_costs_more_than_the_warm_one(tmp_path):
    """Caches written over between two services' calls: each service's work per period
    costs more than with its caches warm (what bench_swarm's processes pay between)."""
    profile = _tool("profile_services").profile
    profile(3, 20, tmp_path)  # the kernel's first call (loading it) is no period's cost
    # the swarm's whole period, the least of two interleaved runs each: noise only adds
    # CPU, and one service alone was seen 1.18x on a busy machine (the others 1.7-2.2x)
    runs = {"warm": [], "evicted": []}
    for _ in range(2):
        for kind, evict in (("warm", 0.0), ("evicted", 64.0)):
            cost = profile(3, 60, tmp_path, evict=evict)
            runs[kind].append(cost["plant"] + cost["medium"] + 3 * cost["agent"])
    assert min(runs["evicted"]) > 1.2 * min(runs["warm"]), runs


def test_load_tool_s_limit_table_runs_on_the_benchmark_s_limit():
    """tools/load.py --limit: the bench's limit for N vehicles, one process each and with
    the agents grouped, beside the swarm grouped the same way and what real time needs
    (the tool reads bench_swarm's figures; a change of their shape must not break it)."""
    out = subprocess.run([sys.executable, str(TOOLS / "load.py"), "--limit", "2", "--periods",
                          "3000", "--repeats", "1"],
                         capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    row = next(line for line in out.stdout.splitlines() if line.startswith("| 2 |"))
    single, grouped, swarm = (float(cell) for cell in row.split("|")[2:5])
    assert min(single, grouped) > 100 and swarm > 100, row
    assert row.split("|")[5].strip() == f"{swarm / grouped:.0%}", row
    assert "within the swarm's reach" in row, row
    assert "Pack + decode:" in out.stdout


def test_load_tool_runs_a_size_in_real_time_and_names_each_process_s_stalls():
    """tools/load.py on the smallest ring (2 vehicles, one agent process each, 4 s at
    100 Hz): its row, and a line of stalls naming the emulator and both agent processes
    (read from the run's summary: a change of its shape must not break the tool)."""
    out = subprocess.run([sys.executable, str(TOOLS / "load.py"), "--sizes", "2",
                          "--duration", "4", "--per-process", "1"],
                         capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    row = next(line for line in out.stdout.splitlines() if line.startswith("| 2 | 1 |"))
    missed, periods = (int(x) for x in row.split("|")[6].strip().split("/"))
    assert periods >= 2 * 300 and 0 <= missed <= periods, row
    note = next(line for line in out.stdout.splitlines() if line.startswith("- N = 2: "))
    assert all(f"{name} late " in note for name in ("medium", "agent 0", "agent 1")), note


def test_replay_finds_the_same_answers_and_reports_a_changed_one(tmp_path):
    """tools/replay.py: a recorded run replayed on the same code answers byte for byte as
    recorded (lockstep is deterministic); one recorded datagram changed by one bit is
    reported, at its call, with exit status 1."""
    import pickle

    tool = _tool("replay")
    tape = tmp_path / "ring.tape"
    counts = tool.record(tape, 2, 60, None)
    assert all(count > 60 for count in counts.values()), counts
    differ, times = tool.replay(tape, 1, list(tool.SERVICES))
    assert differ == {key: (0, None) for key in tool.SERVICES}
    assert all(len(v) == 1 and v[0] > 0 for v in times.values()), times
    assert tool.main(["replay", str(tape), "--repeats", "1"]) == 0
    recorded = pickle.loads(tape.read_bytes())
    calls = recorded["calls"]["agent0"]
    k = next(k for k, call in enumerate(calls) if call[2])  # the first call answered
    link, data, peer = calls[k][2][0]
    calls[k][2][0] = (link, data[:-1] + bytes([data[-1] ^ 1]), peer)
    tape.write_bytes(pickle.dumps(recorded))
    differ, _ = tool.replay(tape, 1, ["agent0"])
    assert differ["agent0"] == (1, k)
    assert tool.main(["replay", str(tape), "--repeats", "1", "--service", "agent0"]) == 1


def test_the_parts_benchmark_prints_the_compact_parts_beside_a_send_per_signal():
    """tools/bench_parts.py: every part, the swarm's and its baseline's CPU per row (both
    measured: the baseline writes the same rows as the layout's entities); then the
    longest idle() wake-up, a group's batches and the emulator's sent one a wake-up (a
    call per agent; the gains and one per link statistic), beside all in one call."""
    from sitl.medium import STATS

    out = subprocess.run([sys.executable, str(TOOLS / "bench_parts.py"), "--sizes", "3",
                          "--rows", "40", "--batch", "10", "--repeats", "1", "--group", "4"],
                         capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    tables = out.stdout.split("\n\n")
    assert len(tables) == 3, out.stdout
    rows = {tuple(line.split()[:2]): line.split()[2:] for line in tables[0].splitlines()[2:]}
    assert set(rows) == {("agent", "1"), ("plant", "3"), ("emulator", "3")}, out.stdout
    for key in (("agent", "1"), ("plant", "3")):
        base, ours, ratio = rows[key]
        assert float(base) > 0 and float(ours) > 0, out.stdout
        assert ratio.endswith("×") and \
            abs(float(ratio[:-1]) - float(base) / float(ours)) < 0.1 * float(ratio[:-1]) + 0.1
    assert float(rows[("emulator", "3")][-1]) > 0, out.stdout
    wakeups = {" ".join(line.split()[:-3]): line.split()[-3:]
               for line in tables[1].splitlines()[2:]}
    assert wakeups.keys() == {"4 agents a process", "emulator, N = 3"}, out.stdout
    assert wakeups["4 agents a process"][2] == "4", out.stdout
    assert wakeups["emulator, N = 3"][2] == str(1 + len(STATS)), out.stdout
    assert all(float(value) > 0 for base, ours, _ in wakeups.values()
               for value in (base, ours)), out.stdout
    base, ours, ratio = tables[2].splitlines()[-1].split()
    assert float(base) > 0 and float(ours) > 0 and ratio.endswith("×"), out.stdout


def test_footprint_says_what_is_wrong_with_its_input(tmp_path, monkeypatch):
    """tools/footprint.py: no tape, a file that is not one, no checkout, no calls: each a
    clear error naming it (checked before it looks for valgrind)."""
    tool = _tool("footprint")
    not_a_tape = tmp_path / "notes.txt"
    not_a_tape.write_text("not a tape")
    tape = tmp_path / "ring.tape"
    _tool("replay").record(tape, 2, 30, None)
    for argv, said in [([str(tmp_path / "missing.tape")], "no tape at"),
                       ([str(not_a_tape)], "is not a tape"),
                       ([str(tape), "--roots", str(tmp_path)], "is not a checkout"),
                       ([str(tape), "--calls", "0"], "--calls must be at least 1")]:
        monkeypatch.setattr(sys, "argv", ["footprint", *argv])
        with pytest.raises(SystemExit, match=said):
            tool.main()


@pytest.mark.slow  # 80-95 s under valgrind: CI took 14.2 of its 15 minutes with it
@pytest.mark.skipif(not all(map(shutil.which, ("valgrind", "setarch", "cc"))),
                    reason="tools/footprint.py needs valgrind and a C compiler")
def test_footprint_counts_the_same_code_the_same_twice(tmp_path, capsys, monkeypatch):
    """tools/footprint.py: the counts of two runs of the same code on the same tape agree
    to well within the 1-3 % that the changes it is for save (its reason to exist: wall
    time does not), they are the agent's own (well above the writes' taken out), and the
    limit's agent, on the same datagrams, does less."""
    tape = tmp_path / "ring.tape"
    _tool("replay").record(tape, 2, 400, None)
    tool = _tool("footprint")
    root = str(TOOLS.parent)
    monkeypatch.setattr(sys, "argv",
                        ["footprint", str(tape), "--calls", "100", "--roots", root, root])
    assert tool.main() == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[2:]]
    assert len(rows) == 3 and rows[2][:3] == ["the", "limit's", "agent"]
    (ir_a, _, l2_a), (ir_b, _, l2_b) = [tuple(map(float, row[1:4])) for row in rows[:2]]
    ir_limit = float(rows[2][5])
    assert ir_a > 50_000 and l2_a > 500  # an agent's period: ~500 k instructions here
    assert abs(ir_a - ir_b) / ir_a < 0.005 and abs(l2_a - l2_b) / l2_a < 0.02
    assert 0 < ir_limit < ir_a


def test_startup_races_runs_every_case_and_reports_a_stall(capsys):
    """The README's start-up figures: every case of the tool finishes bit for bit on this
    code, with its streams set; a case that never lets a position reach the emulator is
    reported stalled, its positions asked for again and again."""
    tool = _tool("startup_races")
    assert tool.main(["--scenarios", "static-five"]) == 0
    out = capsys.readouterr().out
    cases = 2 * len(tool.CASES)
    assert out.count("| static-five |") == cases
    assert f"0 of {cases} cases stalled; 0 finished asking for their inputs one" in out
    never = lambda bus, src, dst, data: (src[0], dst[0]) == ("plant", "medium")
    finished, same, _, asked = tool.run_case(never, "static-five", "ardupilot")
    assert (finished, same) == (False, False) and asked > tool.ONE_BY_ONE


def test_the_phases_tool_times_every_process_s_loop_from_outside():
    """tools/phases.py: a real-time ring of real processes, each loop timed phase by phase
    by wrappers the forked children inherit: every process reports, the phases add up to
    no more than the loop's CPU, and the emulator reads each vehicle's position at the
    position rate (20 Hz: one period in five at 100 Hz) and each agent process's samples
    as one datagram (bundled)."""
    count = 4
    out = subprocess.run([sys.executable, str(TOOLS / "phases.py"), "--size", str(count),
                          "--duration", "6"],  # (the worst wake-up: after 5 s)
                         capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    header = lines[2].split()
    assert header[:3] == ["process", "all", "on_datagram"] and header[-1] == "worst"
    rows, end = {}, lines.index("")
    for line in lines[3:end]:
        cells = line.replace("(", " ").replace(")", " ").split()
        rows.setdefault(cells[0], []).append([float(c) for c in cells[1:]])
    threads = {}  # and what each process holds: an agent process's one recording part
    for line in lines[end + 2:]:  # (chaoslink.recording.GroupPart) starts no threads of
        kind, held, _, mb, _ = line.split()  # its agents' own: no more than the plant
        threads.setdefault(kind, []).append(int(held))
        assert float(mb) > 10, out.stdout
    assert sorted(threads) == ["AgentGroup", "Medium", "Plant"], out.stdout
    assert max(threads["AgentGroup"]) <= threads["Plant"][0], out.stdout
    assert sorted((k, len(v)) for k, v in rows.items()) == \
        [("AgentGroup", 2), ("Medium", 1), ("Plant", 1)], out.stdout
    for kind, got in rows.items():
        for cells in got:
            total, phases, worst = cells[0], cells[1:-1:2], cells[-1]
            assert 0 < sum(phases) <= total and worst > 0, (kind, out.stdout)
    medium_calls = rows["Medium"][0][2]  # on_datagram's calls per period
    positions = count * POSITION_RATE / 100  # of each vehicle, a period
    # two agent processes: a datagram each a period (unbundled: count)
    assert positions + 2 <= medium_calls < positions + count, out.stdout


def test_the_soak_puts_each_spell_of_missed_deadlines_beside_the_stalls_that_overlap_it(
        tmp_path):
    """Agents' missed periods as wall-clock spells (their clock start plus their
    periods); the probe's late wake-ups and the processes' own stalls read back; and
    each spell matched only with the stalls that overlap it."""
    import json

    soak = _tool("soak")
    parts = tmp_path / "parts"
    parts.mkdir()
    # two agents miss the same two periods (one stall of the emulator), one of them a
    # lone period 1 000 periods later; the third agent misses none. Agents 1 and 2 are
    # one process, whose stalls its first agent's file holds
    for i, (ticks, stalls) in enumerate([([500, 501, 1500], [[114.99, "long", 0.02]]),
                                         ([500, 501], [[300.0, "late", 0.5]]), ([], None)]):
        (parts / f"agent-{i}.json").write_text(json.dumps(
            {"clock_start": 100.0, "time_scale": 2.0, "missed_ticks": ticks,
             **({"stalls": {"agents": [i] if i == 0 else [1, 2], "kept": stalls}}
                if stalls else {})}))
    (tmp_path / "channel.json").write_text(json.dumps(
        {"stalls": {"kept": [[104.98, "late", 0.035]]}}))
    (parts / "plant.json").write_text(json.dumps({"stalls": {"kept": [[400.0, "long", 0.007]]}}))
    spells = soak.wall_spells(parts, 0.02)
    assert [(s["first"], s["last"], s["missed"], s["agents"]) for s in spells] == \
        [(105.0, 105.01, 4, [0, 1]), (115.0, 115.0, 1, [0])]
    processes = soak.process_stalls(tmp_path)
    assert processes == {"plant long": [(400.0, 0.007)], "medium late": [(104.98, 0.035)],
                         "agent 0 long": [(114.99, 0.02)], "agent 1-2 late": [(300.0, 0.5)]}
    machine = soak.probe_stalls("# /dev/cpu_dma_latency set to 0us\n"
                                "T: 0 Spike:   40500: TS:  105020000\n"
                                "T: 0 Spike:    6000: TS:  200000000\nspikes = 2\n")
    assert machine == [(104.9795, 0.0405), (199.994, 0.006)]
    # the first spell lies inside the probe's 40.5 ms and the emulator's 35 ms stalls;
    # the second beside agent 0's own; agent 1-2's came long after both
    first, second = spells
    assert soak.beside(first["first"], first["last"], machine, 0.02, 0.01) == 0.0405
    assert soak.beside(second["first"], second["last"], machine, 0.02, 0.01) == 0.0
    assert [soak.beside(second["first"], second["last"], found, 0.02, 0.01)
            for found in processes.values()] == [0.0, 0.0, 0.02, 0.0]
    assert soak.beside(first["first"], first["last"], processes["medium late"], 0.02,
                       0.01) == 0.035


@pytest.mark.skipif(shutil.which("cyclictest") is None, reason="rt-tests not installed")
def test_the_soak_s_probe_times_the_machine_s_wake_ups_on_time_monotonic_s_clock():
    """The probe's spikes carry CLOCK_MONOTONIC times, which the agents' deadlines are
    on: every wake-up (a spike threshold of 1 µs) falls inside the probe's run."""
    soak = _tool("soak")
    command = soak.probe_command(1.0, 1000, 0.001)  # 1 µs: (0 turns the list off)
    before = time.monotonic()
    out = subprocess.run(command, capture_output=True, text=True, timeout=30,
                         check=True).stdout
    after = time.monotonic()
    stalls = soak.probe_stalls(out)
    assert 500 <= len(stalls) <= 1001, out[-500:]
    assert all(before < ts < after and 0 <= late < 1.0 for ts, late in stalls)


@pytest.mark.parametrize("per_process", [1, 2])
def test_the_real_time_floor_answers_every_sample_and_counts_the_pattern_s_messages(
        per_process):
    """The real-time run's baseline, two vehicles at 50 Hz for 2 s in real processes over
    UDP: every sample but each agent's last is answered (latencies within the run's
    period), the 20 Hz telemetry, positions and setpoints flow, and each role's CPU per
    period is counted."""
    floor = _tool("bench_swarm").realtime_floor(2, 50.0, 2.0, BASE_PORT, per_process)
    assert floor["periods"] == 2 * 99
    # every sample answered but, on a loaded machine, one whose r came after its run ended
    assert 2 * 95 <= floor["replies"] <= 2 * 99, floor
    assert 0 < floor["latency_ms_p50"] <= floor["latency_ms_p99"] <= floor["latency_ms_max"]
    assert floor["missed_deadlines"] <= floor["periods"]
    # 100 periods at 50 Hz; telemetry at 20 Hz is every 2nd (round(50 / 20))
    assert floor["messages"]["telemetry"] >= 2 * 45, floor["messages"]
    assert floor["messages"]["positions"] >= 2 * 45, floor["messages"]
    assert floor["messages"]["setpoints"] >= 2 * 45, floor["messages"]
    assert all(us > 0 for us in floor["cpu_per_period"].values()), floor["cpu_per_period"]
    assert sum(floor["cpu_per_period"].values()) <= 2.2 * 1e6 / 50


def test_the_real_time_floor_refuses_a_run_too_short_to_time():
    with pytest.raises(ValueError, match="period 50"):
        _tool("bench_swarm").realtime_floor(2, 20.0, 2.0, BASE_PORT)


def _stopped(pid: int) -> bool:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "T"


def test_in_turns_a_stopped_side_stops_every_process_and_resumes_where_it_was():
    """A side of the benchmark's measurement in turns: SIGSTOP stops each of its
    processes (the limit's plant, emulator and agents), its periods stand still while it
    is stopped, and it goes on from there once continued."""
    bench = _tool("bench_swarm")
    side, processes = bench._limit_side(2, BASE_PORT)
    try:
        bench._follow(side, processes[0])
        assert bench._reached(side, 50, time.monotonic() + 60)
        side.send(bench.signal.SIGSTOP)
        deadline = time.monotonic() + 5
        while not all(map(_stopped, side.roles)):
            assert time.monotonic() < deadline, "not every process stopped"
            time.sleep(0.01)
        assert len(side.roles) == 4 and sorted(side.roles.values()) == \
            ["agents", "agents", "medium", "plant"]
        time.sleep(bench.SETTLE)
        lines, period = len(side.marks), side.marks[-1]
        time.sleep(0.5)
        assert len(side.marks) == lines  # nothing ran
        cpu = side.cpu()
        time.sleep(0.2)
        assert side.cpu() == cpu  # frozen: what a slice's CPU per period is taken from
        side.send(bench.signal.SIGCONT)
        assert side.wait_mark(lines, time.monotonic() + 10) is not None
        assert period <= side.marks[lines] <= period + 20  # from where it was
        assert bench._reached(side, side.marks[lines] + 50, time.monotonic() + 30)
    finally:
        bench._end(side, processes)


def test_the_limit_in_turns_against_itself_comes_out_near_one():
    """The measurement in turns on the same code both sides: the rounds' ratios centre
    on 1 (the method pairs neighbouring seconds of the machine, whatever it does), and
    each side's slices keep the machine's two cores busy, not one (the other side
    stopped meanwhile)."""
    bench = _tool("bench_swarm")
    rounds = bench.paired_limits(2, rounds=6, slice_s=0.5, ports=(BASE_PORT, BASE_PORT + 50))
    figures = bench.pooled(rounds)
    assert figures["rounds"] == 6
    assert 0.67 < figures["ratio"] < 1.5, figures
    for a, b in rounds:
        for side in (a, b):
            busy = sum(side["cpu_per_period"].values()) * side["periods_per_s"] / 1e6
            assert side["periods_per_s"] > 10 and 0.3 < busy <= 2.2, (side, busy)


def test_the_swarm_in_turns_with_its_limit_counts_both_sides_rounds(tmp_path):
    """``tools/bench_swarm.py`` in turns: a real lockstep swarm (two vehicles) and the
    limit, each stopped while the other runs: every round has a rate and CPU per period
    for both sides, the swarm's parts all counted, and the run stopped once measured."""
    bench = _tool("bench_swarm")
    scenario = bench.ring_scenario(2, tmp_path)
    rounds = bench.paired_rates(2, scenario, tmp_path / "run", rounds=2, slice_s=0.5,
                                swarm_port=BASE_PORT, limit_port=BASE_PORT + 50)
    assert len(rounds) == 2
    for swarm, limit in rounds:
        assert swarm["periods_per_s"] > 5 and limit["periods_per_s"] > 5
        assert all(us > 0 for us in swarm["cpu_per_period"].values()), swarm
        assert all(us > 0 for us in limit["cpu_per_period"].values()), limit
    figures = bench.pooled(rounds)  # medians: of two rounds, their mean
    assert figures["first"]["periods_per_s"] == \
        pytest.approx(sum(s["periods_per_s"] for s, _ in rounds) / 2)
    assert figures["ratio"] == pytest.approx(sum(s["periods_per_s"] / lim["periods_per_s"]
                                                 for s, lim in rounds) / 2)
    leftover = [pid for pid in bench.children(os.getpid())
                if bench.part_name(pid) is not None]
    assert not leftover, "the swarm's processes outlived its measurement"


def test_two_checkouts_in_turns_the_same_code_comes_out_near_one(tmp_path):
    """``tools/ab_swarm.py``: two launchers of the same checkout, each with its own
    lockstep swarm (two vehicles), in turns: both sides' rounds counted, their ratio
    near 1, and no launcher or part left behind."""
    ab = _tool("ab_swarm")
    root = TOOLS.parent
    rounds = ab.paired_checkouts(2, (root, root), tmp_path, rounds=4, slice_s=0.5,
                                 ports=(BASE_PORT, BASE_PORT + 50))
    assert len(rounds) == 4
    for old, new in rounds:
        assert old["periods_per_s"] > 5 and new["periods_per_s"] > 5
        assert all(us > 0 for us in old["cpu_per_period"].values()), old
    figures = ab.bench.pooled(rounds)
    assert 0.5 < figures["ratio"] < 2.0, figures
    from procs import pids

    assert not pids(str(tmp_path)), "a launcher or a part outlived its run"


def test_live_counts_count_each_services_own_loop_in_a_real_swarm(tmp_path):
    """``tools/live_counts.py``: a real two-vehicle lockstep swarm, its services counted
    in their own processes, each over the periods it ran, each in its own loop and its
    own period's code."""
    done = subprocess.run(
        [sys.executable, str(TOOLS / "live_counts.py"), "--size", "2", "--periods", "80",
         "--top", "200", "--base-port", str(BASE_PORT)],
        capture_output=True, text=True, timeout=240, cwd=tmp_path, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    sections = {}
    for line in done.stdout.splitlines():
        if not line.startswith(" ") and ":" in line and "opcodes a period" in line:
            name = line.split(":")[0]
            sections[name] = {"head": line, "functions": []}
        elif line.startswith("    ") and sections:
            sections[name]["functions"].append(line.split()[-1])
    assert set(sections) == {"agent0", "plant", "medium"}, done.stdout
    for name, own in [("agent0", "_chaos"), ("plant", "_step"), ("medium", "_exchange")]:
        head = sections[name]["head"]
        per_period, periods = float(head.split()[1]), int(head.split("over ")[1].split()[0])
        assert periods >= 80 and 300 < per_period < 200_000, head
        assert "serve" in sections[name]["functions"], sections[name]
        assert own in sections[name]["functions"], (name, sections[name])
    assert "_chaos" not in sections["plant"]["functions"]  # each its own process's
