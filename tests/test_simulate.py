"""The in-process simulator: compiled kernel == NumPy reference, determinism, errors."""

import dataclasses

import numpy as np
import pytest

from chaoslink import Channel, Estimator, SimulationError, load, simulate
from chaoslink.simulate import prepare


def _near_the_wall(coupling: str, **channel) -> object:
    """five-robots started 10 units before the wall: links are cut within the run."""
    sc = load("five-robots")
    start = np.array([166.0, 166.0])
    offsets = np.array(sc.agents.offsets)
    agents = dataclasses.replace(sc.agents, positions=tuple(map(tuple, start + offsets)))
    leader = dataclasses.replace(sc.motion.leader, waypoints=(
        (0.0, *start), (40.0, *(start + 40 / np.sqrt(2)))))
    motion = dataclasses.replace(sc.motion, leader=leader)
    return dataclasses.replace(sc, agents=agents, motion=motion, duration=25.0,
                               coupling=coupling, exchange_period=0.05 if coupling == "sampled"
                               else None, channel=Channel(**channel))


CASES = {
    "moving-continuous": lambda: _near_the_wall("continuous"),
    "moving-sampled": lambda: _near_the_wall("sampled"),
    "moving-noise": lambda: _near_the_wall("continuous", noise_std=0.05, noise_period=0.5),
    "static-noise-sampled": lambda: dataclasses.replace(
        load("static-five"), duration=25.0, coupling="sampled", exchange_period=0.02,
        channel=Channel(noise_std=0.1, noise_period=1.0)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_kernel_reproduces_the_numpy_reference(case):
    sc = CASES[case]()
    ref = simulate(sc, backend="numpy")
    fast = simulate(sc, backend="numba")
    if case.startswith("moving"):
        assert (ref.gains[0] > 0).sum() > (ref.gains[-1] > 0).sum()  # links were cut
    for name in ("p", "v", "x", "m", "n", "r", "gains"):
        a, b = getattr(ref, name), getattr(fast, name)
        scale = max(np.abs(a).max(), 1e-300)
        assert np.abs(a - b).max() <= 1e-9 * scale, name


def test_same_seed_same_run_other_seed_other_run():
    sc = dataclasses.replace(load("five-robots"), duration=60.0)
    a, b = simulate(sc), simulate(sc)
    for name in ("p", "x", "m", "n", "r", "gains"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    c = simulate(dataclasses.replace(sc, seed=2))
    assert not np.array_equal(a.x, c.x)


def test_prepare_draws_everything_from_the_seed():
    sc = load("five-robots")
    one, two = prepare(sc), prepare(sc)
    np.testing.assert_array_equal(one.initial.x, two.initial.x)
    np.testing.assert_array_equal(one.initial.p, two.initial.p)
    jitter = np.abs(one.initial.p - np.array(sc.agents.positions))
    assert 0 < jitter.max() <= sc.agents.jitter


def test_record_layout():
    sc = dataclasses.replace(load("static-five"), duration=10.0, record_interval=0.5)
    trace = simulate(sc)
    assert trace.t.shape == (21,) and trace.x.shape == (21, 5, 3)
    np.testing.assert_allclose(np.diff(trace.t), 0.5)
    assert trace.leader is None and trace.gains.shape == (21, 5, 5)


def test_a_diverging_run_is_a_clear_error():
    sc = dataclasses.replace(load("static-five"), duration=20.0,
                             estimator=Estimator(gamma=1e6))
    with pytest.raises(SimulationError, match="non-finite"):
        simulate(sc)
