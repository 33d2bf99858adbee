import numpy as np

import chaoslink
from chaoslink.metrics import resync_time, settled_from, sync_time, timeline


def test_sync_time_needs_the_error_to_stay_low():
    t = np.arange(0, 100, 0.5)
    error = np.ones_like(t)
    error[(t >= 10) & (t < 20)] = 1e-3     # 10 units low: too short for the 20-unit hold
    error[t >= 40] = 1e-3
    assert sync_time(t, error) == 40.0
    assert sync_time(t, np.ones_like(t)) is None


def test_resync_time_is_from_when_it_stays_low_to_the_end():
    t = np.arange(0, 100, 1.0)
    error = np.where(t < 70, 1.0, 1e-4)
    error[80] = 0.5
    assert resync_time(t, error, after=50) == 81.0
    assert resync_time(t, np.ones_like(t), after=50) is None


def test_settled_from_takes_the_windowed_median_to_the_end():
    t = np.arange(0, 100, 1.0)
    error = np.where(t < 30, 0.5, 0.01)
    error[60] = 0.9  # one outlier in a window of five: the median stays low
    assert settled_from(t, error, limit=0.02, window=5) == 28.0  # window 28-32: 3 of 5 low
    error[90:] = 0.5  # bad again at the end: not settled
    assert settled_from(t, error, limit=0.02, window=5) is None
    assert settled_from(t[:3], error[:3], limit=0.02, window=5) is None  # too few to tell
    error = np.full_like(t, 0.01)
    error[50] = np.nan  # a NaN is never within the limit
    assert settled_from(t, error, limit=0.02, window=1) == 51.0
    assert settled_from(t, np.zeros_like(t), limit=0.02, window=5) == 0.0


def test_timeline_matches_nanoseconds():
    t = np.arange(8001) * 0.1
    ns = np.rint(t * 1e9).astype(np.int64)
    np.testing.assert_array_equal(timeline(t), ns / 1e9)


def test_public_api_is_explicit():
    assert sorted(chaoslink.__all__) == sorted(set(chaoslink.__all__))
    for name in chaoslink.__all__:
        assert hasattr(chaoslink, name), name
    expected = {"simulate", "load", "loads", "Scenario", "Trace", "Detector", "detect_events",
                "score_events", "Estimator", "Channel", "Obstacles", "Motion", "Rossler",
                "Lorenz", "Harmonic", "ScenarioError", "SimulationError", "RecordingError"}
    assert expected <= set(chaoslink.__all__)
