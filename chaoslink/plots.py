"""Static PNG plots of a run (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .channel import true_sigma
from .metrics import Samples, attractor_scale, group_error, timeline


def plot_run(samples: Samples, summary: dict, out: Path) -> Path:
    """σ against true σ per agent, the swarm's sync error, and the detected events."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = timeline(samples.t)
    count = samples.x.shape[1]
    fig, (ax_sigma, ax_sync) = plt.subplots(2, 1, figsize=(11, 7), sharex=True,
                                            gridspec_kw={"height_ratios": [2, 1]})
    truth = true_sigma(samples.gains)
    for i in range(count):
        line, = ax_sigma.semilogy(t, np.where(samples.sigma[:, i] > 0, samples.sigma[:, i],
                                              np.nan), lw=1, label=f"σ{i}")
        ax_sigma.semilogy(t, np.where(np.isfinite(truth[:, i]), truth[:, i], np.nan), "--",
                          lw=0.8, color=line.get_color())
    for event in summary["events"]:
        ax_sigma.axvline(event["t"], color="tab:red" if event["kind"] == "lost" else "tab:green",
                         lw=0.6, alpha=0.6)
    ax_sigma.set_ylabel("σ (solid) and 1/Σ_j A_ij (dashed)")
    ax_sigma.legend(ncol=min(count, 5), fontsize=8)
    error = group_error(samples.x, np.arange(count), attractor_scale(samples.x))
    ax_sync.semilogy(t, np.maximum(error, 1e-16), color="k", lw=0.8)
    ax_sync.axhline(1e-2, color="0.6", ls=":")
    ax_sync.set_ylabel("relative sync error")
    ax_sync.set_xlabel("sim_time")
    fig.suptitle(f"{summary['scenario']} · seed {summary['seed']} — red: link lost, "
                 f"green: link gained")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_stability_map(smap, out: Path) -> Path:
    """λ of the adaptive system over (ν, ξ), with the λ = 0 contours of it and of the
    classic MSF, and the paper's quoted interval at ν = 0.5."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 6))
    limit = float(np.nanmax(np.abs(smap.adaptive)))
    mesh = ax.pcolormesh(smap.xi, smap.nu, smap.adaptive, cmap="RdBu_r", vmin=-limit,
                         vmax=limit, shading="nearest")
    fig.colorbar(mesh, ax=ax, label="largest transverse Lyapunov exponent (adaptive)")
    ax.contour(smap.xi, smap.nu, smap.adaptive, levels=[0.0], colors="k", linewidths=2)
    ax.contour(smap.xi, smap.nu, smap.classic, levels=[0.0], colors="tab:green",
               linewidths=1.2, linestyles="--")
    ax.plot([0.7, 4.8], [0.5, 0.5], "y-", lw=3, label="paper: 0.7 <= ξ <= 4.8 at ν = 0.5")
    ax.plot([], [], "k-", lw=2, label="λ = 0, adaptive system (ours)")
    ax.plot([], [], "--", color="tab:green", label="λ = 0, classic MSF (no estimator mode)")
    ax.set_xlabel("ξ = γ(1 − α)")
    ax.set_ylabel("ν")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("stability of the synchronous state (Rössler a = b = 0.2, c = 7)")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
