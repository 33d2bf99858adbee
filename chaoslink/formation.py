"""Decentralized formation control on estimated distances (paper Sec. 7).

Three platforms move on tracks parallel to z at fixed y:

    ż_i = v_i + b_i(t),    v̇_i = ε_i u_i,    b_i(t) = c_i + (c_i/2) sin(ω_i t + θ_i)
    u_i = w Σ_{j≠i} [ d̂_ij sin φ_ij − d^d_ij sin φ^d_ij ]

b_i is the drag of the medium (it pushes the platforms apart), ε_i = 0 for the
leader and 1 for the followers. Bearings are measured exactly; distances come only
from the adaptive estimates: every agent broadcasts σ_i, so each can form
Â_ij = (1/σ_i + 1/σ_j − 1/σ_k)/2 and d̂_ij = Â_ij^(−1/τ) (A = d^−τ; the paper
prints d̂ = Â^τ, a typo). A link whose Â is blocked contributes nothing.

**The bearing** φ_ij is the angle of the segment i→j from the y axis, measured
toward +z, folded into (−π/2, π/2): φ_ij = atan2(z_j − z_i, |y_j − y_i|). Then
d_ij sin φ_ij = z_j − z_i for every pair, so with d̂ ≈ d the law is
u_i = w Σ_j (z_j − z_i): each follower is pulled toward its neighbours along z —
the consensus direction, which is what makes the law stabilizing. With the other
sign (or with φ measured from j to i) the same w pushes the platforms apart.

Metrics (the paper's, over t in [100, 200]):
    E_d = (1/100)(1/P) ∫ Σ_{i<j} |d_ij − d^d_ij| / d^d_ij dt
    E_φ = (1/100)(1/P) ∫ Σ_{i<j} |φ_ij − φ^d_ij| dt,     P = N(N−1)/2
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ScenarioError


@dataclass(frozen=True)
class Formation:
    """Gain, leader, desired distances/bearings and drag of the formation law."""

    w: float = 0.1
    leader: int = 1
    desired: tuple[tuple[float, float, float], ...] = ((0, 1, 50.0), (0, 2, 100.0),
                                                      (2, 1, 50.0))
    bearing_deg: float = 0.0
    drift_c: tuple[float, ...] = (0.175, 0.575, 0.375)
    drift_omega: tuple[float, ...] = (0.1256, 0.1675, 0.2094)
    drift_theta: tuple[float, ...] = (0.0, 0.0, 0.0)
    window: tuple[float, float] = (100.0, 200.0)
    kind: str = field(default="formation", init=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.w) and self.w >= 0):
            raise ScenarioError(f"must be >= 0, got {self.w!r}", key="w",
                                fix="the control gain, e.g. w = 0.1 (0 switches control off)")
        n = len(self.drift_c)
        if len(self.drift_omega) != n or len(self.drift_theta) != n:
            raise ScenarioError("drift_c, drift_omega and drift_theta need one value per agent",
                                key="drift_c", fix="give three lists of the same length")
        if not 0 <= self.leader < n:
            raise ScenarioError(f"leader {self.leader} is not an agent index", key="leader",
                                fix=f"use 0..{n - 1}")
        for i, j, d in self.desired:
            if not (0 <= i < n and 0 <= j < n and i != j and d > 0):
                raise ScenarioError(f"bad desired entry {(i, j, d)}", key="desired",
                                    fix="list [i, j, distance] with agent indices and d > 0")
        if not self.window[0] < self.window[1]:
            raise ScenarioError("the metric window must be increasing", key="window",
                                fix="e.g. window = [100, 200]")

    @property
    def n_agents(self) -> int:
        return len(self.drift_c)

    def desired_matrix(self) -> np.ndarray:
        """(N, N) symmetric desired distances (0 where none is given)."""
        d = np.zeros((self.n_agents, self.n_agents))
        for i, j, dist in self.desired:
            d[int(i), int(j)] = d[int(j), int(i)] = dist
        return d

    def epsilon(self) -> np.ndarray:
        eps = np.ones(self.n_agents)
        eps[self.leader] = 0.0
        return eps

    def params(self) -> np.ndarray:
        """(N, 3) drag parameters: c, ω, θ."""
        return np.stack([self.drift_c, self.drift_omega, self.drift_theta], axis=1)


def drag(t: float, formation: Formation) -> np.ndarray:
    """b_i(t) for every agent, shape (N,)."""
    c, omega, theta = formation.params().T
    return c + 0.5 * c * np.sin(omega * t + theta)


def bearings(p: np.ndarray) -> np.ndarray:
    """(N, N) φ_ij = atan2(z_j − z_i, |y_j − y_i|) (see the module docstring)."""
    dz = p[None, :, 1] - p[:, None, 1]
    dy = np.abs(p[None, :, 0] - p[:, None, 0])
    return np.arctan2(dz, dy)


def control(p: np.ndarray, d_hat: np.ndarray, linked: np.ndarray, formation: Formation) -> np.ndarray:
    """u_i for every agent (N,): estimated distances ``d_hat`` where ``linked``."""
    return control_from_bearings(bearings(p), d_hat, linked, formation)


def control_from_bearings(phi: np.ndarray, d_hat: np.ndarray, linked: np.ndarray,
                          formation: Formation) -> np.ndarray:
    """The law from measured bearings φ (N, N) — what an agent has in the swarm."""
    desired = formation.desired_matrix()
    phi_d = math.radians(formation.bearing_deg)
    term = np.where(linked, d_hat * np.sin(phi), 0.0) - np.where(desired > 0,
                                                                 desired * math.sin(phi_d), 0.0)
    np.fill_diagonal(term, 0.0)
    return formation.w * term.sum(axis=1)


def errors(t: np.ndarray, p: np.ndarray, formation: Formation) -> tuple[float, float]:
    """E_d and E_φ over ``formation.window`` (trapezoidal rule on the recorded samples)."""
    lo, hi = formation.window
    sel = (t >= lo - 1e-9) & (t <= hi + 1e-9)
    desired = formation.desired_matrix()
    i, j = np.nonzero(np.triu(desired > 0, k=1))
    d = np.linalg.norm(p[sel][:, i] - p[sel][:, j], axis=2)
    phi = np.stack([bearings(q)[i, j] for q in p[sel]])
    pairs = len(i)
    span = hi - lo
    e_d = np.trapezoid(np.sum(np.abs(d - desired[i, j]) / desired[i, j], axis=1), t[sel])
    e_phi = np.trapezoid(np.sum(np.abs(phi - math.radians(formation.bearing_deg)), axis=1), t[sel])
    return float(e_d / span / pairs), float(e_phi / span / pairs)
