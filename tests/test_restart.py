"""Parts that die mid-run and come back (real time, in memory on a virtual clock): an
agent rejoins the running swarm and resynchronizes; a restarted emulator picks up the
agents' period; meanwhile the others fly on, or hold."""

import json
import math
import os

import numpy as np
from bus import Bus
from procs import flown, pids

from chaoslink.agent import Agent
from chaoslink.channel import true_sigma
from chaoslink.exchange import HOLD_TIME
from chaoslink.metrics import settled_from
from chaoslink.runs import load_scenario
from chaoslink.simulate import simulate
from sitl.medium import Medium
from sitl.plant import Plant


class Dead:
    """A killed process: what is sent to it is lost, it sends nothing."""

    def on_datagram(self, link, data, peer, now):
        return []

    def on_timer(self, now):
        return []

    def deadline(self):
        return math.inf

    def done(self):
        return False


def _wire(scenario):
    bus = Bus()
    plant, medium = Plant(scenario, lockstep=False, clock_start=0.0), Medium(scenario,
                                                                             lockstep=False)
    agents = [Agent(scenario, i, lockstep=False) for i in range(scenario.n_agents)]
    bus.swarm(plant, medium, agents)
    return bus, plant, medium, agents


def _sigma_error(agent, truth, t_from):
    """|σ − true σ| / true σ of one agent's recorded samples from ``t_from``."""
    t = np.array(agent.samples.t)
    keep = t >= t_from
    sigma = np.array(agent.samples.sigma)[keep]
    rows = np.searchsorted(truth.t, t[keep] - 1e-9)
    true = true_sigma(truth.gains[rows])[:, agent.i]
    return t[keep], np.abs(sigma - true) / true


