import numpy as np
import pytest

from chaoslink import Harmonic, Lorenz, Rossler, ScenarioError
from chaoslink.oscillators import attractor_samples, output


def test_rossler_field_matches_the_equations():
    x = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 0.25]])
    f = Rossler(a=0.2, b=0.2, c=7.0).f(x)
    expected = np.array([[-2 - 3, 1 + 0.2 * 2, 0.2 + (1 - 7) * 3],
                         [-0.5 - 0.25, -4 + 0.2 * 0.5, 0.2 + (-4 - 7) * 0.25]])
    np.testing.assert_allclose(f, expected)


def test_lorenz_and_harmonic_fields():
    x = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(Lorenz().f(x), [[10 * (2 - 1), 1 * (28 - 3) - 2, 1 * 2 - 8 / 3 * 3]])
    np.testing.assert_allclose(Harmonic(omega=2.0).f(np.array([[1.0, 3.0]])), [[-6.0, 2.0]])


def test_output_is_the_first_component():
    x = np.arange(6.0).reshape(2, 3)
    np.testing.assert_array_equal(output(x), [0.0, 3.0])


@pytest.mark.parametrize("osc", [Rossler(), Lorenz(), Harmonic()])
def test_attractor_samples_are_seeded_bounded_and_spread(osc):
    a = attractor_samples(osc, 8, np.random.default_rng(3))
    b = attractor_samples(osc, 8, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(a)) and np.abs(a).max() < 60
    # unrelated phases: no two agents start close together
    gaps = np.linalg.norm(a[:, None] - a[None], axis=2)[np.triu_indices(8, 1)]
    assert gaps.min() > 1e-3


def test_bad_parameters_are_rejected():
    with pytest.raises(ScenarioError, match="omega"):
        Harmonic(omega=-1.0)
    with pytest.raises(ScenarioError, match="c"):
        Rossler(c=float("nan"))
