"""Topology from σ: link events, clusters of synchronized agents, and their scoring.

Theory of operation (the event detector)
----------------------------------------
Agent i sees only its own σ_i and ρ_i = H(x_i)/r_i, sampled every
``record_interval``. Once the swarm is synchronized, σ_i = ρ_i = 1/Σ_j A_ij, so a
change of the agent's own links shows in two ways:

* **a discontinuity of ρ.** r_i jumps the instant a gain A_ij appears or
  vanishes, while H(x_i) is continuous; log|ρ| therefore jumps between two
  samples, whereas everything else that moves ρ (a neighbour drifting off the
  synchronous orbit) moves it continuously. The *jump test* looks for one
  large increment of log|ρ| with quiet increments before it, no spike back
  after it, and the new level held for ``jump_samples`` samples.
* **a level shift of σ.** σ is the ν-window least-squares gain between r_i and
  H(x_i): it rises when links are lost (less received power for the same
  correlation) and drops when links are gained — also when the new neighbour is
  not yet synchronized, because uncorrelated power adds to ⟨r²⟩ but not to ⟨rH⟩.
  The *level test* compares the running median of log σ with a baseline taken
  while the agent was synchronized.

A jump gives the time; the sign of σ's move over the next ``jump_confirm``
time units gives the kind (lost/gained), because right after a reconnection to
a neighbour on a different orbit the sign of the jump itself is random. While
desynchronized, σ wanders; to keep that from raising events, a new event is
accepted only once σ has settled after the previous one, and an event of the
opposite kind soon after an event only while the agent is synchronized (that is
σ overshooting and coming back, not a new link).

The detector is a per-agent state machine fed one sample at a time
(:class:`EventDetector`), so the distributed agent runs exactly what the
in-process summary runs (:func:`detect_events` pushes a whole trace through it).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from statistics import median
from typing import NamedTuple

import numpy as np

from .errors import ScenarioError

LOST, GAINED = "lost", "gained"


@dataclass(frozen=True)
class Detector:
    """Parameters of the event detector (times in simulation units, levels in log σ).

    ``sync_*``: the agent counts as synchronized while the median of |log|ρ| − log σ|
    over ``sync_window`` is below ``sync_tolerance``; ``settled_*``: a baseline is
    only taken (and a settled shift only reported) after ``settled_time`` below the
    tighter ``settled_tolerance`` with σ steady (range under ``settle_range`` over
    ``settle_window``). ``jump_*``: the discontinuity test on log|ρ|. ``large_*``: a
    shift of the running median of log σ beyond ``large_threshold`` held for
    ``large_confirm``, reported even while desynchronized.
    """

    level_window: float = 2.0
    sync_window: float = 3.0
    sync_tolerance: float = 0.03
    settled_tolerance: float = 0.005
    settled_time: float = 10.0
    settle_window: float = 3.0
    settle_range: float = 0.05
    level_threshold: float = 0.12
    large_threshold: float = 0.25
    large_confirm: float = 3.0
    jump_threshold: float = 0.1
    jump_samples: int = 5
    warmup: float = 10.0
    refractory: float = 2.0
    opposite_block: float = 40.0

    def __post_init__(self) -> None:
        for key, value in vars(self).items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value <= 0:
                raise ScenarioError(f"must be a positive number, got {value!r}", key=key,
                                    fix="see the README's detector table for sensible values")
        if not isinstance(self.jump_samples, int):
            raise ScenarioError("must be an integer", key="jump_samples", fix="e.g. 5")

    def windows(self, dt: float) -> dict[str, int]:
        """Window lengths in samples for a sampling interval ``dt``."""
        n = lambda span, low=1: max(low, round(span / dt))
        return {"level": n(self.level_window), "sync": n(self.sync_window),
                "settle": n(self.settle_window, 2), "large": n(self.large_confirm),
                "tight": n(self.settled_time), "warm": n(self.warmup),
                "jump": self.jump_samples}


@dataclass(frozen=True)
class Event:
    """A detected link event: ``t`` is when it was emitted, ``t_change`` the estimate
    of when the link changed."""

    t: float
    agent: int
    kind: str
    t_change: float

    def as_dict(self) -> dict:
        return {"t": round(self.t, 9), "agent": self.agent, "kind": self.kind,
                "t_change": round(self.t_change, 9)}


class Features(NamedTuple):
    """Per-sample inputs of the state machine, all (M,) arrays."""

    level: np.ndarray    # running median of log σ
    dev: np.ndarray      # running median of |log|ρ| − log σ|
    spread: np.ndarray   # max − min of ``level`` over the settle window
    low: np.ndarray      # min of ``level`` over the large-move window
    high: np.ndarray     # max of ``level`` over the large-move window
    jump_t: np.ndarray   # time of a log|ρ| discontinuity completed at this sample, or NaN
    jump_sign: np.ndarray


def _running(values: np.ndarray, n: int, reduce) -> np.ndarray:
    """``reduce`` over the trailing window of ``n`` samples (shorter at the start)."""
    out = np.empty(len(values))
    head = min(n - 1, len(values))
    for k in range(head):
        out[k] = reduce(values[:k + 1])
    if len(values) >= n:
        out[n - 1:] = reduce(np.lib.stride_tricks.sliding_window_view(values, n), axis=-1)
    return out


def features(t: np.ndarray, z: np.ndarray, lr: np.ndarray, windows: dict[str, int],
             jump_threshold: float) -> Features:
    """The detector's features for every sample of the series ``z`` = log σ and
    ``lr`` = log|ρ|. A sample's features depend only on that sample and the ones
    before it, so the online detector gets the same values from its buffer tail."""
    level = _running(z, windows["level"], np.median)
    dev = _running(np.abs(lr - z), windows["sync"], np.median)
    spread = _running(level, windows["settle"], np.max) - _running(level, windows["settle"], np.min)
    spread[: windows["settle"] - 1] = np.inf
    low = _running(level, windows["large"], np.min)
    high = _running(level, windows["large"], np.max)
    low[: windows["large"] - 1], high[: windows["large"] - 1] = -np.inf, np.inf
    jump_t, jump_sign = _jumps(t, lr, windows["jump"], jump_threshold)
    return Features(level, dev, spread, low, high, jump_t, jump_sign)


def _jumps(t: np.ndarray, lr: np.ndarray, n: int, threshold: float):
    """A discontinuity of log|ρ|: one increment above ``threshold`` with the ``n``
    increments before it under 0.4 of it, the ``n`` after it under 0.7 (no spike
    back), and the new level held. Reported at the sample that completes it."""
    jump_t = np.full(len(lr), np.nan)
    jump_sign = np.zeros(len(lr))
    size = 2 * n + 2
    if len(lr) < size:
        return jump_t, jump_sign
    win = np.lib.stride_tricks.sliding_window_view(lr, size)       # (M - size + 1, size)
    inc = np.diff(win, axis=1)
    step = inc[:, n]
    mag = np.abs(step)
    pre = np.abs(inc[:, :n]).max(axis=1)
    post = np.abs(inc[:, n + 1:]).max(axis=1)
    held = np.sign(step) * (np.median(win[:, n + 1:], axis=1) - np.median(win[:, :n + 1], axis=1))
    hit = (mag >= threshold) & (pre < 0.4 * mag) & (post < 0.7 * mag) & (held > 0.6 * mag)
    rows = np.nonzero(hit)[0]
    done = rows + size - 1
    jump_t[done] = t[rows + n + 1]
    jump_sign[done] = np.sign(step[rows])
    return jump_t, jump_sign


@dataclass
class EventDetector:
    """The detector of one agent: a state machine over per-sample features.

    Online, :meth:`push` takes raw (t, σ, ρ) samples; offline, :func:`detect_events`
    computes the features of a whole trace at once and calls :meth:`step`. Both
    produce the same events (``tests/test_topology.py``).
    """

    agent: int
    detector: Detector
    dt: float
    state: str = "warmup"
    baseline: float = 0.0
    last_kind: str | None = None
    last_event: float = -math.inf
    settled_for: int = 0
    tight_for: int = 0
    reported: set = field(default_factory=set)  # kinds reported since the baseline

    def __post_init__(self) -> None:
        self.n = self.detector.windows(self.dt)
        n = self.n
        self._z: deque = deque(maxlen=n["level"])
        self._dev: deque = deque(maxlen=n["sync"])
        self._levels: deque = deque(maxlen=max(n["settle"], n["large"]))
        self._lr: deque = deque(maxlen=2 * n["jump"] + 2)
        self._t: deque = deque(maxlen=2 * n["jump"] + 2)

    # ------------------------------------------------------------------ online

    def push(self, t: float, sigma: float, rho: float) -> list[Event]:
        """One raw sample; returns the events it completes (usually none).

        The features are those of :func:`features`, updated incrementally.
        """
        pair = _log_pair(sigma, rho)
        if pair is None:
            return []
        z, lr = pair
        n = self.n
        self._z.append(z)
        self._dev.append(abs(lr - z))
        self._lr.append(lr)
        self._t.append(t)
        level = median(self._z)
        self._levels.append(level)
        settle = self._extent(n["settle"])
        large = settle if n["large"] == n["settle"] else self._extent(n["large"])
        spread = settle[1] - settle[0] if settle is not None else math.inf
        low, high = large if large is not None else (-math.inf, math.inf)
        jump_t, jump_sign = _jump_tail(self._t, self._lr, n["jump"],
                                       self.detector.jump_threshold)
        return self.step(t, level, median(self._dev), spread, low, high, jump_t, jump_sign)

    def _extent(self, size: int) -> tuple[float, float] | None:
        """(min, max) of the newest ``size`` levels; None until there are that many."""
        levels = self._levels
        if len(levels) < size:
            return None
        window = levels if len(levels) == size else list(levels)[-size:]
        return min(window), max(window)

    # ------------------------------------------------------------------ the machine

    def step(self, t: float, level: float, dev: float, spread: float, low: float, high: float,
             jump_t: float, jump_sign: float) -> list[Event]:
        d = self.detector
        synced = dev < d.sync_tolerance
        steady = spread < d.settle_range
        self.settled_for = self.settled_for + 1 if (synced and steady) else 0
        self.tight_for = self.tight_for + 1 if (steady and dev < d.settled_tolerance) else 0
        if self.state == "warmup":
            if self.settled_for >= self.n["warm"]:
                self.state, self.baseline = "idle", level
            return []
        if not math.isnan(jump_t):
            kind = LOST if jump_sign > 0 else GAINED
            if self._allowed(t, kind, synced):
                self.reported.add(kind)
                return [self._emit(t, kind, jump_t)]
        if self.tight_for >= self.n["tight"]:
            return self._settled_level(t, level)
        return self._large_move(t, low, high, synced)

    def _settled_level(self, t: float, level: float) -> list[Event]:
        """Compare a synchronized, steady σ with the last synchronized baseline."""
        shift = level - self.baseline
        if abs(shift) <= self.detector.level_threshold:
            self.baseline, self.reported = level, set()
            return []
        if t - self.last_event < self.detector.settle_window:
            return []
        kind = LOST if shift > 0 else GAINED
        self.baseline, reported, self.reported = level, self.reported, set()
        if kind in reported:
            return []  # a jump or a large move already reported this shift
        return [self._emit(t, kind, t - self.tight_for * self.dt)]

    def _large_move(self, t: float, low: float, high: float, synced: bool) -> list[Event]:
        """A large, persistent move of σ away from the baseline, synchronized or not."""
        d = self.detector
        if t - self.last_event < d.settle_window:
            return []
        if low - self.baseline > d.large_threshold:
            kind = LOST
        elif self.baseline - high > d.large_threshold:
            kind = GAINED
        else:
            return []
        if kind in self.reported or not self._allowed(t, kind, synced):
            return []
        self.reported.add(kind)
        return [self._emit(t, kind, t - d.large_confirm)]

    def _allowed(self, t: float, kind: str, synced: bool) -> bool:
        if t - self.last_event < self.detector.refractory:
            return False
        opposite = self.last_kind is not None and kind != self.last_kind
        return not (opposite and t - self.last_event < self.detector.opposite_block and not synced)

    def _emit(self, t: float, kind: str, t_change: float) -> Event:
        self.last_kind, self.last_event = kind, t
        self.tight_for = self.settled_for = 0  # the agent has to settle again
        return Event(t=t, agent=self.agent, kind=kind, t_change=t_change)


def _jump_tail(t: deque, lr: deque, n: int, threshold: float) -> tuple[float, float]:
    """The test of :func:`_jumps` for the newest sample only (the last 2n + 2 samples)."""
    if len(lr) < 2 * n + 2:
        return math.nan, 0.0
    step = lr[n + 1] - lr[n]
    mag = abs(step)
    if not mag >= threshold:  # most samples: no step worth a look (the rest is costlier)
        return math.nan, 0.0
    lr = list(lr)
    inc = [b - a for a, b in zip(lr[:-1], lr[1:])]
    pre = max(abs(v) for v in inc[:n])
    post = max(abs(v) for v in inc[n + 1:])
    sign = math.copysign(1.0, step) if step != 0 else 0.0
    held = sign * (median(lr[n + 1:]) - median(lr[:n + 1]))
    if pre < 0.4 * mag and post < 0.7 * mag and held > 0.6 * mag:
        return t[n + 1], sign
    return math.nan, 0.0


def _log_pair(sigma: float, rho: float) -> tuple[float, float] | None:
    """(log σ, log|ρ|); None when σ is not positive (nothing to learn from)."""
    if not (sigma > 0 and math.isfinite(sigma)):
        return None
    z = math.log(sigma)
    magnitude = abs(rho)
    return z, (math.log(magnitude) if magnitude > 0 and math.isfinite(magnitude) else z)


def detect_events(t: np.ndarray, sigma: np.ndarray, rho: np.ndarray,
                  detector: Detector) -> list[Event]:
    """Every agent's detector over a whole trace: ``sigma``, ``rho`` are (T, N)."""
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    events: list[Event] = []
    for agent in range(sigma.shape[1]):
        machine = EventDetector(agent, detector, dt)
        keep = np.isfinite(sigma[:, agent]) & (sigma[:, agent] > 0)
        pairs = [_log_pair(s, r) for s, r in zip(sigma[keep, agent].tolist(),
                                                   rho[keep, agent].tolist())]
        z = np.array([p[0] for p in pairs])
        lr = np.array([p[1] for p in pairs])
        times = t[keep]
        f = features(times, z, lr, machine.n, detector.jump_threshold)
        for row in zip(times.tolist(), *(col.tolist() for col in f)):
            events.extend(machine.step(*row))
    return sorted(events, key=lambda e: (e.t, e.agent))


