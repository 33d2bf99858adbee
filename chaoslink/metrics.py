"""What a run achieved: synchronization, σ tracking, groups, events — the run summary.

Every number here is computed from the recorded samples only (times, oscillator
states, σ, ρ and the true gains), so reading a recording back reproduces the
summary exactly (``chaoslink inspect``).

Definitions (all errors are relative to the attractor's size S, the RMS distance
of the recorded states from their overall mean):

* sync error e(t) = sqrt(mean_i ||x_i − x̄||²) / S over all agents;
* ``sync_time``: the first sample from which e stays below ``SYNC_TOLERANCE`` for
  ``SYNC_HOLD`` time units;
* within-group error of a split: the time-RMS of each group's own sync error,
  the worst group; between-group error: the time-RMS of ||x̄_G − x̄_H|| / S for
  the closest pair of groups (two independent chaotic orbits give about √2);
* σ relative error |σ_i − 1/Σ_j A_ij| · Σ_j A_ij, pooled over agents and samples
  after ``sync_time``, outside ``SIGMA_SETTLE`` after every topology change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .channel import true_sigma
from .topology import (
    components,
    detect_events,
    estimated_distances,
    neighbour_changes,
    score_events,
    three_node_adjacency,
    topology_changes,
)

SYNC_TOLERANCE = 1e-2
SYNC_HOLD = 20.0
SIGMA_SETTLE = 30.0
SPLIT_SETTLE = 50.0


@dataclass(frozen=True)
class Samples:
    """The recorded signals a summary needs: t (T,), x (T, N, dim), sigma and rho
    (T, N), gains (T, N, N), positions p (T, N, 2)."""

    t: np.ndarray
    x: np.ndarray
    sigma: np.ndarray
    rho: np.ndarray
    gains: np.ndarray
    p: np.ndarray

    @classmethod
    def from_trace(cls, trace) -> Samples:
        """The signals of a :class:`chaoslink.simulate.Trace`."""
        return cls(trace.t, trace.x, trace.sigma, trace.rho, trace.gains, trace.p)


def timeline(t: np.ndarray) -> np.ndarray:
    """Times as the recording stores them (whole nanoseconds), so both sides agree."""
    return np.rint(np.asarray(t) * 1e9).astype(np.int64) / 1e9


def attractor_scale(x: np.ndarray) -> float:
    centred = x - x.reshape(-1, x.shape[-1]).mean(axis=0)
    return float(np.sqrt(np.mean(np.sum(centred * centred, axis=-1))))


def group_error(x: np.ndarray, members: list[int] | np.ndarray, scale: float) -> np.ndarray:
    """(T,) RMS distance of the members' states from their mean, relative to ``scale``."""
    xs = x[:, members]
    dev = xs - xs.mean(axis=1, keepdims=True)
    return np.sqrt(np.mean(np.sum(dev * dev, axis=-1), axis=1)) / scale


def sync_time(t: np.ndarray, error: np.ndarray, *, tolerance: float = SYNC_TOLERANCE,
              hold: float = SYNC_HOLD) -> float | None:
    """First time from which ``error`` stays below ``tolerance`` for ``hold`` units."""
    good = np.concatenate([[False], error < tolerance, [False]])
    edges = np.diff(good.astype(np.int8))
    for a, b in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
        if t[b - 1] - t[a] >= hold:
            return float(t[a])
    return None


def resync_time(t: np.ndarray, error: np.ndarray, after: float,
                tolerance: float = SYNC_TOLERANCE) -> float | None:
    """First time after ``after`` from which ``error`` stays below ``tolerance`` to the end."""
    bad = np.nonzero((t >= after) & (error >= tolerance))[0]
    if len(bad) == 0:
        return float(t[np.searchsorted(t, after)]) if after <= t[-1] else None
    return float(t[bad[-1] + 1]) if bad[-1] + 1 < len(t) else None


def settled_from(t: np.ndarray, error: np.ndarray, *, limit: float,
                 window: int) -> float | None:
    """First time from which every run of ``window`` samples has a median ``error``
    within ``limit`` to the end (None: never, or fewer than ``window`` samples).

    The median over a window, not each sample: an estimate like σ fluctuates sample to
    sample even in a steady swarm."""
    if len(error) < window:
        return None
    medians = np.median(np.lib.stride_tricks.sliding_window_view(error, window), axis=1)
    bad = np.nonzero(~(medians <= limit))[0]  # NaN counts as not settled
    if not bad.size:
        return float(t[0])
    return float(t[bad[-1] + 1]) if bad[-1] + 1 < len(medians) else None


