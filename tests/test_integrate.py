"""RK4's fourth order: on an analytic case, and for the simulator itself."""

import dataclasses

import numpy as np

from chaoslink import load, simulate
from chaoslink.integrate import rk4_step


def _order(dts, errors):
    return np.polyfit(np.log(dts), np.log(errors), 1)[0]


def test_rk4_is_fourth_order_on_the_harmonic_oscillator():
    omega, t_end = 1.3, 10.0

    def f(_t, y):
        return np.array([-omega * y[1], omega * y[0]])

    exact = np.array([np.cos(omega * t_end), np.sin(omega * t_end)])
    dts, errors = [0.2, 0.1, 0.05, 0.025], []
    for dt in dts:
        y = np.array([1.0, 0.0])
        for k in range(int(round(t_end / dt))):
            y = rk4_step(f, k * dt, y, dt)
        errors.append(np.linalg.norm(y - exact))
    assert 3.8 < _order(dts, errors) < 4.2


def test_the_simulator_converges_at_fourth_order():
    """The whole coupled system (static five nodes, continuous coupling) against a fine run."""
    base = dataclasses.replace(load("static-five"), duration=4.0, record_interval=0.4)
    reference = simulate(dataclasses.replace(base, dt=0.0025)).x[-1]
    dts, errors = [0.04, 0.02, 0.01], []
    for dt in dts:
        errors.append(np.abs(simulate(dataclasses.replace(base, dt=dt)).x[-1] - reference).max())
    assert 3.7 < _order(dts, errors) < 4.3
