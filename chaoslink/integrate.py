"""Fixed-step classical Runge–Kutta (RK4) on a state that is an array or a tuple of arrays."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

State = Any  # an ndarray, or a (named) tuple of ndarrays


def tree_map(fn: Callable[..., np.ndarray], *trees: State) -> State:
    """Apply ``fn`` leaf-wise to arrays or to matching (named) tuples of arrays."""
    first = trees[0]
    if not isinstance(first, tuple):
        return fn(*trees)
    leaves = [fn(*parts) for parts in zip(*trees)]
    return type(first)(*leaves) if hasattr(first, "_fields") else tuple(leaves)


def rk4_step(f: Callable[[float, State], State], t: float, y: State, dt: float) -> State:
    """One RK4 step of ẏ = f(t, y) from t to t + dt (global error O(dt⁴))."""
    k1 = f(t, y)
    k2 = f(t + 0.5 * dt, tree_map(lambda a, k: a + (0.5 * dt) * k, y, k1))
    k3 = f(t + 0.5 * dt, tree_map(lambda a, k: a + (0.5 * dt) * k, y, k2))
    k4 = f(t + dt, tree_map(lambda a, k: a + dt * k, y, k3))
    return tree_map(lambda a, b1, b2, b3, b4: a + (dt / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4),
                    y, k1, k2, k3, k4)
