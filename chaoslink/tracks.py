"""Prescribed motion: every platform drives its own ellipse at constant speed.

This is the paper's second experiment (Sec. 5.2, Fig. 7-8): the robots do not
react to anything, so the geometry — and every line-of-sight switch — is a known
function of time. Constant speed on an ellipse needs the arc length: each track
keeps a table of the ellipse angle θ at evenly spaced arc lengths, and the
position at time t is found by linear interpolation in that table.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ScenarioError

TABLE = 4096  # arc-length samples per lap


@dataclass(frozen=True)
class Ellipse:
    """One track: centre, semi-axes, rotation, speed and starting angle."""

    center: tuple[float, float]
    axes: tuple[float, float]
    speed: float
    angle_deg: float = 0.0
    phase_deg: float = 0.0
    clockwise: bool = False

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (*self.center, *self.axes, self.angle_deg,
                                               self.phase_deg, self.speed)):
            raise ScenarioError("every number must be finite", key="tracks",
                                fix="give center = [y, z], axes = [a, b], speed = ...")
        if min(self.axes) <= 0:
            raise ScenarioError(f"semi-axes must be > 0, got {self.axes}", key="tracks.axes",
                                fix="e.g. axes = [40, 25]")
        if self.speed < 0:
            raise ScenarioError(f"speed must be >= 0, got {self.speed}", key="tracks.speed",
                                fix="give the constant speed along the track")


@dataclass(frozen=True)
class Tracks:
    """Prescribed elliptical tracks, one per agent (``[[motion.tracks]]``)."""

    tracks: tuple[Ellipse, ...]
    kind: str = field(default="tracks", init=False)

    def __post_init__(self) -> None:
        if not self.tracks:
            raise ScenarioError("no tracks given", key="tracks",
                                fix="add one [[motion.tracks]] table per agent")

    def table(self) -> np.ndarray:
        """(N, 9 + TABLE + 1): per track the constants, lap length, then θ at even s."""
        return np.stack([_track_row(e) for e in self.tracks])


@functools.lru_cache(maxsize=256)
def _track_row(e: Ellipse) -> np.ndarray:
    """One track's table row (cached: agents ask for it every exchange period)."""
    a, b = e.axes
    theta = np.linspace(0.0, 2 * np.pi, 64 * TABLE + 1)
    speed = np.hypot(a * np.sin(theta), b * np.cos(theta))
    arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(theta))])
    lap = arc[-1]
    even = np.interp(np.linspace(0.0, lap, TABLE + 1), arc, theta)
    sign = -1.0 if e.clockwise else 1.0
    # θ(t) = sign · θ_table(s): start where sign · θ_table = phase
    start = float(np.interp((sign * math.radians(e.phase_deg)) % (2 * np.pi), theta, arc))
    head = [e.center[0], e.center[1], a, b, math.radians(e.angle_deg), e.speed, lap, start, sign]
    row = np.concatenate([head, even])
    row.flags.writeable = False
    return row


# columns of a table row: the constants, then θ at TABLE + 1 evenly spaced arc lengths
C_Y, C_Z, C_A, C_B, C_ROT, C_SPEED, C_LAP, C_START, C_SIGN = range(9)
C_THETA = 9


def positions(t: float, table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities (N, 2) of every track at time t."""
    lap = table[:, C_LAP]
    s = table[:, C_START] + table[:, C_SPEED] * t
    u = (s % lap) / lap * TABLE
    k = np.minimum(np.floor(u).astype(np.int64), TABLE - 1)
    frac = u - k
    rows = np.arange(len(table))
    th0 = table[rows, C_THETA + k]
    th1 = table[rows, C_THETA + k + 1]
    theta = table[:, C_SIGN] * (th0 + frac * (th1 - th0))
    a, b, rot, sign = table[:, C_A], table[:, C_B], table[:, C_ROT], table[:, C_SIGN]
    lx, ly = a * np.cos(theta), b * np.sin(theta)
    tx, ty = -a * np.sin(theta) * sign, b * np.cos(theta) * sign
    cos, sin = np.cos(rot), np.sin(rot)
    p = np.stack([table[:, C_Y] + (cos * lx - sin * ly), table[:, C_Z] + (sin * lx + cos * ly)],
                 axis=1)
    dx, dy = cos * tx - sin * ty, sin * tx + cos * ty
    scale = table[:, C_SPEED] / np.sqrt(dx * dx + dy * dy)
    return p, np.stack([dx * scale, dy * scale], axis=1)