def sigma_errors(s: Samples, changes: np.ndarray, start: float | None) -> np.ndarray:
    """(T, N) relative σ error, NaN where excluded (isolated, before ``start``, settling)."""
    truth = true_sigma(s.gains)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.abs(s.sigma - truth) / truth
    keep = np.isfinite(truth) & (s.t[:, None] >= (start if start is not None else s.t[0]))
    for c in changes:
        keep &= ~((s.t >= c) & (s.t < c + SIGMA_SETTLE))[:, None]
    return np.where(keep, rel, np.nan)


def splits(s: Samples) -> list[dict]:
    """Intervals where the link graph has several components, with group errors."""
    linked = (s.gains > 0).reshape(len(s.t), -1)
    starts = np.concatenate([[0], 1 + np.nonzero(np.any(linked[1:] != linked[:-1], axis=1))[0]])
    labels = [components(s.gains[k]) for k in starts]
    out, scale, count = [], attractor_scale(s.x), len(s.t)
    k = 0
    while k < len(starts):
        j = k
        while j + 1 < len(starts) and np.array_equal(labels[j + 1], labels[k]):
            j += 1
        groups = [np.nonzero(labels[k] == g)[0] for g in range(labels[k].max() + 1)]
        if len(groups) > 1:
            last = starts[j + 1] - 1 if j + 1 < len(starts) else count - 1
            out.append(_split_entry(s, starts[k], last, groups, scale))
        k = j + 1
    return out


def _split_entry(s: Samples, k: int, j: int, groups: list[np.ndarray], scale: float) -> dict:
    t0, t1 = float(s.t[k]), float(s.t[j])
    sel = (s.t >= t0 + SPLIT_SETTLE) & (s.t <= t1)
    entry: dict = {"start": t0, "end": t1, "groups": [g.tolist() for g in groups],
                   "within_group_error": None, "between_group_error": None}
    if not sel.any():
        return entry
    multi = [g for g in groups if len(g) > 1]
    if multi:
        entry["within_group_error"] = max(
            float(np.sqrt(np.mean(group_error(s.x[sel], g, scale) ** 2))) for g in multi)
    means = [s.x[sel][:, g].mean(axis=1) for g in groups]
    between = [float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1))) / scale)
               for i, a in enumerate(means) for b in means[i + 1:]]
    entry["between_group_error"] = min(between)
    return entry


def _round(value: float | None, digits: int = 9) -> float | None:
    return None if value is None else round(float(value), digits)


def summarize(s: Samples, scenario) -> dict:
    """The scientific part of ``summary.json`` (the run's identity is added by the caller)."""
    detector = scenario.detector
    t = timeline(s.t)
    s = Samples(t, s.x, s.sigma, s.rho, s.gains, s.p)
    scale = attractor_scale(s.x)
    error = group_error(s.x, np.arange(s.x.shape[1]), scale)
    t_sync = sync_time(t, error)
    flips = topology_changes(t, s.gains)
    rel = sigma_errors(s, flips, t_sync)
    per_agent = [_nanmedian(rel[:, i]) for i in range(rel.shape[1])]
    neighbours = (s.gains > 0).sum(axis=-1)
    truth = neighbour_changes(t, neighbours)
    events = detect_events(t, s.sigma, s.rho, detector)
    score = score_events(events, truth, s.x.shape[1])
    extra: dict = {}
    if scenario.identification is not None and s.x.shape[1] == 3:
        extra.update(identification(s, flips, t_sync, scenario))
    if getattr(scenario.motion, "kind", None) == "formation":
        from .formation import errors

        e_d, e_phi = errors(t, s.p, scenario.motion)
        extra.update({"E_d": _round(e_d, 12), "E_phi": _round(e_phi, 12)})
    return {
        "n_agents": int(s.x.shape[1]),
        "sync_time": _round(t_sync),
        "resync_time": _round(resync_time(t, error, float(flips[-1]))) if len(flips) else None,
        "final_sync_error": _round(float(error[-1]), 12),
        "sigma_rel_error_median": _round(_nanmedian(rel), 12),
        "sigma_rel_error_median_per_agent": [_round(v, 12) for v in per_agent],
        "topology_changes": [_round(v) for v in flips],
        "neighbour_changes": [{"t": _round(c.t), "agent": c.agent, "kind": c.kind} for c in truth],
        "splits": splits(s),
        "events": [e.as_dict() for e in events],
        "event_precision": _round(score.precision),
        "event_recall": _round(score.recall),
        "event_median_delay": _round(score.median_delay),
        "event_scorable_changes": score.scorable,
        "event_false": score.false_events,
        "event_false_max_per_agent": score.max_false_per_agent,
        "isolated_samples": int(np.sum(s.rho == 0.0)),
        **extra,
    }


