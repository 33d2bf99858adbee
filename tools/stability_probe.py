"""A first look at stability, behind the design of the five-robots scenario.

    python tools/stability_probe.py

1. The largest transverse Lyapunov exponent λ(ξ) at ν = 0.5 of the linearized
   adaptive system (the oscillator perturbation and the estimator's mode) and of the
   classic x-coupled Rössler master stability function, on the attractor.
2. ξ = γ(1 − α) of candidate formations (line abreast vs the regular pentagon).
3. ξ of every topology along the default five-robots run.
4. Sensitive dependence: two decoupled groups started 1e-6 apart, Rössler vs harmonic.

The full (ν, ξ) stability map, with its resolution and method, comes with the
identification work; this probe fixes the numbers the README's design notes quote.

Linearization (per eigenmode α of K⁻¹A, ξ = γ(1 − α)): with δσ carried by
ζ = (δm − δn)/N,
    δẋ = DF δx − ξ Γ DH δx + Γ H ζ / N,    ζ̇ = −ν ζ + ξ H DH δx,    Ṅ = −ν N + H².
"""

from __future__ import annotations


import numpy as np

from chaoslink import Channel, Obstacles, Scenario, load, simulate
from chaoslink.metrics import attractor_scale
from chaoslink.oscillators import OSCILLATORS
from chaoslink.scenario import Agents
from chaoslink.topology import components, link_pattern_changes, xi


def transverse_exponent(nu: float, xi_: float, adaptive: bool, *, a: float = 0.2,
                        b: float = 0.2, c: float = 7.0, dt: float = 0.01,
                        transient: float = 200.0, span: float = 2000.0) -> float:
    """Largest Lyapunov exponent of the mode equations along a Rössler orbit (RK4)."""
    def field(state: np.ndarray) -> np.ndarray:
        s, n_avg, v = state[:3], state[3], state[4:]
        h = s[0]
        jac = np.array([[0.0, -1.0, -1.0], [1.0, a, 0.0], [s[2], 0.0, s[0] - c]])
        dv = np.empty(4)
        dv[:3] = jac @ v[:3]
        dv[0] += -xi_ * v[0] + (h * v[3] / n_avg if adaptive else 0.0)
        dv[3] = (-nu * v[3] + xi_ * h * v[0]) if adaptive else 0.0
        ds = [-s[1] - s[2], s[0] + a * s[1], b + (s[0] - c) * s[2]]
        return np.concatenate([ds, [-nu * n_avg + h * h], dv])

    state = np.concatenate([[1.0, 1.0, 0.0, 1.0], [1e-3, 1e-3, 1e-3, 1e-3 if adaptive else 0]])
    total, steps, skip = 0.0, int((transient + span) / dt), int(transient / dt)
    for k in range(steps):
        k1 = field(state)
        k2 = field(state + 0.5 * dt * k1)
        k3 = field(state + 0.5 * dt * k2)
        k4 = field(state + dt * k3)
        state = state + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        norm = np.linalg.norm(state[4:])
        if k >= skip:
            total += np.log(norm)
        state[4:] /= norm
    return total / span


def formation_gains(slots: list[tuple[float, float]]) -> np.ndarray:
    p = np.array(slots, dtype=float)
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    np.fill_diagonal(d, np.inf)
    return d ** -2.0


def main() -> int:
    print("1. transverse Lyapunov exponent at nu = 0.5 (span 2000, dt 0.01)")
    print("     xi    adaptive   classic MSF")
    for value in (0.2, 0.35, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0, 4.0, 4.8, 5.1, 5.5):
        print(f"  {value:5.2f}   {transverse_exponent(0.5, value, True):+8.4f}   "
              f"{transverse_exponent(0.5, value, False):+8.4f}")

    print("\n2. xi / gamma of formations (A = d^-2)")
    pentagon = [(8 * np.cos(t), 8 * np.sin(t)) for t in np.deg2rad(18 + 72 * np.arange(5))]
    line = [(0.0, n) for n in (-12.0, -6.0, 6.0, 12.0, 18.0)]
    for name, slots in (("regular pentagon", pentagon), ("line abreast", line)):
        print(f"  {name:18s} {np.round(np.sort(xi(formation_gains(slots), 1.0)), 3)}")

    sc = load("five-robots")
    trace = simulate(sc)
    print(f"\n3. xi along the default five-robots run (gamma = {sc.estimator.gamma})")
    for k in link_pattern_changes(trace.gains):
        t = trace.t[k]
        labels = components(trace.gains[k])
        parts = []
        for g in range(labels.max() + 1):
            members = np.nonzero(labels == g)[0]
            sub = trace.gains[k][np.ix_(members, members)]
            parts.append(f"{members.tolist()}: "
                         + (str(np.round(xi(sub, sc.estimator.gamma), 2).tolist())
                            if len(members) > 1 else "isolated"))
        print(f"  t = {t:6.1f}  " + "   ".join(parts))

    print("\n4. two decoupled triangles started 1e-6 apart (400 units)")
    tri = np.array([[0.0, 0.0], [6.0, 0.0], [3.0, 5.0]])
    positions = np.vstack([tri, tri + [500.0, 0.0]])
    for name in ("rossler", "harmonic"):
        osc = OSCILLATORS[name]()
        x0 = osc.reference_state() + np.random.default_rng(0).normal(0, 1e-6, (6, osc.dim))
        x0[:3] = osc.reference_state()
        agents = Agents(positions=tuple(map(tuple, positions)), x0=tuple(map(tuple, x0)),
                        m0=1.0 / (2 / 36 + 1 / 34), n0=1.0)
        run = simulate(Scenario(name="two-groups", agents=agents, duration=400.0,
                                oscillator=osc, channel=Channel(range_max=50.0),
                                obstacles=Obstacles()))
        gap = np.linalg.norm(run.x[:, :3].mean(1) - run.x[:, 3:].mean(1), axis=1)
        gap /= attractor_scale(run.x)
        late = np.sqrt(np.mean(gap[run.t > 300] ** 2))
        print(f"  {name:9s} between-group error at t = 0: {gap[0]:.1e}, "
              f"RMS over t > 300: {late:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
