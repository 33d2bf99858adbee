"""The oscillator each platform carries: its vector field F, output H and coupling Γ.

Every oscillator is vectorized over agents: ``x`` has shape ``(n_agents, dim)``.
The output is H(x) = x1 for all three (the paper's choice) and the coupling
direction Γ is the first axis, so the coupled field is F(x) + γΓ(σr − H(x)).

- ``Rossler``: the paper's chaotic oscillator (a = b = 0.2, c = 7).
- ``Lorenz``: a second chaotic oscillator (σ = 10, ρ = 28, β = 8/3).
- ``Harmonic``: a periodic (linear) oscillator of angular frequency ω, the
  control case of the paper's Section 6: it has no preferred amplitude, so the
  adaptive law cannot tell a wrong σ from a different amplitude.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .errors import ScenarioError

ROSSLER, LORENZ, HARMONIC = 0, 1, 2


def _positive(name: str, value: float) -> None:
    if not (np.isfinite(value) and value > 0):
        raise ScenarioError(f"must be a positive finite number, got {value!r}", key=name,
                            fix=f"set {name} > 0")


def _finite(name: str, value: float) -> None:
    if not np.isfinite(value):
        raise ScenarioError(f"must be a finite number, got {value!r}", key=name,
                            fix=f"set {name} to a finite number")


@dataclass(frozen=True)
class Rossler:
    """ẋ1 = −x2 − x3,  ẋ2 = x1 + a x2,  ẋ3 = b + (x1 − c) x3."""

    a: float = 0.2
    b: float = 0.2
    c: float = 7.0

    kind: ClassVar[int] = ROSSLER
    name: ClassVar[str] = "rossler"
    dim: ClassVar[int] = 3

    def __post_init__(self) -> None:
        for key in ("a", "b", "c"):
            _finite(key, getattr(self, key))

    def f(self, x: np.ndarray) -> np.ndarray:
        out = np.empty_like(x)
        out[:, 0] = -x[:, 1] - x[:, 2]
        out[:, 1] = x[:, 0] + self.a * x[:, 1]
        out[:, 2] = self.b + (x[:, 0] - self.c) * x[:, 2]
        return out

    def params(self) -> np.ndarray:
        return np.array([self.a, self.b, self.c])

    def reference_state(self) -> np.ndarray:
        return np.array([1.0, 1.0, 0.0])

    def sample_box(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-8.0, -8.0, 0.0]), np.array([8.0, 8.0, 1.0])


@dataclass(frozen=True)
class Lorenz:
    """ẋ1 = s (x2 − x1),  ẋ2 = x1 (ρ − x3) − x2,  ẋ3 = x1 x2 − β x3."""

    s: float = 10.0
    rho: float = 28.0
    beta: float = 8.0 / 3.0

    kind: ClassVar[int] = LORENZ
    name: ClassVar[str] = "lorenz"
    dim: ClassVar[int] = 3

    def __post_init__(self) -> None:
        for key in ("s", "rho", "beta"):
            _finite(key, getattr(self, key))

    def f(self, x: np.ndarray) -> np.ndarray:
        out = np.empty_like(x)
        out[:, 0] = self.s * (x[:, 1] - x[:, 0])
        out[:, 1] = x[:, 0] * (self.rho - x[:, 2]) - x[:, 1]
        out[:, 2] = x[:, 0] * x[:, 1] - self.beta * x[:, 2]
        return out

    def params(self) -> np.ndarray:
        return np.array([self.s, self.rho, self.beta])

    def reference_state(self) -> np.ndarray:
        return np.array([1.0, 1.0, 20.0])

    def sample_box(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-15.0, -20.0, 5.0]), np.array([15.0, 20.0, 40.0])


@dataclass(frozen=True)
class Harmonic:
    """ẋ1 = −ω x2,  ẋ2 = ω x1: a neutral periodic orbit of any amplitude."""

    omega: float = 1.0

    kind: ClassVar[int] = HARMONIC
    name: ClassVar[str] = "harmonic"
    dim: ClassVar[int] = 2

    def __post_init__(self) -> None:
        _positive("omega", self.omega)

    def f(self, x: np.ndarray) -> np.ndarray:
        out = np.empty_like(x)
        out[:, 0] = -self.omega * x[:, 1]
        out[:, 1] = self.omega * x[:, 0]
        return out

    def params(self) -> np.ndarray:
        return np.array([self.omega, 0.0, 0.0])

    def reference_state(self) -> np.ndarray:
        return np.array([5.0, 0.0])

    def sample_box(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-8.0, -8.0]), np.array([8.0, 8.0])


Oscillator = Rossler | Lorenz | Harmonic
OSCILLATORS: dict[str, type] = {cls.name: cls for cls in (Rossler, Lorenz, Harmonic)}


def output(x: np.ndarray) -> np.ndarray:
    """H(x) = x1 for every agent: shape ``(n_agents,)``."""
    return x[:, 0]


def attractor_samples(osc: Oscillator, count: int, rng: np.random.Generator, *,
                      transient: float = 60.0, dt: float = 0.04) -> np.ndarray:
    """``count`` states on the attractor at unrelated phases.

    Each agent starts at a random point of the oscillator's ``sample_box`` and runs
    uncoupled for ``transient`` time units (fixed-step RK4), as independently
    switched-on oscillators would: these are "wide" initial states.
    """
    low, high = osc.sample_box()
    x = rng.uniform(low, high, size=(count, osc.dim))
    half = 0.5 * dt
    for _ in range(int(round(transient / dt))):
        k1 = osc.f(x)
        k2 = osc.f(x + half * k1)
        k3 = osc.f(x + half * k2)
        k4 = osc.f(x + dt * k3)
        x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x