IDENT_SETTLE = 40.0
IDENT_TOLERANCE = 0.02


def identification(s: Samples, flips: np.ndarray, start: float | None, scenario) -> dict:
    """How well the three-node reconstruction Â tracks the true gains, link by link.

    Errors are pooled after ``sync_time`` outside ``IDENT_SETTLE`` after every
    line-of-sight switch; the *lag* of a switch is how long the switched link takes
    to be right again (|Â/A − 1| < 2 %, or reported blocked when it is) and stay
    right for 10 units.
    """
    a_hat = three_node_adjacency(s.sigma)
    _, linked = estimated_distances(a_hat, scenario.channel.tau,
                                    scenario.identification.blocked_fraction)
    keep = s.t >= (start if start is not None else s.t[0])
    for c in flips:
        keep &= ~((s.t >= c) & (s.t < c + IDENT_SETTLE))
    medians, p95, blocked_ok, pooled = {}, {}, {}, []
    for i, j in ((0, 1), (0, 2), (1, 2)):
        key = f"{i}-{j}"
        true = s.gains[:, i, j]
        on = keep & (true > 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = np.abs(a_hat[:, i, j] / np.where(true > 0, true, 1.0) - 1.0)
        values = rel[on & np.isfinite(rel)]
        medians[key] = _round(float(np.median(values)), 12) if values.size else None
        p95[key] = _round(float(np.percentile(values, 95)), 12) if values.size else None
        pooled.append(values)
        off = keep & (true == 0)
        blocked_ok[key] = _round(float(np.mean(~linked[off, i, j])), 6) if off.any() else None
    lags = [_switch_lag(s, a_hat, linked, c) for c in flips]
    lags = [v for v in lags if v is not None]
    all_values = np.concatenate(pooled) if pooled else np.zeros(0)
    return {
        "ahat_rel_error_median": _round(float(np.median(all_values)), 12) if all_values.size
        else None,
        "ahat_rel_error_median_per_link": medians,
        "ahat_rel_error_p95_per_link": p95,
        "ahat_blocked_reported_fraction": blocked_ok,
        "ahat_switch_lag_median": _round(float(np.median(lags))) if lags else None,
        "ahat_switch_lag_max": _round(float(np.max(lags))) if lags else None,
        "ahat_switches": len(flips),
    }


def _switch_lag(s: Samples, a_hat: np.ndarray, linked: np.ndarray, c: float) -> float | None:
    k = int(np.searchsorted(s.t, c))
    if k == 0 or k >= len(s.t):
        return None
    changed = [(i, j) for i, j in ((0, 1), (0, 2), (1, 2))
               if (s.gains[k, i, j] > 0) != (s.gains[k - 1, i, j] > 0)]
    hold = max(1, int(round(10.0 / float(s.t[1] - s.t[0]))))
    worst = 0.0
    for i, j in changed:
        true = s.gains[k:, i, j]
        if true[0] > 0:
            with np.errstate(invalid="ignore", divide="ignore"):
                good = np.abs(a_hat[k:, i, j] / np.where(true > 0, true, 1.0) - 1) < IDENT_TOLERANCE
        else:
            good = ~linked[k:, i, j]
        good &= (true > 0) == (true[0] > 0)
        run = np.convolve(good.astype(int), np.ones(hold, dtype=int), "valid")
        hits = np.nonzero(run == hold)[0]
        if not len(hits):
            return None
        worst = max(worst, float(s.t[k + hits[0]] - c))
    return worst


def _nanmedian(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else None
