"""The adaptive law each platform runs on its own: oscillator + σ estimator.

Theory of operation
-------------------
Agent i sees only its received signal r_i = Σ_j A_ij H(x_j). It runs

    ẋ_i = F(x_i) + γ Γ (σ_i r_i − H(x_i))
    ṁ_i = −ν m_i + r_i H(x_i)
    ṅ_i = −ν n_i + r_i²             σ_i = m_i / n_i

m and n are exponentially weighted (window 1/ν) averages of r·H and r², so σ_i is
the least-squares gain that makes σ_i r_i look like the agent's own output. When
every oscillator follows the same orbit x_s, r_i = (Σ_j A_ij) H(x_s), hence
σ_i → 1/Σ_j A_ij and the coupling term vanishes: the synchronous state is a
solution, and (for (ν, ξ) in the stability region) an attracting one.

Two degenerate cases a real swarm meets are guarded here, without changing the
law where it is well posed:

* **No neighbours** (r_i ≡ 0, every link blocked). σ = m/n is then 0/0 in the
  limit. With r = 0 both averages decay at the same rate ν, so their *ratio* is
  conserved exactly: σ is held by the law itself. We only (a) rescale m and n by
  a power of two when n would underflow, which keeps the ratio bit-exact, and
  (b) switch the coupling term off while r_i = 0: with no input, −γH(x) is a
  pure self-damping of x1 that pulls the Rössler oscillator onto its fixed point,
  and a silent oscillator would have no chaos to resynchronize with when the
  link comes back. Such an agent is reported *isolated*.
* **Negative σ.** From wide initial states ⟨rH⟩ can be negative for a while; a
  negative σ turns the coupling into anti-coupling and the network can lock into
  a state with σ < 0 that never synchronizes. A channel gain is never negative,
  so we clamp σ ≥ 0 (``clamp=True``): the coupling then degrades to self-damping
  until the correlation turns positive. The clamp alone does not make every wide
  start succeed — σ can still collapse to ≈ 0 while the damped oscillators die
  out — which is why scenarios also carry a prior on m/n: m0/n0 is the initial
  guess of σ and n0 its weight, forgotten at rate ν (see the README).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ScenarioError
from .oscillators import Oscillator, output

# When n falls below this (only with r ≡ 0 for ~900/ν time units), m and n are both
# multiplied by RESCALE, a power of two, so that σ = m/n is unchanged bit for bit.
N_FLOOR = 2.0 ** -664
RESCALE = 2.0 ** 332


@dataclass(frozen=True)
class Estimator:
    """Parameters of the adaptive law: coupling strength γ, forgetting rate ν."""

    gamma: float = 1.0
    nu: float = 0.5
    clamp: bool = True

    def __post_init__(self) -> None:
        if not (np.isfinite(self.gamma) and self.gamma >= 0):
            raise ScenarioError(f"must be finite and >= 0, got {self.gamma!r}", key="gamma",
                                fix="use gamma = 1 (the paper's value)")
        if not (np.isfinite(self.nu) and self.nu > 0):
            raise ScenarioError(f"must be finite and > 0, got {self.nu!r}", key="nu",
                                fix="use nu = 0.5; 1/nu is the averaging window and must be "
                                    "longer than an oscillator period's fraction and shorter "
                                    "than the time links take to change")


def sigma(m: np.ndarray, n: np.ndarray, est: Estimator) -> np.ndarray:
    """σ = m/n, clamped at 0 when ``est.clamp``."""
    s = m / n
    return np.maximum(s, 0.0) if est.clamp else s


def sigma_one(m: float, n: float, est: Estimator) -> float:
    """``sigma`` of one agent's (m, n), as Python floats: the same value bit for bit
    (an agent's period works on its one row, where NumPy's cost is in the call)."""
    if n == 0.0:  # NumPy's inf or NaN, not Python's ZeroDivisionError
        with np.errstate(divide="ignore", invalid="ignore"):
            return float(sigma(np.array([m]), np.array([n]), est)[0])
    s = m / n
    if est.clamp and s <= 0.0:  # maximum's: -0.0 gives 0.0, NaN stays NaN
        return 0.0
    return s


def isolated(r: np.ndarray) -> np.ndarray:
    """Agents that receive nothing at all (every link blocked or out of range)."""
    return r == 0.0


def rhs(osc: Oscillator, est: Estimator, x: np.ndarray, m: np.ndarray, n: np.ndarray,
        r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time derivatives (ẋ, ṁ, ṅ) for every agent; shapes (N, dim), (N,), (N,)."""
    h = output(x)
    coupling = np.where(isolated(r), 0.0, est.gamma * (sigma(m, n, est) * r - h))
    dx = osc.f(x)
    dx[:, 0] += coupling
    dm = -est.nu * m + r * h
    dn = -est.nu * n + r * r
    return dx, dm, dn


def renormalize(m: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rescale (m, n) where n would underflow; σ = m/n is preserved exactly."""
    low = n < N_FLOOR
    if not low.any():
        return m, n
    return np.where(low, m * RESCALE, m), np.where(low, n * RESCALE, n)
