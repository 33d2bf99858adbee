"""Safety limits between an agent's controller and its vehicle: fence, speed, acceleration.

Theory of operation
-------------------
The scenario's ``[safety]`` table bounds what an agent may command a real vehicle to
do, whatever the law computes:

* ``max_accel`` (m/s²): an acceleration setpoint is clipped to this norm;
* ``max_speed`` (m/s): at or above it, the part of the acceleration that would speed the
  vehicle up further is removed, and it brakes back to the limit;
* ``fence = [ymin, zmin, ymax, zmax]`` (workspace units): on each axis, a vehicle that
  could no longer stop before the boundary (its stopping distance v²/2a plus
  ``fence_margin``) brakes along that axis at the acceleration limit, and one outside is
  sent back in: it holds at the boundary. Position setpoints are clamped into the fence.

Every intervention is counted by kind. Limits are physical (metres through the site's
``scale``); the fence is the scenario's geometry. ``[safety]`` is the vehicle-facing
layer: the in-process simulation does not apply it, so a swarm with limits that act
departs from ``chaoslink simulate`` where they act (the counts say where).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ScenarioError

ON_EXIT = ("none", "hold", "land", "disarm")


@dataclass(frozen=True)
class Safety:
    fence: tuple[float, float, float, float] | None = None
    fence_margin: float = 1.0     # workspace units kept between the stop and the fence
    max_speed: float | None = None  # m/s
    max_accel: float | None = None  # m/s²
    link_timeout: float = 2.0     # s (real time) without r before the vehicle is held
    on_exit: str = "none"         # when the agent ends: none (the autopilot's timeout
                                  # holds), hold, land or disarm

    def __post_init__(self) -> None:
        if self.fence is not None:
            ymin, zmin, ymax, zmax = self.fence
            if not (all(map(math.isfinite, self.fence)) and ymin < ymax and zmin < zmax):
                raise ScenarioError(f"must be [ymin, zmin, ymax, zmax], got {self.fence}",
                                    key="fence", fix="e.g. fence = [0, 0, 100, 100]")
        for key in ("max_speed", "max_accel"):
            value = getattr(self, key)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ScenarioError(f"must be a positive number, got {value!r}", key=key,
                                    fix=f"e.g. {key} = 2.0, or leave it out for no limit")
        if self.on_exit not in ON_EXIT:
            raise ScenarioError(f"unknown {self.on_exit!r}", key="on_exit",
                                fix=f"one of {', '.join(ON_EXIT)}")
        for key in ("fence_margin", "link_timeout"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise ScenarioError(f"must be a non-negative number, got {value!r}", key=key,
                                    fix=f"e.g. {key} = 1")


@dataclass
class Guard:
    """Applies :class:`Safety` to one vehicle's commands (sans-I/O, counted)."""

    safety: Safety
    scale: float = 1.0            # metres per workspace unit
    fallback_accel: float = 1.0   # braking where no max_accel is set (workspace units/s²)
    counts: collections.Counter = field(default_factory=collections.Counter)

    def _brake(self) -> float:
        a = self.safety.max_accel
        return a / self.scale if a is not None else self.fallback_accel

    def accel(self, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """The acceleration (workspace units/s², shape (2,)) the vehicle may be given."""
        s, a = self.safety, np.array(a, dtype=float)
        if s.max_speed is not None:
            limit = s.max_speed / self.scale
            speed = float(np.hypot(v[0], v[1]))
            if speed >= limit and speed > 0:
                along = v / speed
                push = float(a @ along)
                # at the limit: no faster; over it (it happens between periods): brake back
                wanted = -self._brake() if speed > 1.001 * limit else min(push, 0.0)
                if wanted != push:
                    a = a + (wanted - push) * along
                    self.counts["speed"] += 1
        if s.fence is not None:
            lo, hi = np.array(s.fence[:2]), np.array(s.fence[2:])
            brake = self._brake()
            for axis in (0, 1):
                for bound, sign in ((hi[axis], 1.0), (lo[axis], -1.0)):
                    gap = sign * (bound - p[axis])            # distance left before the fence
                    toward = sign * v[axis]                   # speed towards it
                    stop = toward * toward / (2 * brake) if toward > 0 else 0.0
                    if gap < 0 or (toward > 0 and stop + s.fence_margin >= gap):
                        a[axis] = -sign * brake               # brake, or back inside
                        self.counts["fence"] += 1
                    elif sign * a[axis] > 0 and gap <= s.fence_margin:
                        a[axis] = 0.0                         # at the fence: no further
                        self.counts["fence"] += 1
        if s.max_accel is not None:
            limit = s.max_accel / self.scale
            norm = float(np.hypot(a[0], a[1]))
            if norm > limit:
                a *= limit / norm
                self.counts["accel"] += 1
        return a

    def position(self, p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A position + velocity setpoint the vehicle may be given."""
        s, p, v = self.safety, np.array(p, dtype=float), np.array(v, dtype=float)
        if s.fence is not None:
            inside = np.clip(p, s.fence[:2], s.fence[2:])
            if np.any(inside != p):
                p, v = inside, np.zeros(2)
                self.counts["fence"] += 1
        if s.max_speed is not None:
            limit = s.max_speed / self.scale
            speed = float(np.hypot(v[0], v[1]))
            if speed > limit:
                v = v * (limit / speed)
                self.counts["speed"] += 1
        return p, v
