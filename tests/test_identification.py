"""Issue 3: three-ellipses (every link from three σ), formation control, tracks."""

import dataclasses

import numpy as np
import pytest

from chaoslink import load, simulate
from chaoslink.formation import bearings, errors
from chaoslink.metrics import Samples, summarize
from chaoslink.topology import estimated_distances, three_node_adjacency
from chaoslink.tracks import Ellipse, Tracks, positions


def test_tracks_run_at_constant_speed_on_their_ellipse():
    tracks = Tracks((Ellipse((5.0, -3.0), (20.0, 8.0), speed=0.7, angle_deg=30.0, phase_deg=45.0),
                     Ellipse((0.0, 0.0), (10.0, 10.0), speed=1.0, clockwise=True)))
    table = tracks.table()
    dt, speeds = 0.01, []
    for t in np.arange(0.0, 200.0, 7.3):
        p0, v = positions(t, table)
        p1, _ = positions(t + dt, table)
        speeds.append(np.linalg.norm((p1 - p0) / dt, axis=1))
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), [0.7, 1.0])
        rot = np.deg2rad(30.0)
        local = np.array([[np.cos(rot), np.sin(rot)], [-np.sin(rot), np.cos(rot)]]) @ (p0[0] - [5, -3])
        assert (local[0] / 20.0) ** 2 + (local[1] / 8.0) ** 2 == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(speeds, [[0.7, 1.0]] * len(speeds), rtol=2e-3)
    start = positions(0.0, table)[0][1]
    np.testing.assert_allclose(start, [10.0, 0.0], atol=1e-9)


def test_three_sigmas_give_every_link():
    a = np.array([[0, 4e-4, 1e-4], [4e-4, 0, 2.5e-4], [1e-4, 2.5e-4, 0]])
    a_hat = three_node_adjacency(1.0 / a.sum(axis=1))
    np.testing.assert_allclose(a_hat, a, rtol=1e-12, atol=1e-18)
    d_hat, linked = estimated_distances(a_hat, tau=2.0)
    np.testing.assert_allclose(d_hat[0, 1], 50.0) and np.testing.assert_allclose(d_hat[0, 2], 100.0)


def test_a_blocked_link_is_reported_blocked_never_as_a_huge_distance():
    a = np.array([[0, 4e-4, 0.0], [4e-4, 0, 2.5e-4], [0.0, 2.5e-4, 0]])
    sigma = 1.0 / a.sum(axis=1) * (1 + np.array([1e-4, -2e-4, 3e-4]))  # small estimate errors
    d_hat, linked = estimated_distances(three_node_adjacency(sigma), tau=2.0)
    assert not linked[0, 2] and d_hat[0, 2] == 0.0
    assert linked[0, 1] and d_hat[0, 1] == pytest.approx(50.0, rel=1e-3)


@pytest.fixture(scope="module")
def ellipse_runs():
    sc = load("three-ellipses")
    return {seed: summarize(Samples.from_trace(tr := simulate(dataclasses.replace(sc, seed=seed))),
                            sc) | {"_trace": tr} for seed in (1, 2, 3)}


def test_three_ellipses_rebuilds_every_link_within_two_percent(ellipse_runs):
    for seed, s in ellipse_runs.items():
        assert s["ahat_switches"] >= 10, seed
        for link, value in s["ahat_rel_error_median_per_link"].items():
            assert value is not None and value <= 0.02, (seed, link, value)
        assert all(v is not None and v < 0.2 for v in s["ahat_rel_error_p95_per_link"].values())
        assert s["ahat_switch_lag_median"] is not None and s["ahat_switch_lag_median"] < 40


def test_blocked_links_are_recognized(ellipse_runs):
    for seed, s in ellipse_runs.items():
        reported = [v for v in s["ahat_blocked_reported_fraction"].values() if v is not None]
        assert reported and min(reported) > 0.9, seed
        trace = s["_trace"]
        sc = load("three-ellipses")
        d_hat, linked = estimated_distances(three_node_adjacency(trace.sigma), 2.0,
                                            sc.identification.blocked_fraction)
        assert np.all(d_hat >= 0) and np.all(np.isfinite(d_hat))
        true_d = np.linalg.norm(trace.p[:, :, None] - trace.p[:, None, :], axis=3)
        assert np.all(d_hat[linked] < 2 * true_d.max())  # never a huge distance
        # a blocked link is reported linked only while σ settles after the switch
        settled = trace.t >= s["sync_time"]
        for c in s["topology_changes"]:
            settled &= ~((trace.t >= c) & (trace.t < c + 40.0))
        wrong = linked & (trace.gains == 0) & settled[:, None, None]
        assert wrong.sum() == 0, seed


def test_bearing_sign_makes_the_law_a_consensus():
    p = np.array([[0.0, 0.0], [50.0, 10.0], [100.0, -5.0]])
    phi = bearings(p)
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    np.testing.assert_allclose(d * np.sin(phi), p[None, :, 1] - p[:, None, 1], atol=1e-12)
    assert np.all(np.abs(phi) < np.pi / 2)


@pytest.fixture(scope="module")
def formation_runs():
    sc = load("formation")
    out = {}
    for w in (0.0, 0.1):
        scw = dataclasses.replace(sc, motion=dataclasses.replace(sc.motion, w=w))
        tr = simulate(scw)
        out[w] = (tr, summarize(Samples.from_trace(tr), scw))
    return out


def test_formation_control_holds_the_formation(formation_runs):
    e_open = formation_runs[0.0][1]["E_d"]
    e_closed = formation_runs[0.1][1]["E_d"]
    assert e_closed * 10 <= e_open
    assert formation_runs[0.1][1]["E_phi"] * 10 <= formation_runs[0.0][1]["E_phi"]


def test_formation_metrics_are_the_papers_integrals(formation_runs):
    trace, summary = formation_runs[0.0]
    sc = load("formation")
    pairs = [(0, 1, 50.0), (0, 2, 100.0), (2, 1, 50.0)]
    sel = (trace.t >= 100) & (trace.t <= 200)
    integrand = sum(np.abs(np.linalg.norm(trace.p[sel, i] - trace.p[sel, j], axis=1) - d) / d
                    for i, j, d in pairs)
    expected = np.trapezoid(integrand, trace.t[sel]) / 100.0 / 3.0
    assert summary["E_d"] == pytest.approx(expected, rel=1e-9)
    assert errors(trace.t, trace.p, sc.motion)[0] == pytest.approx(expected, rel=1e-9)


def test_the_leader_is_not_controlled(formation_runs):
    trace, _ = formation_runs[0.1]
    sc = load("formation")
    from chaoslink.formation import drag

    # the leader's z velocity is its drag alone: v stays at its initial 0
    np.testing.assert_array_equal(trace.v[:, sc.motion.leader, 1], 0.0)
    assert drag(0.0, sc.motion)[1] == pytest.approx(0.575)
