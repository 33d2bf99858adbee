import numpy as np
import pytest

from chaoslink import Detector, EventDetector, ScenarioError, detect_events, score_events
from chaoslink.topology import (GAINED, LOST, Change, Event, clusters, components,
                                neighbour_changes, normalized_spectrum, xi)


def _synthetic(t, steps, lag=2.0, noise=0.0, seed=0):
    """σ following a piecewise-constant 1/K with a first-order lag; ρ exact when synced."""
    level = np.full(len(t), np.log(30.0))
    for when, factor in steps:
        level[t >= when] += np.log(factor)
    sigma = np.empty(len(t))
    s = level[0]
    dt = t[1] - t[0]
    for k, target in enumerate(level):
        s += dt / lag * (target - s)
        sigma[k] = np.exp(s)
    rng = np.random.default_rng(seed)
    rho = np.exp(level) * (1 + noise * rng.standard_normal(len(t)))
    return sigma, rho


def test_clean_steps_give_one_event_each_with_the_right_kind():
    t = np.arange(0, 300, 0.1)
    sigma, rho = _synthetic(t, [(100.0, 1.5), (200.0, 1 / 1.5)])
    events = detect_events(t, sigma[:, None], rho[:, None], Detector())
    assert [e.kind for e in events] == [LOST, GAINED]
    assert events[0].t_change == pytest.approx(100.0, abs=0.15)
    assert events[0].t - 100.0 < 1.0  # the ρ jump is seen within half a unit


def test_a_smooth_drift_is_not_an_event():
    t = np.arange(0, 300, 0.1)
    drift = np.exp(np.log(30.0) + 0.2 * np.sin(t / 40.0))  # 20 % over tens of units
    events = detect_events(t, drift[:, None], drift[:, None], Detector())
    assert events == []


@pytest.mark.parametrize("detector", [Detector(), Detector(settle_window=2.0, large_confirm=4.0)],
                         ids=["defaults", "settle-and-large-windows-differ"])
def test_online_and_offline_detection_agree(five_robots_trace, detector):
    trace = five_robots_trace
    t = np.rint(trace.t * 1e9) / 1e9
    offline = detect_events(t, trace.sigma, trace.rho, detector)
    online = []
    for agent in (0, 3):
        machine = EventDetector(agent, detector, float(t[1] - t[0]))
        for k in range(len(t)):
            online.extend(machine.push(float(t[k]), float(trace.sigma[k, agent]),
                                       float(trace.rho[k, agent])))
    assert online and [e for e in offline if e.agent in (0, 3)] == sorted(
        online, key=lambda e: (e.t, e.agent))


def test_neighbour_changes_from_counts():
    t = np.arange(6.0)
    counts = np.array([[2, 1], [2, 1], [1, 1], [1, 2], [2, 2], [2, 2]])
    assert neighbour_changes(t, counts) == [Change(2.0, 0, LOST), Change(3.0, 1, GAINED),
                                            Change(4.0, 0, GAINED)]


def test_scoring_rules():
    changes = [Change(100.0, 0, LOST), Change(105.0, 0, LOST),   # a burst: only 105 scorable
               Change(300.0, 0, GAINED), Change(500.0, 1, LOST)]
    events = [Event(101.0, 0, LOST, 100.0),     # answers the burst (from its start)
              Event(330.0, 0, GAINED, 328.0),   # 30 late: a miss, but not a false event
              Event(420.0, 1, GAINED, 419.0)]   # nothing to match: false
    score = score_events(events, changes, 2)
    assert score.scorable == 3 and score.detected == 1
    assert score.recall == pytest.approx(1 / 3)
    assert score.false_events == 1 and score.max_false_per_agent == 1
    assert score.precision == pytest.approx(2 / 3)
    assert score.median_delay == pytest.approx(1.0)


def test_clusters_and_components():
    x = np.array([[0.0, 0, 0], [0.001, 0, 0], [5.0, 5, 5], [5.0, 5.0005, 5]])
    np.testing.assert_array_equal(clusters(x, scale=10.0), [0, 0, 1, 1])
    a = np.zeros((4, 4))
    a[0, 1] = a[1, 0] = a[2, 3] = a[3, 2] = 1.0
    np.testing.assert_array_equal(components(a), [0, 0, 1, 1])


def test_spectrum_of_the_complete_graph():
    a = np.ones((5, 5)) - np.eye(5)
    np.testing.assert_allclose(normalized_spectrum(a), [-0.25] * 4 + [1.0])
    np.testing.assert_allclose(xi(a, gamma=2.0), [2.5] * 4)
    with pytest.raises(ValueError):
        normalized_spectrum(np.zeros((3, 3)))


def test_detector_validation():
    with pytest.raises(ScenarioError, match="jump_threshold"):
        Detector(jump_threshold=0.0)


def test_link_pattern_changes_are_the_samples_where_the_link_set_differs():
    from chaoslink.topology import link_pattern_changes

    gains = np.zeros((6, 3, 3))
    gains[2:, 0, 1] = gains[2:, 1, 0] = [1.0, 2.0, 2.0, 0.5]  # a link appears, then changes gain
    gains[5, 1, 2] = gains[5, 2, 1] = 1.0
    assert link_pattern_changes(gains) == [0, 2, 5]
    assert link_pattern_changes(np.zeros((0, 3, 3))) == []
