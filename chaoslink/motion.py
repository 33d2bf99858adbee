"""Platform motion: double integrator, range-sensed obstacle repulsion, virtual leader.

Each platform is a 2-D double integrator p̈ = u with the paper's control

    u = F_O(p) − ∇ζ(p − o_i) − c_v v

* F_O is the repulsion of the paper's potential W_O = ½η(1/ρ − 1/ρ0)² for ρ <= ρ0,
  where ρ is the distance to the nearest obstacle point **that the platform's
  range finder sees**: a fan of rays with a field of view and a maximum range,
  like a laser scanner. Obstacles are unknown until a ray hits them. The
  gradient ∇ρ is the unit vector from the hit point back to the platform.
* ζ is the paper's Gaussian potential around the virtual leader c(t), which moves
  along scenario waypoints: −∇ζ = −(A_ζ/ℓ_ζ)(p − c) exp(−|p − c|²/ℓ_ζ). Each
  platform is attracted to its own slot c(t) + o_i. With every o_i = 0 this is the
  paper's law exactly, but then all platforms collapse onto one point, where
  d → 0 and the gain d^−τ diverges; slots keep the formation spread.
* c_v v is a light velocity damping (an extension of the paper, which has none):
  without it a double integrator in a potential well oscillates for ever.
* |u| is clipped at ``accel_max``, as an autopilot clips acceleration setpoints.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from .errors import ScenarioError
from .geometry import Obstacles, ray_distances


@dataclass(frozen=True)
class RangeSensor:
    """A planar range finder: ``n_rays`` rays over ``fov_deg``, up to ``max_range``."""

    n_rays: int = 72
    fov_deg: float = 360.0
    max_range: float = 15.0
    period: float = 0.1

    def __post_init__(self) -> None:
        if not (isinstance(self.n_rays, int) and 1 <= self.n_rays <= 4096):
            raise ScenarioError(f"must be an integer in 1..4096, got {self.n_rays!r}",
                                key="n_rays", fix="use e.g. 72 (5 degree spacing)")
        if not 0 < self.fov_deg <= 360:
            raise ScenarioError(f"must be in (0, 360], got {self.fov_deg!r}", key="fov_deg",
                                fix="use 360 for a full scan")
        if not (np.isfinite(self.max_range) and self.max_range > 0):
            raise ScenarioError(f"must be > 0, got {self.max_range!r}", key="max_range",
                                fix="give the sensor range in workspace units")
        if not (np.isfinite(self.period) and self.period > 0):
            raise ScenarioError(f"must be > 0, got {self.period!r}", key="period",
                                fix="give the scan period, a multiple of dt (e.g. 0.1)")


@dataclass(frozen=True)
class Leader:
    """The virtual leader: piecewise-linear path through ``waypoints`` [(t, y, z), ...]."""

    waypoints: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0),)
    amplitude: float = 32.0
    length: float = 800.0

    def __post_init__(self) -> None:
        wp = np.asarray(self.waypoints, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 3 or len(wp) < 1 or not np.all(np.isfinite(wp)):
            raise ScenarioError("must be a list of [t, y, z] triples of finite numbers",
                                key="waypoints", fix="e.g. waypoints = [[0, 20, 20], [800, 80, 80]]")
        if np.any(np.diff(wp[:, 0]) <= 0):
            raise ScenarioError("waypoint times must increase strictly", key="waypoints",
                                fix="sort the waypoints by time and remove duplicates")
        if not (np.isfinite(self.amplitude) and self.amplitude >= 0):
            raise ScenarioError(f"must be >= 0, got {self.amplitude!r}", key="amplitude",
                                fix="A_zeta, the depth of the leader's potential, e.g. 32")
        if not (np.isfinite(self.length) and self.length > 0):
            raise ScenarioError(f"must be > 0, got {self.length!r}", key="length",
                                fix="l_zeta, the width of the leader's potential, e.g. 800")
        object.__setattr__(self, "waypoints", tuple(tuple(float(v) for v in row) for row in wp))

    def array(self) -> np.ndarray:
        return np.asarray(self.waypoints, dtype=float)


@dataclass(frozen=True)
class Motion:
    """Gains of the control law; see the module docstring."""

    leader: Leader = Leader()
    sensor: RangeSensor = RangeSensor()
    eta: float = 6.0
    rho0: float = 6.0
    damping: float = 0.3
    accel_max: float = 1.0
    kind: str = field(default="leader", init=False)

    def __post_init__(self) -> None:
        for key in ("eta", "damping"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value >= 0):
                raise ScenarioError(f"must be finite and >= 0, got {value!r}", key=key,
                                    fix=f"set {key} >= 0")
        if not (np.isfinite(self.rho0) and 0 < self.rho0 <= self.sensor.max_range):
            raise ScenarioError(f"must be in (0, sensor.max_range], got {self.rho0!r}",
                                key="rho0", fix="the repulsion range cannot exceed what the "
                                "range finder sees; lower rho0 or raise sensor.max_range")
        if not (np.isfinite(self.accel_max) and self.accel_max > 0):
            raise ScenarioError(f"must be > 0, got {self.accel_max!r}", key="accel_max",
                                fix="give the vehicle's acceleration limit, e.g. 1.0")


def leader_center(t: float, leader: Leader) -> np.ndarray:
    """c(t): the leader's position, held at the first/last waypoint outside their span."""
    wp = leader.array()
    j = int(np.searchsorted(wp[:, 0], t, side="right")) - 1
    if j < 0:
        return wp[0, 1:].copy()
    if j >= len(wp) - 1:
        return wp[-1, 1:].copy()
    frac = (t - wp[j, 0]) / (wp[j + 1, 0] - wp[j, 0])
    return wp[j, 1:] + frac * (wp[j + 1, 1:] - wp[j, 1:])


