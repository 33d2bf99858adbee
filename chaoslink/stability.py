"""Stability of the synchronous state: the (ν, ξ) region from transverse Lyapunov exponents.

Theory of operation
-------------------
Linearize the adaptive network (DESIGN.md) about the synchronous solution x_i = s,
m_i = K_i M, n_i = K_i² N, with K_i = Σ_j A_ij and M = N (Ṅ = −νN + H(s)²). Write
A' = K⁻¹A and expand the perturbations on its eigenvectors. For an eigenvalue α
the mode (δx, ζ), ζ = (δm/K − δn/K²)/N scaled by γ, obeys

    δẋ = DF(s) δx − ξ Γ DH δx + Γ H(s) ζ / N
    ζ̇  = −ν ζ + ξ H(s) DH δx,                    ξ = γ (1 − α)

so its growth depends on (ν, ξ) only. The largest Lyapunov exponent λ(ν, ξ) of this
linear system along a chaotic orbit s(t) decides: λ < 0 means the mode decays. A
topology synchronizes when every ξ_k of K⁻¹A other than α = 1 lies where λ < 0.
ζ carries the estimator's mode: perturbing σ_i. Dropping it (ζ ≡ 0) gives the classic
master stability function of x-coupled Rössler oscillators,
δẋ = (DF − ξ Γ DH) δx, computed alongside for comparison.

A disconnected network has a second eigenvalue α = 1, i.e. a ξ = 0 mode: the
components are free to drift apart — ``classify`` reports each component on its own.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from .oscillators import Rossler
from .topology import components, xi


@njit(cache=True)
def _mode_field(a, b, c, nu, xi_, adaptive, state, out):
    s0, s1, s2, n_avg = state[0], state[1], state[2], state[3]
    v0, v1, v2, z = state[4], state[5], state[6], state[7]
    h = s0
    out[0] = -s1 - s2
    out[1] = s0 + a * s1
    out[2] = b + (s0 - c) * s2
    out[3] = -nu * n_avg + h * h
    # Jacobian of the Rössler field times v
    out[4] = -v1 - v2 - xi_ * v0 + (h * z / n_avg if adaptive else 0.0)
    out[5] = v0 + a * v1
    out[6] = s2 * v0 + (s0 - c) * v2
    out[7] = (-nu * z + xi_ * h * v0) if adaptive else 0.0


@njit(cache=True)
def transverse_exponent(nu: float, xi_: float, adaptive: bool, a: float = 0.2,
                        b: float = 0.2, c: float = 7.0, dt: float = 0.01,
                        transient: float = 200.0, span: float = 2000.0) -> float:
    """λ(ν, ξ): RK4 along the Rössler orbit, renormalizing the mode every step."""
    state = np.array([1.0, 1.0, 0.0, 1.0, 1e-3, 1e-3, 1e-3, 1e-3 if adaptive else 0.0])
    k1, k2, k3, k4, tmp = (np.empty(8), np.empty(8), np.empty(8), np.empty(8), np.empty(8))
    steps, skip = int(round((transient + span) / dt)), int(round(transient / dt))
    total = 0.0
    for step in range(steps):
        _mode_field(a, b, c, nu, xi_, adaptive, state, k1)
        for q in range(8):
            tmp[q] = state[q] + 0.5 * dt * k1[q]
        _mode_field(a, b, c, nu, xi_, adaptive, tmp, k2)
        for q in range(8):
            tmp[q] = state[q] + 0.5 * dt * k2[q]
        _mode_field(a, b, c, nu, xi_, adaptive, tmp, k3)
        for q in range(8):
            tmp[q] = state[q] + dt * k3[q]
        _mode_field(a, b, c, nu, xi_, adaptive, tmp, k4)
        for q in range(8):
            state[q] += dt / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
        norm = math.sqrt(state[4] ** 2 + state[5] ** 2 + state[6] ** 2 + state[7] ** 2)
        if step >= skip:
            total += math.log(norm)
        for q in range(4, 8):
            state[q] /= norm
    return total / span


@dataclass(frozen=True)
class StabilityMap:
    """λ on a (ν, ξ) grid: ``adaptive`` and ``classic`` are (len(nu), len(xi))."""

    nu: np.ndarray
    xi: np.ndarray
    adaptive: np.ndarray
    classic: np.ndarray
    span: float
    dt: float

    def interval(self, nu: float, which: str = "adaptive") -> tuple[float, float] | None:
        """The stable ξ interval at the grid's ν nearest to ``nu`` (grid resolution)."""
        row = int(np.argmin(np.abs(self.nu - nu)))
        lam = (self.adaptive if which == "adaptive" else self.classic)[row]
        return _negative_run(self.xi, lam)


def _negative_run(xs: np.ndarray, lam: np.ndarray) -> tuple[float, float] | None:
    neg = np.nonzero(lam < 0)[0]
    if not len(neg):
        return None
    best = max(np.split(neg, np.nonzero(np.diff(neg) > 1)[0] + 1), key=len)
    return float(xs[best[0]]), float(xs[best[-1]])


