"""The recording contract: layout, reading back, the summary reproduced, the viewer."""

import dataclasses
import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from chaoslink import RecordingError, load, simulate
from chaoslink.recording import read
from chaoslink.runs import build_summary, summary_from_recording, write_run

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, five_robots_trace):
    out = tmp_path_factory.mktemp("run")
    summary = build_summary(five_robots_trace)
    text = (ROOT / "chaoslink" / "scenarios" / "five-robots.toml").read_text()
    write_run(out, five_robots_trace, summary, scenario_text=text, overrides={})
    return out


def test_summary_has_the_contract_keys(run_dir):
    summary = json.loads((run_dir / "summary.json").read_text())
    for key in ("scenario", "seed", "duration", "dt", "coupling", "exchange_period", "mode",
                "sync_time", "events", "event_precision", "event_recall",
                "sigma_rel_error_median", "version"):
        assert key in summary, key
    assert summary["mode"] == "simulate" and summary["coupling"] == "continuous"
    assert all(set(e) >= {"t", "agent", "kind"} for e in summary["events"])


def test_inspect_reproduces_the_summary_from_the_rrd_alone(run_dir):
    written = json.loads((run_dir / "summary.json").read_text())
    assert summary_from_recording(run_dir) == written


def test_the_layout_holds_what_the_trace_held(run_dir, five_robots_trace):
    recorded = read(next(run_dir.glob("*.rrd")))
    s = recorded.samples
    np.testing.assert_array_equal(s.x, five_robots_trace.x)
    np.testing.assert_array_equal(s.sigma, five_robots_trace.sigma)
    np.testing.assert_array_equal(s.gains, five_robots_trace.gains)
    assert recorded.properties["scenario"] == "five-robots"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert len(recorded.events) == len(summary["events"])


def test_overrides_travel_with_the_recording(tmp_path):
    sc = dataclasses.replace(load("static-five"), duration=15.0, seed=9)
    trace = simulate(sc)
    text = (ROOT / "chaoslink" / "scenarios" / "static-five.toml").read_text()
    write_run(tmp_path, trace, build_summary(trace), scenario_text=text,
              overrides={"duration": 15.0, "seed": 9})
    again = summary_from_recording(tmp_path)
    assert again["seed"] == 9 and again["duration"] == 15.0
    assert again == json.loads((tmp_path / "summary.json").read_text())


def test_a_foreign_or_broken_file_is_a_recording_error(tmp_path):
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording at all")
    with pytest.raises(RecordingError):
        read(junk)
    import rerun as rr

    foreign = tmp_path / "foreign.rrd"
    rec = rr.RecordingStream("someone-else")
    rec.save(str(foreign))
    rec.log("x", rr.Scalars(1.0))
    rec.flush()
    rec.disconnect()
    with pytest.raises(RecordingError, match="not a chaoslink recording"):
        read(foreign)


def _viewer_stack() -> str | None:
    if shutil.which("xvfb-run") is None:
        return "xvfb-run is not installed (Debian: xvfb mesa-vulkan-drivers)"
    if not Path("/usr/share/vulkan/icd.d").exists():
        return "no Vulkan driver (Debian: mesa-vulkan-drivers)"
    return None