def test_a_killed_agent_restarted_rejoins_and_its_sigma_is_back_within_2_percent():
    scenario = load_scenario("static-five", {"duration": 200.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus, _, _, agents = _wire(scenario)
    bus.run(lambda: False, max_time=60.0, step=0.01)
    before = [a.tick for a in agents]
    bus.services["agent2"] = Dead()  # SIGKILL: no farewell, its vehicle's timeout holds it
    bus.run(lambda: False, max_time=70.0, step=0.01)
    assert all(agents[i].tick > before[i] + 150 for i in (0, 1, 3, 4))  # the others fly on
    truth = simulate(scenario)  # static: the same gains throughout
    for i in (0, 1, 3, 4):  # past HOLD_TIME the emulator takes the dead one as silent
        t, sigma = np.array(agents[i].samples.t), np.array(agents[i].samples.sigma)
        gains = truth.gains[np.searchsorted(truth.t, t[-1])]
        without = 1.0 / (gains[i].sum() - gains[i, 2])  # σ_i with the link to 2 lost
        now = np.median(sigma[t > t[-1] - 3.0])  # (still settling: the four resynchronize)
        assert abs(now - without) < abs(now - 1.0 / gains[i].sum())  # a link lost
    back = Agent(scenario, 2, lockstep=False)  # a new process: none of the old state
    bus.services["agent2"] = back
    bus.run(lambda: all(a.done() for a in [*agents[:2], back, *agents[3:]]),
            max_time=400.0, step=0.01)
    assert back.done() and back.joined_at is not None
    joined = back.joined_at * back.period
    assert 60.0 < joined < 75.0
    t, error = _sigma_error(back, truth, joined)
    assert error.max() > 0.02  # it did have to resynchronize
    back_at = settled_from(t, error, limit=0.02, window=20)  # 20 samples: 10 time units
    assert back_at is not None and back_at - joined <= 100.0
    for other in (0, 1, 3, 4):  # the others: their link to the dead one lost, and back
        t_other, err = _sigma_error(agents[other], truth, 50.0)  # with it
        settled = settled_from(t_other, err, limit=0.02, window=20)
        assert settled is not None and settled - joined <= 100.0


def test_a_restarted_emulator_takes_up_the_agents_period_and_they_fly_again():
    """The emulator dies at t = 30 and a new one starts at t = 40: the agents hold their
    vehicles after link_timeout (2 s), keep their oscillators going, and follow again
    once r is back from the new emulator, which joins at the agents' period."""
    scenario = load_scenario("five-robots", {"duration": 80.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus, plant, _, agents = _wire(scenario)
    bus.run(lambda: False, max_time=30.0, step=0.01)
    bus.services["medium"] = Dead()
    bus.run(lambda: False, max_time=40.0, step=0.01)
    assert all(a.held for a in agents)  # every vehicle in its hold mode
    assert all(v.mode == agents[0].adapter.hold_mode for v in plant.vehicles)
    for a in agents:  # no r past HOLD_TIME: σ = m/n kept, not driven by one stale r
        t, sigma = np.array(a.samples.t), np.array(a.samples.sigma)
        down = sigma[(t >= 30.0 + HOLD_TIME + 0.1) & (t <= 40.0)]
        assert down.size >= 12 and np.ptp(down) <= 1e-9 * down[0]
        assert a.unheld > 0.9 * (10.0 - HOLD_TIME) / a.period
    at_restart = agents[0].tick
    fresh = Medium(scenario, lockstep=False)
    bus.services["medium"] = fresh
    bus.run(lambda: all(a.done() for a in agents) and fresh.finished, max_time=200.0,
            step=0.01)
    assert all(a.done() for a in agents) and fresh.finished
    assert [a.holds for a in agents] == [1] * 5 and not any(a.held for a in agents)
    assert at_restart <= fresh.joined_at <= at_restart + 2  # the agents' period, not 0
    x = np.array([a.samples.x[-1] for a in agents])
    assert np.all(np.isfinite(x))
    spread = np.sqrt(((x - x.mean(axis=0)) ** 2).sum(axis=1).mean())
    assert spread < 0.5  # synchronized again by the end


# --------------------------------------------------------------------------- real processes


def test_respawn_a_swarm_of_processes_restarts_an_agent_killed_with_sigkill(tmp_path):
    """chaoslink swarm --realtime --respawn 1: agent 2's process is killed with SIGKILL;
    the launcher starts it again and it rejoins the running swarm at its period, the
    others fly on, and the run still ends with one recording, its summary (naming the
    restart and the gap) and a tlog readable to the end.

    How soon σ is back within 2 % is a real-time figure that a loaded machine moves (here
    63 % of the deadlines were missed in one CI run at 100 Hz): it is asserted in memory
    above, on a virtual clock, and measured with real processes by tools/restarts.py."""
    import signal
    import subprocess
    import sys
    import time

    from pymavlink import mavutil

    from chaoslink.recording import read

    out = tmp_path / "run"
    duration, period = 120.0, 0.05
    launcher = subprocess.Popen(
        [sys.executable, "-m", "chaoslink.cli", "swarm", "static-five", "--realtime",
         "--time-scale", "4", "--duration", f"{duration:g}", "--exchange-period", f"{period}",
         "--respawn", "1", "--out", str(out), "--no-progress", "--base-port", "22500"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (victims := pids(str(out), "chaoslink.agent", "--id", "2")):
            assert time.monotonic() < deadline and launcher.poll() is None, "no agent 2"
            time.sleep(0.2)
        while flown(out / "vehicle-2.tlog") < 15.0:  # mid-run: some 15 time units in
            assert time.monotonic() < deadline + 60 and launcher.poll() is None, "not flying"
            time.sleep(0.5)
        os.kill(victims[0], signal.SIGKILL)
        stdout, stderr = launcher.communicate(timeout=240)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, stderr[-3000:]
    assert f"agent 2 (pid {victims[0]}) exited with code -9" in stderr and "restarted" in stdout
    summary = json.loads((out / "summary.json").read_text())
    swarm = summary["swarm"]
    assert [(r["part"], r["exit_code"]) for r in swarm["restarts"]] == [("agent 2", -9)]
    [gap] = swarm["gaps"]  # only vehicle 2 misses samples: the others flew on
    assert gap["signal"] == "vehicle 2" and 10.0 < gap["from"] < gap["to"] < gap["from"] + 80.0
    assert swarm["realtime"]["periods"] >= 4 * round(duration / period)  # the others' all
    s = read(out / "static-five.rrd").samples
    after = s.t > gap["to"]
    assert s.t[-1] >= duration - 1.0 and after.sum() > 40  # it flew with them to the end,
    step = load_scenario("static-five", {}).record_interval  # on the swarm's clock, sample
    assert np.allclose(np.diff(s.t[after]), step)  # for sample
    assert np.all(np.isfinite(s.sigma[after])) and np.ptp(s.sigma[after, 2]) > 0.0
    print(f"agent 2 down from t = {gap['from']} to {gap['to']}; real time {swarm['realtime']}")
    log = mavutil.mavlink_connection(str(out / "vehicle-2.tlog"))
    frames = bad = 0
    while (m := log.recv_match()) is not None:
        frames += 1
        bad += m.get_type() == "BAD_DATA"
    log.close()
    assert frames > 1000 and bad == 0  # both agents' frames, none cut short