# --------------------------------------------------------------------------- ground truth


@dataclass(frozen=True)
class Change:
    t: float
    agent: int
    kind: str


def neighbour_changes(t: np.ndarray, neighbours: np.ndarray) -> list[Change]:
    """Every change of each agent's ground-truth neighbour count (``neighbours``: (T, N))."""
    out = []
    steps = np.diff(neighbours, axis=0)
    for k, agent in zip(*np.nonzero(steps)):
        out.append(Change(float(t[k + 1]), int(agent), LOST if steps[k, agent] < 0 else GAINED))
    return sorted(out, key=lambda c: (c.t, c.agent))


def topology_changes(t: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """Times at which any link of the network appears or disappears."""
    linked = (gains > 0).reshape(len(t), -1)
    flips = np.any(linked[1:] != linked[:-1], axis=1)
    return t[1:][flips]


@dataclass(frozen=True)
class EventScore:
    """How detected events compare with the ground-truth neighbour-count changes.

    A change is *scorable* when the same agent's next change is at least
    ``separation`` later. It is *detected* when an event of the same kind for that
    agent is emitted between the start of its burst (the run of that agent's
    changes less than ``separation`` apart that ends with it) and ``window`` after
    it. An event is *false* when no change of that agent and kind lies in
    [burst start, change + ``late_window``]: a correct but late event counts
    against recall, not as a false event. The delay of a detection is measured
    from the start of the burst, the first change the event can answer.
    """

    recall: float | None
    precision: float | None
    median_delay: float | None
    scorable: int
    detected: int
    events: int
    false_events: int
    max_false_per_agent: int


def score_events(events: list[Event], changes: list[Change], n_agents: int, *,
                 window: float = 20.0, separation: float = 10.0,
                 late_window: float = 60.0) -> EventScore:
    detected, delays, scorable, false_total, worst = 0, [], 0, 0, 0
    for agent in range(n_agents):
        mine = [c for c in changes if c.agent == agent]
        evs = [e for e in events if e.agent == agent]
        starts = _burst_starts(mine, separation)
        spans = [(starts[k], c.t + late_window, c.kind) for k, c in enumerate(mine)]
        for k, c in enumerate(mine):
            if k + 1 < len(mine) and mine[k + 1].t - c.t < separation:
                continue
            scorable += 1
            hits = [e for e in evs if e.kind == c.kind and starts[k] <= e.t <= c.t + window]
            if hits:
                detected += 1
                delays.append(hits[0].t - starts[k])
        false = sum(1 for e in evs if not any(kind == e.kind and lo <= e.t <= hi
                                               for lo, hi, kind in spans))
        false_total += false
        worst = max(worst, false)
    n_events = len(events)
    return EventScore(
        recall=detected / scorable if scorable else None,
        precision=(n_events - false_total) / n_events if n_events else None,
        median_delay=float(np.median(delays)) if delays else None,
        scorable=scorable, detected=detected, events=n_events, false_events=false_total,
        max_false_per_agent=worst)


def _burst_starts(changes: list[Change], separation: float) -> list[float]:
    starts = []
    for k, c in enumerate(changes):
        start = c.t if k == 0 or c.t - changes[k - 1].t >= separation else starts[-1]
        starts.append(start)
    return starts


# --------------------------------------------------------------------------- clusters


def clusters(x: np.ndarray, scale: float, threshold: float = 0.05) -> np.ndarray:
    """Label agents that share an orbit: ||x_i − x_j|| < threshold·scale, transitively.

    ``x`` is (N, dim); returns (N,) labels numbered by first appearance.
    """
    count = len(x)
    parent = list(range(count))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    dist = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=2)
    for i, j in zip(*np.nonzero(np.triu(dist < threshold * scale, k=1))):
        parent[root(int(i))] = root(int(j))
    labels, seen = np.empty(count, dtype=np.int64), {}
    for i in range(count):
        labels[i] = seen.setdefault(root(i), len(seen))
    return labels


