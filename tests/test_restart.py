"""Parts that die mid-run and come back (real time, in memory on a virtual clock): an
agent rejoins the running swarm and resynchronizes; a restarted emulator picks up the
agents' period; meanwhile the others fly on, or hold."""

import math

import numpy as np
from bus import Bus

from chaoslink.agent import Agent
from chaoslink.channel import true_sigma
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


def _back_within(t, error, limit=0.02, window=20):
    """From when on every window of ``window`` samples (10 time units here) has a median
    error within ``limit`` (σ fluctuates sample to sample even in a steady swarm)."""
    medians = np.array([np.median(error[k:k + window]) for k in range(len(error) - window + 1)])
    bad = np.nonzero(medians > limit)[0]
    return t[bad[-1] + 1] if bad.size else t[0]


def test_a_killed_agent_restarted_rejoins_and_its_sigma_is_back_within_2_percent():
    scenario = load_scenario("static-five", {"duration": 200.0, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus, _, _, agents = _wire(scenario)
    bus.run(lambda: False, max_time=60.0, step=0.01)
    before = [a.tick for a in agents]
    bus.services["agent2"] = Dead()  # SIGKILL: no farewell, its vehicle's timeout holds it
    bus.run(lambda: False, max_time=70.0, step=0.01)
    assert all(agents[i].tick > before[i] + 150 for i in (0, 1, 3, 4))  # the others fly on
    back = Agent(scenario, 2, lockstep=False)  # a new process: none of the old state
    bus.services["agent2"] = back
    bus.run(lambda: all(a.done() for a in [*agents[:2], back, *agents[3:]]),
            max_time=400.0, step=0.01)
    assert back.done() and back.joined_at is not None
    joined = back.joined_at * back.period
    assert 60.0 < joined < 75.0
    truth = simulate(scenario)
    t, error = _sigma_error(back, truth, joined)
    assert error.max() > 0.02  # it did have to resynchronize
    assert _back_within(t, error) - joined <= 100.0
    for other in (0, 1, 3, 4):  # the others: disturbed by the dead one's held sample, and
        t_other, err = _sigma_error(agents[other], truth, 50.0)  # back with it
        assert _back_within(t_other, err) - joined <= 100.0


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
