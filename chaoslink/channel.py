"""Channel gains between platforms: path loss, line-of-sight blocking, shadowing.

Theory of operation
-------------------
What platform i receives is the physical superposition r_i = Σ_j A_ij H(x_j). The
gain of the link i–j is the path loss of the paper,

    A_ij = d_ij^−τ · (1 + β_ij)   if the segment i–j is clear of every obstacle
    A_ij = 0                       if an obstacle blocks it, or d_ij > range_max

with τ = 2 by default. β_ij is optional seeded shadowing/multipath: a relative
gain perturbation, the same for both directions (links are reciprocal), held
for ``noise_period`` and then redrawn. The paper writes β as an additive power
term; we scale it by the link's own gain so that it needs no absolute power
unit and can never make a blocked link (A = 0) transmit, and we clip
1 + β at 0 so that a gain is never negative.

Distances are floored at ``min_distance``: two platforms at the same point
would otherwise give an infinite gain (and a NaN downstream).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ScenarioError
from .geometry import Obstacles, segments_blocked


@dataclass(frozen=True)
class Channel:
    """Path-loss exponent τ, optional range cut-off and shadowing noise β."""

    tau: float = 2.0
    range_max: float = float("inf")
    noise_std: float = 0.0
    noise_period: float = 1.0
    min_distance: float = 1e-3

    def __post_init__(self) -> None:
        if not (np.isfinite(self.tau) and self.tau >= 0):
            raise ScenarioError(f"must be finite and >= 0, got {self.tau!r}", key="tau",
                                fix="use tau = 2 (free space); tau = 0 gives an unweighted graph")
        if not self.range_max > 0:
            raise ScenarioError(f"must be > 0, got {self.range_max!r}", key="range_max",
                                fix="omit it for no cut-off, or give the radio range")
        if not (np.isfinite(self.noise_std) and self.noise_std >= 0):
            raise ScenarioError(f"must be finite and >= 0, got {self.noise_std!r}",
                                key="noise_std", fix="use 0 for no shadowing, e.g. 0.05 for 5 %")
        if not (np.isfinite(self.noise_period) and self.noise_period > 0):
            raise ScenarioError(f"must be > 0, got {self.noise_period!r}", key="noise_period",
                                fix="give the time between shadowing redraws, e.g. 1.0")
        if not (np.isfinite(self.min_distance) and self.min_distance > 0):
            raise ScenarioError(f"must be > 0, got {self.min_distance!r}", key="min_distance",
                                fix="use a small positive distance such as 1e-3")


def path_loss(d: np.ndarray, tau: float) -> np.ndarray:
    """d^−τ; for τ = 2 computed as 1/(d·d), which is faster than pow and as exact."""
    return 1.0 / (d * d) if tau == 2.0 else d ** -tau


def pair_indices(n_agents: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i, j), i < j, of every unordered pair."""
    return np.triu_indices(n_agents, k=1)


def line_of_sight(positions: np.ndarray, obstacles: Obstacles) -> np.ndarray:
    """``(N, N)`` bool: the segment between i and j is clear (diagonal False)."""
    n_agents = len(positions)
    i, j = pair_indices(n_agents)
    clear = ~segments_blocked(positions[i], positions[j], obstacles)
    los = np.zeros((n_agents, n_agents), dtype=bool)
    los[i, j] = clear
    los[j, i] = clear
    return los


def draw_noise(rng: np.random.Generator, n_agents: int, channel: Channel) -> np.ndarray:
    """One draw of the symmetric relative perturbation β, shape ``(N, N)``."""
    beta = np.zeros((n_agents, n_agents))
    if channel.noise_std > 0:
        i, j = pair_indices(n_agents)
        draws = rng.normal(0.0, channel.noise_std, size=len(i))
        beta[i, j] = draws
        beta[j, i] = draws
    return beta


def gains(positions: np.ndarray, obstacles: Obstacles, channel: Channel,
          beta: np.ndarray | None = None) -> np.ndarray:
    """The weighted adjacency A (``(N, N)``, zero diagonal) for these positions."""
    diff = positions[:, None, :] - positions[None, :, :]
    d = np.maximum(np.sqrt(np.sum(diff * diff, axis=2)), channel.min_distance)
    a = path_loss(d, channel.tau)
    if beta is not None:
        a = a * np.maximum(1.0 + beta, 0.0)
    linked = line_of_sight(positions, obstacles) & (d <= channel.range_max)
    return np.where(linked, a, 0.0)


def received(a: np.ndarray, h: np.ndarray) -> np.ndarray:
    """r_i = Σ_j A_ij h_j."""
    return a @ h


def true_sigma(a: np.ndarray) -> np.ndarray:
    """1/Σ_j A_ij per agent; ``inf`` for an agent with no link."""
    k = a.sum(axis=-1)
    with np.errstate(divide="ignore"):
        return np.where(k > 0, 1.0 / k, np.inf)