def link_pattern_changes(gains: np.ndarray) -> list[int]:
    """Sample indices where the set of links (``gains`` (T, N, N) > 0) differs from the
    sample before, the first sample included."""
    if not len(gains):
        return []
    linked = (np.asarray(gains) > 0).reshape(len(gains), -1)
    changed = np.any(linked[1:] != linked[:-1], axis=1)
    return [0, *(np.nonzero(changed)[0] + 1).tolist()]


def components(gains: np.ndarray) -> np.ndarray:
    """Connected components of the link graph (``gains`` (N, N)), labelled like ``clusters``."""
    from scipy.sparse.csgraph import connected_components

    _, labels = connected_components(gains > 0, directed=False)
    relabel: dict[int, int] = {}
    return np.array([relabel.setdefault(int(v), len(relabel)) for v in labels])


def three_node_adjacency(sigma: np.ndarray) -> np.ndarray:
    """Â_ij = (1/σ_i + 1/σ_j − 1/σ_k)/2 for three agents; ``sigma`` (..., 3) → (..., 3, 3).

    With three nodes 1/σ_i = A_ij + A_ik, so the three broadcast σ determine every link.
    An agent with σ <= 0 has no estimate: its row and column are NaN.
    """
    sigma = np.asarray(sigma, dtype=float)
    with np.errstate(divide="ignore"):
        k = np.where(sigma > 0, 1.0 / np.where(sigma > 0, sigma, 1.0), np.nan)
    total = k.sum(axis=-1, keepdims=True)
    a = np.empty(sigma.shape + (3,))
    for i in range(3):
        for j in range(3):
            a[..., i, j] = (k[..., i] + k[..., j] - (total[..., 0] - k[..., i] - k[..., j])) / 2
    idx = np.arange(3)
    a[..., idx, idx] = 0.0
    return a


