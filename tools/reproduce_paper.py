"""Regenerate the paper's figures as PNGs from fresh runs.

    python tools/reproduce_paper.py OUTDIR [--seeds 3] [--workers 2]

fig3-five-robots-snapshots.png   five robots, the wall, line-of-sight links (Fig. 3)
fig4-oscillators-sigma-rho.png   x1 of all oscillators, σ_1 vs true, ρ_1 (Fig. 4)
fig5-sync-closeups.png           initial sync, the two groups, the resync (Fig. 5)
fig7-three-ellipses.png          two snapshots of the three robots and the triangle (Fig. 7)
fig8-adjacency.png               Â_ij against the true A_ij for the three links (Fig. 8)
fig10-formation.png              formation distances with w = 0 and w = 0.1 (Fig. 10)
fig11-formation-sweep.png        E_d and E_φ against w, continuous and sampled (Fig. 11)
stability-map.png                the (ν, ξ) map with the paper's interval
sweep-w.csv                      the table behind fig. 11
"""

from __future__ import annotations

import argparse
import dataclasses
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from chaoslink import load, simulate  # noqa: E402
from chaoslink.plots import plot_stability_map  # noqa: E402
from chaoslink.stability import stability_map  # noqa: E402
from chaoslink.sweep import run_sweep, write_csv  # noqa: E402
from chaoslink.topology import three_node_adjacency  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COLOURS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _links(ax, p, gains):
    count = len(p)
    for i in range(count):
        for j in range(i + 1, count):
            clear = gains[i, j] > 0
            ax.plot(p[[i, j], 0], p[[i, j], 1], "-" if clear else ":",
                    color="tab:green" if clear else "tab:red", lw=0.8 if clear else 0.6)


def _obstacles(ax, sc):
    for poly in sc.obstacles.polygons:
        ax.fill(poly[:, 0], poly[:, 1], color="0.55")


def fig3(trace, sc, out):
    times = [100.0, 228.0, 420.0, 700.0]
    fig, axes = plt.subplots(1, 4, figsize=(18, 5))
    for ax, t in zip(axes, times):
        k = int(np.searchsorted(trace.t, t))
        _obstacles(ax, sc)
        ax.plot(trace.p[:k + 1, :, 0], trace.p[:k + 1, :, 1], lw=0.5, alpha=0.5)
        _links(ax, trace.p[k], trace.gains[k])
        for i in range(sc.n_agents):
            ax.plot(*trace.p[k, i], "o", color=COLOURS[i], ms=6)
        ax.plot(*trace.leader[k], "*", color="gold", ms=12, mec="k")
        centre = trace.leader[k]
        ax.set_xlim(centre[0] - 40, centre[0] + 40)
        ax.set_ylim(centre[1] - 40, centre[1] + 40)
        ax.set_aspect("equal")
        ax.set_title(f"t = {t:g}")
    fig.suptitle("five robots, the wall and their line-of-sight links (green clear, red "
                 "blocked); star: virtual leader")
    fig.tight_layout()
    fig.savefig(out / "fig3-five-robots-snapshots.png", dpi=100)
    plt.close(fig)


def fig4(trace, out):
    fig, (a, b, c) = plt.subplots(3, 1, figsize=(12, 9), sharex=True)
    a.plot(trace.t, trace.h, lw=0.4)
    a.set_ylabel("x1 of the five oscillators")
    b.plot(trace.t, trace.sigma[:, 0], "k", lw=1, label="σ_1 (estimate)")
    b.plot(trace.t, trace.sigma_true[:, 0], "r--", lw=1, label="1/Σ_j A_1j (true)")
    b.legend()
    b.set_ylabel("σ_1")
    rho = trace.rho[:, 0]
    c.plot(trace.t, np.where(np.abs(rho) < 4 * trace.sigma_true[:, 0].max(), rho, np.nan),
           lw=0.5)
    c.set_ylabel("ρ_1 = H(x_1)/r_1")
    c.set_xlabel("t")
    fig.tight_layout()
    fig.savefig(out / "fig4-oscillators-sigma-rho.png", dpi=100)
    plt.close(fig)


