"""The paper's first experiment, measured: sync, split, rejoin, σ tracking, events.

Six seeds (the default and five others) of the full 800-unit run, compiled kernel.
"""

import dataclasses

import numpy as np
import pytest

from chaoslink import Harmonic, load, simulate
from chaoslink.metrics import Samples, attractor_scale, group_error, summarize

SEEDS = [1, 2, 3, 4, 5, 6]


@pytest.fixture(scope="module")
def runs(five_robots_trace):
    sc = load("five-robots")
    traces = {1: five_robots_trace}
    traces.update({s: simulate(dataclasses.replace(sc, seed=s)) for s in SEEDS[1:]})
    return {s: (tr, summarize(Samples.from_trace(tr), sc)) for s, tr in traces.items()}


def test_initial_synchronization_by_t150(runs):
    for seed, (_, summary) in runs.items():
        assert summary["sync_time"] is not None and summary["sync_time"] <= 150, seed


def test_the_network_splits_into_two_synchronized_groups_on_distinct_orbits(runs):
    """Groups synchronized inside (< 0.1), on distinct orbits (> 20x that).

    The between-group error of two independent chaotic orbits is about √2; the
    phase-coherent Rössler attractor keeps some seeds' groups closer in phase:
    measured 0.84-1.76 over seeds 1-12 (README), so > 1 holds for the median of
    the seeds and > 0.8 for each.
    """
    between = []
    for seed, (_, summary) in runs.items():
        (split,) = summary["splits"]
        assert split["groups"] == [[0, 1], [2, 3, 4]]
        assert 200 <= split["start"] <= 300 and 600 <= split["end"] <= 700, seed
        assert split["within_group_error"] < 0.1, seed
        assert split["between_group_error"] > 20 * split["within_group_error"], seed
        assert split["between_group_error"] > 0.8, seed
        between.append(split["between_group_error"])
    assert np.median(between) > 1.0


def test_full_resynchronization_after_the_rejoin(runs):
    for seed, (_, summary) in runs.items():
        assert summary["resync_time"] is not None and summary["resync_time"] < 790, seed


def test_sigma_1_tracks_the_net_coupling(runs):
    for seed, (_, summary) in runs.items():
        assert summary["sigma_rel_error_median_per_agent"][0] <= 0.01, seed


def test_sigma_1_jumps_up_when_links_are_lost(runs):
    for seed, (trace, summary) in runs.items():
        t = trace.t
        before = np.median(trace.sigma[(t > 150) & (t < 200), 0])
        during = np.median(trace.sigma[(t > 300) & (t < 600), 0])
        after = np.median(trace.sigma[t > 750, 0])
        assert during > 2 * before and after < 1.1 * before, seed
        lost = [e for e in summary["events"] if e["agent"] == 0 and e["kind"] == "lost"]
        assert lost and 200 < lost[0]["t"] < 260


def test_events_detect_the_neighbour_changes(runs):
    detected = sum(s["event_recall"] * s["event_scorable_changes"] for _, s in runs.values())
    scorable = sum(s["event_scorable_changes"] for _, s in runs.values())
    assert scorable >= 50 and detected / scorable >= 0.9
    for seed, (_, summary) in runs.items():
        assert summary["event_false_max_per_agent"] <= 1, seed


def test_harmonic_oscillators_do_not_identify_sigma(runs):
    """Sec. 6 contrast: the same run with a periodic oscillator."""
    sc = load("five-robots")
    harmonic = simulate(dataclasses.replace(sc, oscillator=Harmonic()))
    h = summarize(Samples.from_trace(harmonic), sc)
    chaotic = runs[1][1]
    assert chaotic["sigma_rel_error_median"] < 1e-3
    assert h["sigma_rel_error_median"] > 0.05
    # after the rejoin the periodic swarm never resynchronizes
    assert chaotic["resync_time"] is not None and h["resync_time"] is None


def test_a_split_is_visible_only_with_chaos():
    """Sensitive dependence: two groups cut apart from an almost synchronized state.

    Two decoupled triangles start 1e-6 apart. Chaotic groups drift to distinct orbits
    (error of order 1); periodic ones stay where the perturbation put them.
    """
    from chaoslink import Channel, Obstacles, Scenario
    from chaoslink.scenario import Agents

    tri = np.array([[0.0, 0.0], [6.0, 0.0], [3.0, 5.0]])
    positions = np.vstack([tri, tri + [500.0, 0.0]])  # far beyond range_max: two groups
    results = {}
    for osc in ("rossler", "harmonic"):
        from chaoslink.oscillators import OSCILLATORS

        o = OSCILLATORS[osc]()
        rng = np.random.default_rng(0)
        base = o.reference_state() + rng.normal(0, 1e-6, (6, o.dim))
        base[:3] = o.reference_state()
        agents = Agents(positions=tuple(map(tuple, positions)), x0=tuple(map(tuple, base)),
                        m0=1.0 / (2 / 36 + 1 / 34), n0=1.0)
        sc = Scenario(name="two-groups", agents=agents, duration=400.0, oscillator=o,
                      channel=Channel(range_max=50.0), obstacles=Obstacles())
        tr = simulate(sc)
        scale = attractor_scale(tr.x)
        between = np.linalg.norm(tr.x[:, :3].mean(1) - tr.x[:, 3:].mean(1), axis=1) / scale
        results[osc] = np.sqrt(np.mean(between[tr.t > 300] ** 2))
        results[osc + " within"] = max(group_error(tr.x, g, scale)[-1]
                                       for g in ([0, 1, 2], [3, 4, 5]))
    assert results["rossler"] > 0.5 and results["rossler within"] < 1e-9
    assert results["harmonic"] < 1e-4