def estimated_distances(a_hat: np.ndarray, tau: float,
                        blocked_fraction: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """d̂ = Â^(−1/τ) and which links are there at all.

    A link is *blocked* when its Â carries less than ``blocked_fraction`` of either
    endpoint's total received gain (or is not finite): it gets no distance (0 in the
    returned array), never a huge or negative one.
    """
    with np.errstate(invalid="ignore"):
        totals = np.nansum(a_hat, axis=-1)
        floor = blocked_fraction * np.maximum(totals[..., :, None], totals[..., None, :])
        linked = np.isfinite(a_hat) & (a_hat > floor) & (a_hat > 0)
    safe = np.where(linked, a_hat, 1.0)
    d_hat = np.where(linked, safe ** (-1.0 / tau), 0.0)
    return d_hat, linked


def normalized_spectrum(gains: np.ndarray) -> np.ndarray:
    """Eigenvalues α of K⁻¹A (real for symmetric A), ascending; K = diag(Σ_j A_ij)."""
    k = gains.sum(axis=1)
    if np.any(k <= 0):
        raise ValueError("every agent needs at least one link for K⁻¹A to exist")
    scale = 1.0 / np.sqrt(k)
    return np.linalg.eigvalsh(scale[:, None] * gains * scale[None, :])


def xi(gains: np.ndarray, gamma: float) -> np.ndarray:
    """ξ_k = γ(1 − α_k) for every eigenvalue of K⁻¹A except the top one (α = 1)."""
    return gamma * (1.0 - normalized_spectrum(gains)[:-1])