def cache_dir() -> Path:
    base = os.environ.get("CHAOSLINK_CACHE") or os.environ.get("XDG_CACHE_HOME") \
        or str(Path.home() / ".cache")
    path = Path(base) / "chaoslink"
    path.mkdir(parents=True, exist_ok=True)
    return path


def stability_map(nus: np.ndarray, xis: np.ndarray, *, osc: Rossler = Rossler(),
                  span: float = 1000.0, dt: float = 0.01, use_cache: bool = True,
                  progress=None) -> StabilityMap:
    """λ(ν, ξ) for the adaptive system and the classic MSF; cached by its inputs."""
    nus, xis = np.asarray(nus, float), np.asarray(xis, float)
    key = json.dumps({"nu": nus.round(9).tolist(), "xi": xis.round(9).tolist(), "span": span,
                      "dt": dt, "osc": [osc.a, osc.b, osc.c], "v": 1}, sort_keys=True)
    target = cache_dir() / f"stability-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"
    if use_cache and target.exists():
        data = np.load(target)
        return StabilityMap(data["nu"], data["xi"], data["adaptive"], data["classic"], span, dt)
    adaptive = np.empty((len(nus), len(xis)))
    classic = np.empty_like(adaptive)
    for r, nu in enumerate(nus):
        for k, x in enumerate(xis):
            adaptive[r, k] = transverse_exponent(nu, x, True, osc.a, osc.b, osc.c, dt,
                                                 200.0, span)
            classic[r, k] = transverse_exponent(nu, x, False, osc.a, osc.b, osc.c, dt,
                                                200.0, span)
        if progress is not None:
            progress(r + 1, len(nus))
    if use_cache:
        np.savez(target, nu=nus, xi=xis, adaptive=adaptive, classic=classic)
    return StabilityMap(nus, xis, adaptive, classic, span, dt)


def stable_interval(nu: float, *, osc: Rossler = Rossler(), step: float = 0.05,
                    tolerance: float = 1e-3, xi_max: float = 10.0, span: float = 2000.0,
                    adaptive: bool = True, use_cache: bool = True) -> tuple[float, float] | None:
    """The stable ξ interval at ``nu``: a scan every ``step``, then bisection of both
    ends to ``tolerance``; cached by its inputs."""
    key = json.dumps({"nu": nu, "osc": [osc.a, osc.b, osc.c], "step": step, "tol": tolerance,
                      "max": xi_max, "span": span, "adaptive": adaptive, "v": 1}, sort_keys=True)
    target = cache_dir() / f"interval-{hashlib.sha256(key.encode()).hexdigest()[:16]}.json"
    if use_cache and target.exists():
        stored = json.loads(target.read_text())
        return None if stored is None else (stored[0], stored[1])
    found = _scan_interval(nu, osc, step, tolerance, xi_max, span, adaptive)
    if use_cache:
        target.write_text(json.dumps(found))
    return found


def _scan_interval(nu, osc, step, tolerance, xi_max, span, adaptive):
    def lam(x: float) -> float:
        return transverse_exponent(nu, x, adaptive, osc.a, osc.b, osc.c, 0.01, 200.0, span)

    xs = np.arange(step, xi_max + 1e-9, step)
    values = np.array([lam(x) for x in xs])
    run = _negative_run(xs, values)
    if run is None:
        return None
    lo, hi = run
    return _bisect(lam, lo - step, lo, tolerance), _bisect(lam, hi + step, hi, tolerance)


def _bisect(lam, outside: float, inside: float, tolerance: float) -> float:
    while abs(inside - outside) > tolerance:
        middle = 0.5 * (inside + outside)
        if lam(middle) < 0:
            inside = middle
        else:
            outside = middle
    return inside


@dataclass(frozen=True)
class Verdict:
    """One connected component of a topology and where its ξ fall."""

    members: tuple[int, ...]
    xi: tuple[float, ...]
    stable: bool | None  # None for a lone agent (nothing to synchronize)


def classify(gains: np.ndarray, gamma: float, interval: tuple[float, float]) -> list[Verdict]:
    """Every connected component of ``gains``: its ξ and whether all lie in ``interval``."""
    labels = components(gains)
    out = []
    for g in range(labels.max() + 1):
        members = np.nonzero(labels == g)[0]
        if len(members) == 1:
            out.append(Verdict((int(members[0]),), (), None))
            continue
        values = xi(gains[np.ix_(members, members)], gamma)
        inside = bool(np.all((values >= interval[0]) & (values <= interval[1])))
        out.append(Verdict(tuple(int(m) for m in members), tuple(float(v) for v in values),
                           inside))
    return out


def network_xi(gains: np.ndarray, gamma: float) -> np.ndarray:
    """ξ of the whole network's K⁻¹A (a disconnected network shows ξ = 0)."""
    keep = gains.sum(axis=1) > 0
    return xi(gains[np.ix_(keep, keep)], gamma)