def fig5(trace, out):
    spans = [(0.0, 60.0, "initial synchronization"), (400.0, 440.0, "two groups, two orbits"),
             (690.0, 760.0, "resynchronization")]
    fig, axes = plt.subplots(3, 1, figsize=(12, 9))
    for ax, (lo, hi, title) in zip(axes, spans):
        sel = (trace.t >= lo) & (trace.t <= hi)
        for i in range(trace.h.shape[1]):
            ax.plot(trace.t[sel], trace.h[sel, i], lw=1, color=COLOURS[i], label=f"{i}")
        ax.set_title(title)
    axes[0].legend(ncol=5, fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig5-sync-closeups.png", dpi=100)
    plt.close(fig)


def fig7_8(trace, sc, out):
    fig, axes = plt.subplots(1, 2, figsize=(12, 6))
    for ax, t in zip(axes, [200.0, 1100.0]):
        k = int(np.searchsorted(trace.t, t))
        _obstacles(ax, sc)
        ax.plot(trace.p[:, :, 0], trace.p[:, :, 1], lw=0.3, color="0.7")
        _links(ax, trace.p[k], trace.gains[k])
        for i in range(3):
            ax.plot(*trace.p[k, i], "o", color=COLOURS[i], ms=8)
        ax.set_aspect("equal")
        ax.set_title(f"t = {t:g}")
    fig.tight_layout()
    fig.savefig(out / "fig7-three-ellipses.png", dpi=100)
    plt.close(fig)
    a_hat = three_node_adjacency(trace.sigma)
    fig, axes = plt.subplots(3, 1, figsize=(12, 8), sharex=True)
    for ax, (i, j) in zip(axes, [(0, 1), (0, 2), (1, 2)]):
        ax.plot(trace.t, trace.gains[:, i, j], "k", lw=1.2, label="true A")
        ax.plot(trace.t, a_hat[:, i, j], "r--", lw=0.9, label="estimate Â")
        ax.set_ylabel(f"A_{i + 1}{j + 1}")
        ax.set_ylim(-0.1 * trace.gains[:, i, j].max(), 1.3 * trace.gains[:, i, j].max())
    axes[0].legend()
    axes[-1].set_xlabel("t")
    fig.tight_layout()
    fig.savefig(out / "fig8-adjacency.png", dpi=100)
    plt.close(fig)


def fig10(out):
    sc = load("formation")
    fig, axes = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
    for col, w in enumerate((0.0, 0.1)):
        run = simulate(dataclasses.replace(sc, motion=dataclasses.replace(sc.motion, w=w)))
        for row, (i, j, d) in enumerate(sc.motion.desired):
            dist = np.linalg.norm(run.p[:, int(i)] - run.p[:, int(j)], axis=1)
            ax = axes[row, col]
            ax.plot(run.t, dist, "k", label="true")
            ax.plot(run.t, np.where(run.gains[:, int(i), int(j)] > 0,
                                    _estimated(run, int(i), int(j)), np.nan), "r--",
                    lw=0.8, label="estimated")
            ax.axhline(d, color="0.5", ls=":", label="desired")
            ax.set_ylabel(f"d_{int(i) + 1}{int(j) + 1}")
        axes[0, col].set_title(f"w = {w:g}")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig10-formation.png", dpi=100)
    plt.close(fig)


def _estimated(run, i, j):
    from chaoslink.topology import estimated_distances

    d_hat, linked = estimated_distances(three_node_adjacency(run.sigma), 2.0)
    return np.where(linked[:, i, j], d_hat[:, i, j], np.nan)


def fig11(out, seeds, workers):
    text = (ROOT / "chaoslink" / "scenarios" / "formation.toml").read_text()
    values = [round(0.1 * k, 1) for k in range(31)]
    rows = {}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for label, overrides in (("continuous", {}), ("sampled 0.1", {"exchange_period": 0.1})):
            rows[label] = run_sweep(text, "formation.toml", "w", values, range(1, seeds + 1),
                                    pool, overrides=overrides)
    write_csv([dict(r, coupling=label) for label, rs in rows.items() for r in rs],
              out / "sweep-w.csv")
    fig, axes = plt.subplots(2, 1, figsize=(10, 8), sharex=True)
    for metric, ax in zip(("E_d", "E_phi"), axes):
        for label, rs in rows.items():
            mean = [np.mean([r[metric] for r in rs if r["w"] == v]) for v in values]
            ax.semilogy(values, mean, "o-", ms=3, label=label)
        ax.set_ylabel(metric)
        ax.legend()
    axes[-1].set_xlabel("w")
    fig.suptitle(f"formation error against the gain w ({seeds} seeds)")
    fig.tight_layout()
    fig.savefig(out / "fig11-formation-sweep.png", dpi=100)
    plt.close(fig)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    five = load("five-robots")
    trace = simulate(five)
    fig3(trace, five, out)
    fig4(trace, out)
    fig5(trace, out)
    ellipses = load("three-ellipses")
    fig7_8(simulate(ellipses), ellipses, out)
    fig10(out)
    rows = fig11(out, args.seeds, args.workers)
    smap = stability_map(np.round(np.arange(0.1, 3.01, 0.1), 3),
                         np.round(np.arange(0.1, 7.01, 0.1), 3))
    plot_stability_map(smap, out / "stability-map.png")
    print(f"figures in {out}")
    for label, rs in rows.items():
        worst = max(rs, key=lambda r: r["E_d"])
        print(f"  {label:12s} E_d(w=0) = {np.mean([r['E_d'] for r in rs if r['w'] == 0.0]):.3g}, "
              f"E_d(w=0.1) = {np.mean([r['E_d'] for r in rs if r['w'] == 0.1]):.3g}, "
              f"largest E_d = {worst['E_d']:.3g} at w = {worst['w']:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
