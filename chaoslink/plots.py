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
