from __future__ import annotations

import numpy as np
import pytest

from chaoslink import load, simulate


@pytest.fixture(autouse=True)
def _strict_floats():
    """Silent NaN, overflow or division by zero is a bug: make it raise in tests."""
    with np.errstate(all="raise", under="ignore"):
        yield


@pytest.fixture(scope="session")
def five_robots_trace():
    """The default five-robots run (compiled kernel), shared by the tests that read it."""
    return simulate(load("five-robots"))