@pytest.mark.display
@pytest.mark.skipif(_viewer_stack() is not None, reason=str(_viewer_stack()))
def test_the_default_blueprint_renders_in_the_viewer(run_dir, tmp_path):
    spec = importlib.util.spec_from_file_location("screenshot", ROOT / "tools" / "screenshot.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    shot = tool.screenshot(next(run_dir.glob("*.rrd")), tmp_path / "shot.png", "1400x900")
    assert tool.colour_bins(shot) >= 5


def test_a_part_goes_on_in_a_new_file_every_rotate_batches_and_loses_no_row(tmp_path):
    """A long run's part is several files (Rerun holds an open file's chunk index in
    memory: chaoslink.recording.Part): every row is in one of them, once, in order, all
    under the run's recording id."""
    from rerun.chunk import RrdReader

    from chaoslink.recording import AgentPart, _columns, _series

    part = AgentPart(tmp_path / "agent-2.rrd", "rid-1", 2, batch=4, rotate=3)
    times = np.arange(50) * 0.1
    for t in times:
        part.add(t, np.array([t, 2 * t, 3 * t]), 1.0 + t, 0.5)
        part.idle()
    part.close()
    names = sorted(p.name for p in tmp_path.glob("*.rrd"))
    assert names == ["agent-2.1.rrd", "agent-2.2.rrd", "agent-2.3.rrd", "agent-2.4.rrd",
                     "agent-2.rrd"] and [p.name for p in part.files] == \
        ["agent-2.rrd", *names[:4]]  # 13 batches: 3, 3, 3, 3, 1 (the last, on close)
    chunks = []
    for path in part.files:
        reader = RrdReader(str(path))
        (store,) = reader.recordings()
        assert store.recording_id == "rid-1"
        chunks.extend(reader.stream(store=store).to_chunks())
    got_t, sigma = _series(_columns(chunks), "/vehicles/2/sigma", tmp_path)
    np.testing.assert_allclose(got_t / 1e9, times)
    np.testing.assert_allclose(sigma, 1.0 + times)


def test_a_process_of_agents_writes_one_part_one_send_a_batch_and_every_row_reads_back(
        tmp_path):
    """chaoslink.recording.GroupPart: three agents' rows in one file under one entity, a
    batch one send; the newest sample time waits until every agent has its row there
    (or the part closes); an agent without a row at some time reads back without it; the
    values come back bit for bit."""
    from rerun.chunk import RrdReader

    from chaoslink.recording import GroupPart, _columns, _series, _stored_columns

    group = GroupPart(tmp_path / "agent-4.rrd", "rid-p", [4, 7, 9], batch=1000, max_age=0.0)
    members = {i: group.member(i) for i in (4, 7, 9)}
    rng = np.random.default_rng(3)
    rows = {(i, k): (rng.normal(size=3), float(rng.uniform(1, 40)), float(rng.normal()))
            for i in (4, 7, 9) for k in range(6)}
    del rows[7, 2]  # agent 7 has no row at t = 0.2
    sends = []
    group.rec.send_columns = lambda *a, **kw: sends.append(a[0]) or \
        type(group.rec).send_columns(group.rec, *a, **kw)
    for k in range(6):
        for i in (4, 7, 9):
            if (i, k) in rows:
                members[i].add(k * 0.1, *rows[i, k])
                if i == 7 and k == 5:  # agents 4 and 7 have t = 0.5, 9 not yet
                    assert members[i].idle() is False and members[i].due_at() == np.inf
                    assert group.idle() and sends == ["raw/agents/4"]
                    assert [t for t, _ in group.rows] == [0.5]  # left for agent 9
    group.close()
    assert sends == ["raw/agents/4"] * 2 and [p.name for p in group.files] == ["agent-4.rrd"]
    chunks = RrdReader(str(group.path)).stream().to_chunks()
    assert set(_stored_columns(chunks)) == {"/raw/agents/4"}
    columns = _columns(chunks)
    for i in (4, 7, 9):
        ks = [k for k in range(6) if (i, k) in rows]
        t, sigma = _series(columns, f"/vehicles/{i}/sigma", tmp_path)
        assert list(t) == [round(k * 0.1 * 1e9) for k in ks]
        assert list(sigma) == [rows[i, k][1] for k in ks]
        _, rho = _series(columns, f"/vehicles/{i}/rho", tmp_path)
        assert list(rho) == [rows[i, k][2] for k in ks]
        for d in range(3):
            _, x = _series(columns, f"/vehicles/{i}/oscillator/x{d + 1}", tmp_path)
            assert list(x) == [rows[i, k][0][d] for k in ks]


def test_a_process_of_agents_that_never_idles_still_loses_no_row(tmp_path):
    """With no idle time at all a part flushes itself at four batches of rows (Part.add),
    possibly between two agents' rows of one time: each agent's rows all read back."""
    from rerun.chunk import RrdReader

    from chaoslink.recording import GroupPart, _columns, _series

    group = GroupPart(tmp_path / "agent-0.rrd", "rid-n", [0, 1, 2], batch=2)
    for k in range(20):
        for i in (0, 1, 2):
            group.member(i).add(k * 0.5, np.array([k, i, 0.0]), 1.0 + k, float(i))
    group.close()
    columns = _columns(RrdReader(str(group.path)).stream().to_chunks())
    for i in (0, 1, 2):
        t, sigma = _series(columns, f"/vehicles/{i}/sigma", tmp_path)
        assert list(t) == [round(k * 0.5e9) for k in range(20)]
        assert list(sigma) == [1.0 + k for k in range(20)]


KILLED_PART = """
import os, signal, sys, time
import numpy as np
from chaoslink.recording import AgentPart
part = AgentPart(sys.argv[1], "rid-k", 1, batch=1000, max_age=1.0)
for k in range(30):  # aged past max_age: idle() sends them, without waiting for the write
    part.add(0.1 * k, np.zeros(3), 1.0, 0.0)
part.idle()
assert part.rows, "sent before max_age"
time.sleep(1.05)
part.idle()
deadline = time.monotonic() + 10
while os.path.getsize(sys.argv[1]) < 1000 and time.monotonic() < deadline:
    time.sleep(0.01)  # Rerun's writer thread
for k in range(30, 50):  # younger than max_age (by far) when it is killed: lost
    part.add(0.1 * k, np.zeros(3), 1.0, 0.0)
    part.idle()
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_killed_process_keeps_every_row_older_than_its_part_s_max_age(tmp_path):
    """What a process killed outright loses is bounded by time (chaoslink.recording.Part):
    rows older than max_age were sent by idle() and are on disk; the younger ones, which
    idle() kept back, are gone. The file, with no footer, reads back as the swarm's
    merge reads it."""
    import subprocess
    import sys

    from rerun.chunk import RrdReader

    from chaoslink.recording import _columns, _series

    path = tmp_path / "agent-1.rrd"
    done = subprocess.run([sys.executable, "-c", KILLED_PART, str(path)], timeout=60,
                          check=False, capture_output=True, text=True)
    assert done.returncode == -9, done.stderr
    with pytest.warns(Warning, match="no footer"):
        reader = RrdReader(str(path))
    times, _ = _series(_columns(reader.stream().to_chunks()), "/vehicles/1/sigma", tmp_path)
    np.testing.assert_allclose(times / 1e9, 0.1 * np.arange(30))


def test_a_swarm_part_is_one_wide_entity_a_batch_read_back_as_the_layout(tmp_path):
    """The parts are compact (one send per batch: chaoslink.recording.Part), and what they
    hold reads back as the layout's entities, every value where it was: an agent's x, σ
    and ρ; the positions of the vehicles a plant hosts (here not all of them, not in
    order), and the map's points once merged."""
    import uuid

    from rerun.chunk import RrdReader

    from chaoslink.recording import AgentPart, PlantPart, _columns, _series

    rid = str(uuid.uuid4())
    agent = AgentPart(tmp_path / "agent-3.rrd", rid, 3, batch=10)
    plant = PlantPart(tmp_path / "plant.rrd", rid, indices=[4, 0, 2], batch=10)
    times = np.arange(25) * 0.5
    rng = np.random.default_rng(7)
    x, sigma, rho = rng.normal(size=(25, 3)), rng.normal(size=25), rng.normal(size=25)
    p = rng.normal(size=(25, 3, 2)) * 100
    for k, t in enumerate(times):
        agent.add(t, x[k], sigma[k], rho[k])
        plant.add(t, p[k], None)
        agent.idle()
        plant.idle()
    agent.close()
    plant.close()
    chunks, entities = [], {}
    for part in (agent, plant):
        reader = RrdReader(str(part.path))
        (store,) = reader.recordings()
        got = reader.stream(store=store).to_chunks()
        chunks.extend(got)
        entities[part.path.stem] = sorted(
            {c.to_record_batch().schema.metadata[b"rerun:entity_path"].decode() for c in got
             if "sim_time" in c.to_record_batch().schema.names})
    assert entities == {"agent-3": ["/raw/agent/3"], "plant": ["/raw/plant"]}
    columns = _columns(chunks)
    for name, want in [("oscillator/x1", x[:, 0]), ("oscillator/x3", x[:, 2]),
                       ("sigma", sigma), ("rho", rho)]:
        got_t, values = _series(columns, f"/vehicles/3/{name}", tmp_path)
        np.testing.assert_array_equal(got_t, np.rint(times * 1e9))
        np.testing.assert_array_equal(values, want)
    assert "/vehicles/3/oscillator/x4" not in columns
    for column, i in enumerate([4, 0, 2]):
        for axis, name in enumerate("yz"):
            _, values = _series(columns, f"/vehicles/{i}/position/{name}", tmp_path)
            np.testing.assert_array_equal(values, p[:, column, axis])
    assert "/vehicles/1/position/y" not in columns


def test_parts_of_one_process_warm_the_logging_path_once_and_leave_no_threads(tmp_path):
    """A process of many agents has one part each; each warms the logging path
    (chaoslink.recording.Part.warm) into a throwaway stream, and every such stream
    leaves two of Rerun's threads behind. The path is the process's: warmed once per kind
    of part, the other warm-ups start no thread, and the part still writes its rows."""
    import os

    from rerun.chunk import RrdReader

    from chaoslink.recording import AgentPart, _columns, _series

    def threads() -> int:
        return len(os.listdir(f"/proc/{os.getpid()}/task"))

    parts = [AgentPart(tmp_path / f"agent-{i}.rrd", "rid-w", i) for i in range(4)]
    parts[0].warm(0.0, np.zeros(3), 1.0, 0.0)  # (the first of this kind in this process)
    before = threads()
    for part in parts[1:]:
        part.warm(0.0, np.zeros(3), 1.0, 0.0)
    assert threads() == before
    parts[3].add(0.5, np.array([1.0, 2.0, 3.0]), 0.25, 0.0)
    for part in parts:
        part.close()
    times, sigma = _series(_columns(RrdReader(str(parts[3].path)).stream().to_chunks()),
                           "/vehicles/3/sigma", tmp_path)
    np.testing.assert_allclose(times / 1e9, [0.5])
    np.testing.assert_allclose(sigma, [0.25])


def test_a_group_of_agents_sends_one_recording_batch_a_wake_up(tmp_path):
    """The agents of one process start together, so their parts' batches fall due
    together; a batch costs a fixed 0.4-1 ms, and all of them in one go stalled a group's
    loop past a 100 Hz period. chaoslink.agent.AgentGroup.idle sends one a wake-up, each
    part in its turn, and every row still reaches its file."""
    from rerun.chunk import RrdReader

    from chaoslink.agent import Agent, AgentGroup
    from chaoslink.recording import AgentPart, _columns, _series
    from chaoslink.runs import load_scenario

    scenario = load_scenario("static-five", {"coupling": "sampled", "exchange_period": 0.05})
    parts = [AgentPart(tmp_path / f"agent-{i}.rrd", "rid-g", i, max_age=0.0)
             for i in range(4)]
    group = AgentGroup([Agent(scenario, i, part=parts[i], lockstep=False)
                        for i in range(4)])
    for i, part in enumerate(parts):
        part.add(0.5, np.array([1.0, 2.0, float(i)]), 0.25, 0.0)
    waiting = []
    for _ in range(5):
        group.idle()
        waiting.append([bool(part.rows) for part in parts])
    assert waiting == [[False, True, True, True], [False, False, True, True],
                       [False, False, False, True], [False, False, False, False],
                       [False, False, False, False]]
    for part in parts:
        part.close()
    for i, part in enumerate(parts):
        columns = _columns(RrdReader(str(part.path)).stream().to_chunks())
        times, x3 = _series(columns, f"/vehicles/{i}/oscillator/x3", tmp_path)
        np.testing.assert_allclose(times / 1e9, [0.5])
        np.testing.assert_allclose(x3, [float(i)])


def test_the_emulator_s_batch_goes_out_one_send_a_wake_up_and_whole(tmp_path):
    """A batch of the emulator's part is a dozen sends (gains, one per link statistic),
    each 0.3-0.5 ms whatever its rows; idle() sends one a call (chaoslink.recording.Part),
    so none of its wake-ups carries them all. Rotation counts batches, not sends, and
    every send of every batch is in a file."""
    from rerun.chunk import RrdReader

    from chaoslink.recording import (
        RAW_GAINS,
        RAW_STATS,
        ChannelPart,
        _columns,
        _wide_series,
    )

    stats = ("sent", "lost", "late")
    part = ChannelPart(tmp_path / "medium.rrd", "rid-c", stats=stats, max_age=0.0, rotate=2)
    rng = np.random.default_rng(3)
    gains, rows = rng.random((3, 4, 4)), rng.integers(0, 9, size=(3, 4, 3))
    sent = []
    for k in range(3):
        part.add(0.5 * k, np.zeros((4, 2)), gains[k], [tuple(r) for r in rows[k]])
        sent.append([part.idle() for _ in range(6)])
        assert not part.pending and not part.rows
    assert sent == [[True] * 4 + [False] * 2] * 3  # the gains and 3 statistics
    assert [p.name for p in part.files] == ["medium.rrd", "medium.1.rrd"]  # after 2 batches
    part.close()
    chunks = []
    for path in part.files:
        chunks.extend(RrdReader(str(path)).stream().to_chunks())
    columns = _columns(chunks)
    times, flat = _wide_series(columns, f"/{RAW_GAINS}")
    np.testing.assert_allclose(times / 1e9, [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(flat, gains.reshape(3, -1))
    for s, key in enumerate(stats):
        _, values = _wide_series(columns, f"/{RAW_STATS}/{key}")
        np.testing.assert_array_equal(values, rows[:, :, s])


def test_an_agent_writes_its_tlog_out_every_tlog_every_seconds(tmp_path):
    """The tlog is written out on the first wake-up TLOG_EVERY s after the last write, not
    on every one (a syscall per agent and wake-up): what a killed agent loses of it is
    bounded by that, and it is a readable tlog at every write."""
    from pymavlink import mavutil

    from chaoslink.agent import TLOG_EVERY, Agent
    from chaoslink.runs import load_scenario

    scenario = load_scenario("static-five", {"coupling": "sampled", "exchange_period": 0.05})
    path = tmp_path / "vehicle-0.tlog"
    with open(path, "ab") as tlog:
        agent = Agent(scenario, 0, tlog=tlog, lockstep=False)
        heartbeat = ("vehicle", agent.vehicle_link.encode(
            mavutil.mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3)), None)
        sizes = []
        for now in [100.0, 100.0 + TLOG_EVERY / 2, 100.0 + TLOG_EVERY * 1.01,
                    100.0 + TLOG_EVERY * 1.5]:
            agent._logged([heartbeat])
            agent.idle(now=now)
            sizes.append(path.stat().st_size)
    record = 8 + len(heartbeat[1])
    assert sizes == [record, record, 3 * record, 3 * record]
    log = mavutil.mavlink_connection(str(path))
    types = [log.recv_match().get_type() for _ in range(4)]
    log.close()
    assert types == ["HEARTBEAT"] * 4


def test_an_agent_s_tlog_is_written_out_when_its_recording_takes_its_rows(tmp_path):
    """The tlog is never behind the recording: when the agent's part takes its rows for a
    send, the tlog is written out too, even within TLOG_EVERY s of the last write. (A
    lockstep run goes through many periods in TLOG_EVERY s: an agent killed between its
    recording's batch and its next tlog write left rows in the recording newer than
    anything in its tlog.)"""
    import time

    from pymavlink import mavutil

    from chaoslink.agent import TLOG_EVERY, Agent
    from chaoslink.recording import AgentPart
    from chaoslink.runs import load_scenario

    scenario = load_scenario("static-five", {"coupling": "sampled", "exchange_period": 0.05})
    path = tmp_path / "vehicle-0.tlog"
    part = AgentPart(tmp_path / "agent-0.rrd", "rid-t", 0, max_age=0.0)
    with open(path, "ab") as tlog:
        agent = Agent(scenario, 0, tlog=tlog, part=part, lockstep=False)
        heartbeat = ("vehicle", agent.vehicle_link.encode(
            mavutil.mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3)), None)
        start = time.monotonic()  # the part's rows are aged on this clock
        agent._logged([heartbeat])
        agent.idle(now=start)  # written out: TLOG_EVERY s since the start
        sizes = [path.stat().st_size]
        agent._logged([heartbeat])
        agent.idle(now=start + TLOG_EVERY / 4)  # no rows: not written out yet
        sizes.append(path.stat().st_size)
        part.add(0.5, np.array([1.0, 2.0, 3.0]), 0.25, 0.0)
        agent._logged([heartbeat])
        sent = agent.idle(now=start + TLOG_EVERY / 2)  # the part takes its rows
        sizes.append(path.stat().st_size)
    part.close()
    record = 8 + len(heartbeat[1])
    assert sent and not part.rows
    assert sizes == [record, record, 3 * record]


def test_a_part_told_it_is_not_quiet_holds_its_rows_until_they_are_overdue(tmp_path):
    """Part.idle(quiet=False) sends nothing that is merely due (older than max_age), and
    sends what is overdue (older than OVERDUE × max_age), rows or a batch's sends left;
    quiet, it sends what is due. Every row is in the file at the end."""
    from rerun.chunk import RrdReader

    from chaoslink.recording import OVERDUE, AgentPart, ChannelPart, _columns, _series

    part = AgentPart(tmp_path / "agent.rrd", "rid-q", 0, max_age=0.1)
    part.add(0.0, np.zeros(3), 1.0, 0.5)
    born = part.oldest
    assert part.due(born + 0.2) and not part.overdue(born + 0.2)
    assert part.idle(born + 0.2, quiet=False) is False and len(part.rows) == 1
    assert part.idle(born + 0.2) is True and not part.rows  # quiet: due is enough
    part.add(0.5, np.ones(3), 2.0, 0.25)
    born = part.oldest
    assert part.idle(born + OVERDUE * 0.1 - 0.01, quiet=False) is False
    assert part.idle(born + OVERDUE * 0.1 + 0.01, quiet=False) is True and not part.rows
    part.close()
    got_t, sigma = _series(_columns(RrdReader(str(part.path)).stream().to_chunks()),
                           "/vehicles/0/sigma", tmp_path)
    np.testing.assert_allclose(got_t / 1e9, [0.0, 0.5])
    np.testing.assert_allclose(sigma, [1.0, 2.0])

    medium = ChannelPart(tmp_path / "medium.rrd", "rid-q", stats=("sent",), max_age=0.0)
    medium.add(0.0, np.zeros((2, 2)), np.eye(2), [(1,), (2,)])
    assert medium.idle(quiet=True) is True and medium.pending  # one send of the batch's
    left = len(medium.pending)
    assert medium.idle(medium.batched, quiet=False) is False and len(medium.pending) == left
    assert medium.idle(medium.batched + 0.01, quiet=False) is True  # overdue at once: 4 × 0
    medium.close()
