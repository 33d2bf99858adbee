import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from chaoslink import Estimator, Rossler, ScenarioError, load, simulate
from chaoslink import estimator as est
from chaoslink.integrate import rk4_step


def test_sigma_is_m_over_n_clamped_at_zero():
    m, n = np.array([2.0, -1.0]), np.array([4.0, 2.0])
    np.testing.assert_array_equal(est.sigma(m, n, Estimator(clamp=True)), [0.5, 0.0])
    np.testing.assert_array_equal(est.sigma(m, n, Estimator(clamp=False)), [0.5, -0.5])


def _bits(values) -> bytes:
    return np.asarray(values, dtype=np.float64).tobytes()


_any_float = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [0.0, -0.0, 5e-324, -5e-324, 3.4028235e38, 3.5e38, -1e39, 1e-46])


@settings(max_examples=400, deadline=None)
@given(m=_any_float, n=_any_float, clamp=st.booleans())
def test_sigma_of_one_agent_has_the_bits_of_the_array_one(m, n, clamp):
    """An agent's σ in Python floats: the value NumPy gives, bit for bit (the sign of a
    zero, NaN, inf, n = 0 included)."""
    e = Estimator(clamp=clamp)
    with np.errstate(all="ignore"):
        expected = est.sigma(np.array([m]), np.array([n]), e)
    assert _bits(est.sigma_one(m, n, e)) == _bits(expected)


@settings(max_examples=400, deadline=None)
@given(x=st.lists(_any_float, min_size=3, max_size=3), m=_any_float, n=_any_float)
def test_transmit_of_one_agent_has_the_bits_of_the_array_one(x, m, n):
    """What an agent puts on the air: ``transmit``'s float32 values, bit for bit, past
    float32's range (inf) too."""
    from chaoslink import exchange as ex

    sc = load("static-five")
    state = np.array([x]), np.array([m]), np.array([n])
    with np.errstate(all="ignore"):
        h, sigma = ex.transmit(*state, sc)
        assert _bits(ex.transmit_one(*state, sc)) == _bits([h[0], sigma[0]])


def test_static_network_identifies_sigma(five_static):
    sc, trace = five_static
    # the nodes sit on a regular pentagon: sum_j A_ij = 1/32 for everyone
    np.testing.assert_allclose(trace.sigma_true[-1], 32.0, rtol=1e-3)
    np.testing.assert_allclose(trace.sigma[-1], trace.sigma_true[-1], rtol=1e-6)
    spread = np.abs(trace.x[-1] - trace.x[-1].mean(axis=0)).max()
    assert spread < 1e-5


@pytest.fixture(scope="module")
def five_static():
    sc = load("static-five")
    return sc, simulate(sc)


def _isolated_run(steps: int, dt: float = 0.05):
    osc, e = Rossler(), Estimator()
    x = np.array([[1.0, 2.0, 0.1], [0.5, -1.0, 0.2]])
    m, n = np.array([3.0, -0.7]), np.array([2.0, 1.0])
    r = np.zeros(2)

    def f(_t, s):
        return est.rhs(osc, e, s[0], s[1], s[2], r)

    s = (x, m, n)
    for k in range(steps):
        s = rk4_step(f, k * dt, s, dt)
        s = (s[0], *est.renormalize(s[1], s[2]))
    return s


def test_an_isolated_agent_holds_sigma_and_never_produces_nan():
    x, m, n = _isolated_run(60000)  # 3000 time units: n alone would underflow to 0
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(m)) and np.all(n > 0)
    np.testing.assert_allclose(m / n, [1.5, -0.7], rtol=1e-9)
    assert est.isolated(np.zeros(2)).all()


def test_renormalize_keeps_the_ratio_bit_exact():
    m = np.array([3e-300, 1.0, -7e-250])
    n = np.array([1e-299, 2.0, 1e-250])
    m2, n2 = est.renormalize(m, n)
    np.testing.assert_array_equal(m2 / n2, m / n)
    assert n2[1] == 2.0 and n2[0] > n[0]


def test_isolation_switches_the_coupling_off():
    osc, e = Rossler(), Estimator(gamma=1.0)
    x = np.array([[2.0, 1.0, 0.5]])
    dx, _, _ = est.rhs(osc, e, x, np.array([1.0]), np.array([1.0]), np.zeros(1))
    np.testing.assert_array_equal(dx, osc.f(x))  # no −γH damping while nothing is received


def test_clamp_prevents_negative_sigma_lock_in():
    """From wide initial states with an uninformative prior, the unclamped law ends
    with a negative σ for some agent; the clamped one never goes below zero."""
    base = dataclasses.replace(load("static-five"), duration=150.0)
    wide = dataclasses.replace(base, agents=dataclasses.replace(base.agents, m0=0.0, n0=1e-3))
    negative_unclamped = 0
    for seed in range(4):
        sc = dataclasses.replace(wide, seed=seed)
        free = simulate(dataclasses.replace(sc, estimator=Estimator(clamp=False)))
        clamped = simulate(sc)
        negative_unclamped += int((free.m[-1] / free.n[-1] < 0).any())
        assert np.all(clamped.sigma >= 0)
    assert negative_unclamped >= 1


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=3, max_size=3),
       st.floats(-1e3, 1e3), st.floats(1e-6, 1e3), st.floats(-1e3, 1e3))
def test_rhs_is_finite_for_finite_inputs(x, m, n, r):
    dx, dm, dn = est.rhs(Rossler(), Estimator(), np.array([x]), np.array([m]), np.array([n]),
                         np.array([r]))
    assert np.all(np.isfinite(dx)) and np.isfinite(dm).all() and np.isfinite(dn).all()


def test_bad_parameters_name_the_key():
    with pytest.raises(ScenarioError, match="nu"):
        Estimator(nu=0.0)
    with pytest.raises(ScenarioError, match="gamma"):
        Estimator(gamma=-1.0)
