"""Issue 3: the (ν, ξ) stability region and what it predicts."""

import dataclasses

import numpy as np
import pytest

from chaoslink import Channel, Estimator, Obstacles, Scenario, load, simulate
from chaoslink.metrics import attractor_scale, group_error
from chaoslink.scenario import Agents
from chaoslink.stability import (classify, network_xi, stability_map, stable_interval,
                                 transverse_exponent)


@pytest.fixture(scope="module")
def interval():
    return stable_interval(0.5, use_cache=False)


def test_the_interval_at_nu_half_is_where_the_exponent_is_negative(interval):
    lo, hi = interval
    assert 0.2 < lo < 0.7 and 4.5 < hi < 5.5
    for xi_ in (lo + 0.02, 1.0, 2.0, hi - 0.02):
        assert transverse_exponent(0.5, xi_, True) < 0
    for xi_ in (lo - 0.05, hi + 0.05):
        assert transverse_exponent(0.5, xi_, True) > 0


def test_the_estimator_mode_changes_the_region():
    """Without the estimator's mode (the classic MSF) weak coupling is more stable."""
    assert transverse_exponent(0.5, 0.25, False) < 0 < transverse_exponent(0.5, 0.25, True)


def test_five_robots_split_is_flagged_disconnected_and_the_full_network_stable(interval,
                                                                           five_robots_trace):
    trace = five_robots_trace
    gamma = load("five-robots").estimator.gamma
    full = trace.gains[np.searchsorted(trace.t, 100.0)]
    (verdict,) = classify(full, gamma, interval)
    assert verdict.stable and len(verdict.members) == 5
    split = trace.gains[np.searchsorted(trace.t, 400.0)]
    assert np.min(np.abs(network_xi(split, gamma))) < 1e-9  # a ξ = 0 mode: disconnected
    groups = classify(split, gamma, interval)
    assert [v.members for v in groups] == [(0, 1), (2, 3, 4)]
    assert all(v.stable for v in groups)


def _pair(gamma: float) -> Scenario:
    x0 = np.array([[1.0, 1.0, 0.0], [1.0 + 1e-3, 1.0, 0.0]])
    agents = Agents(positions=((0.0, 0.0), (10.0, 0.0)), x0=tuple(map(tuple, x0)),
                    m0=100.0, n0=1.0)
    return Scenario(name="pair", agents=agents, duration=600.0, estimator=Estimator(gamma=gamma),
                    channel=Channel(), obstacles=Obstacles())


def test_a_topology_outside_the_region_fails_to_synchronize(interval):
    """Two nodes have one ξ = 2γ: γ = 1 puts it inside, γ = 3 (ξ = 6) outside.

    Started 1e-3 apart, the stable pair locks to machine precision with σ exact; the
    unstable one leaves the synchronous state and σ stops measuring the coupling.
    """
    inside, outside = _pair(1.0), _pair(3.0)
    assert interval[0] < 2.0 < interval[1] and 6.0 > interval[1]
    for sc, should_sync in ((inside, True), (outside, False)):
        trace = simulate(sc)
        error = group_error(trace.x, [0, 1], attractor_scale(trace.x))
        late = np.median(error[trace.t > 400])
        sigma_off = np.abs(trace.sigma[-1] / trace.sigma_true[-1] - 1).max()
        if should_sync:
            assert late < 1e-9 and sigma_off < 1e-6, late
        else:
            assert late > 1e-3 and sigma_off > 0.5, (late, sigma_off)


def test_the_map_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("CHAOSLINK_CACHE", str(tmp_path))
    first = stability_map([0.5], [1.0, 6.0], span=300.0)
    assert first.adaptive[0, 0] < 0 < first.adaptive[0, 1]
    assert len(list((tmp_path / "chaoslink").glob("stability-*.npz"))) == 1
    again = stability_map([0.5], [1.0, 6.0], span=300.0)
    np.testing.assert_array_equal(first.adaptive, again.adaptive)
    assert dataclasses.is_dataclass(again)