def attraction(p: np.ndarray, targets: np.ndarray, leader: Leader) -> np.ndarray:
    """−∇ζ at each platform for its target point; shape (N, 2)."""
    delta = p - targets
    weight = np.exp(-np.sum(delta * delta, axis=1) / leader.length)
    return -(leader.amplitude / leader.length) * delta * weight[:, None]


def ray_directions(v: np.ndarray, sensor: RangeSensor) -> np.ndarray:
    """Unit ray directions (N, R, 2), ray k at angle heading + fov·((k + ½)/R − ½).

    A full 360° scan is world-aligned (heading 0); a partial one is centred on the
    direction of travel (heading 0, the +y axis of the workspace, when at rest). A full
    scan's rays are the same every sweep: worked out once (read-only, one per platform).
    """
    if sensor.fov_deg >= 360.0:
        return np.broadcast_to(_world_rays(sensor), (len(v), sensor.n_rays, 2))
    heading = np.arctan2(v[:, 1], v[:, 0])
    angles = heading[:, None] + _ray_offsets(sensor)[None, :]
    return np.stack([np.cos(angles), np.sin(angles)], axis=2)


def _ray_offsets(sensor: RangeSensor) -> np.ndarray:
    fov = np.deg2rad(sensor.fov_deg)
    return fov * ((np.arange(sensor.n_rays) + 0.5) / sensor.n_rays - 0.5)


@functools.lru_cache(maxsize=8)
def _world_rays(sensor: RangeSensor) -> np.ndarray:
    angles = 0.0 + _ray_offsets(sensor)  # (heading 0: the sum as it was, bit for bit)
    rays = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    rays.flags.writeable = False
    return rays


def scan(p: np.ndarray, v: np.ndarray, sensor: RangeSensor,
         obstacles: Obstacles) -> tuple[np.ndarray, np.ndarray]:
    """One range-finder sweep: ranges (N, R) (``max_range`` = no return) and ray directions."""
    directions = ray_directions(v, sensor)
    return ray_distances(p, directions, sensor.max_range, obstacles), directions


def repulsion(ranges: np.ndarray, directions: np.ndarray, motion: Motion) -> np.ndarray:
    """F_O from the nearest return of each scan; zero when nothing is within ρ0."""
    nearest = np.argmin(ranges, axis=1)
    rows = np.arange(len(ranges))
    rho = np.maximum(ranges[rows, nearest], 1e-3 * motion.rho0)
    magnitude = np.where(rho <= motion.rho0,
                         motion.eta * (1.0 / rho - 1.0 / motion.rho0) / (rho * rho), 0.0)
    return -magnitude[:, None] * directions[rows, nearest]


def clip_norm(u: np.ndarray, limit: float) -> np.ndarray:
    norm = np.sqrt(np.sum(u * u, axis=1))
    scale = np.where(norm > limit, limit / np.maximum(norm, 1e-300), 1.0)
    return u * scale[:, None]


def control(t: float, p: np.ndarray, v: np.ndarray, push: np.ndarray, offsets: np.ndarray,
            motion: Motion) -> np.ndarray:
    """The acceleration command u for every platform; ``push`` is the held F_O."""
    targets = leader_center(t, motion.leader)[None, :] + offsets
    u = push + attraction(p, targets, motion.leader) - motion.damping * v
    return clip_norm(u, motion.accel_max)
