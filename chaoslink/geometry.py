"""Exact 2-D geometry on polygonal obstacles: line-of-sight and range sensing.

Obstacles are simple polygons given by their vertices. Everything here is
vectorized over segments or rays and tested against shapely, which is the
reference for what "crosses an obstacle" means: a segment is blocked when it
intersects the closed polygon (touching counts), as
``shapely.LineString(seg).intersects(polygon)`` says.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ScenarioError


def _cross(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    return ax * by - ay * bx


@dataclass(frozen=True)
class Obstacles:
    """A set of polygons, stored as edges for vectorized tests.

    ``polygons`` is a tuple of ``(k, 2)`` vertex arrays (open rings, k >= 3).
    ``edges`` is ``(E, 4)``: x0, y0, x1, y1 per edge; ``owner`` gives each edge's
    polygon index and ``bounds`` is ``(n_polygons, 4)``: xmin, ymin, xmax, ymax.
    """

    polygons: tuple[np.ndarray, ...] = ()
    edges: np.ndarray = field(init=False, repr=False)
    owner: np.ndarray = field(init=False, repr=False)
    bounds: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rings = []
        for index, poly in enumerate(self.polygons):
            ring = np.asarray(poly, dtype=float)
            if ring.ndim != 2 or ring.shape[1] != 2 or len(ring) < 3:
                raise ScenarioError(f"polygon {index} needs at least 3 [x, y] vertices",
                                    key=f"obstacles[{index}].vertices",
                                    fix="give vertices as [[x0, y0], [x1, y1], [x2, y2], ...]")
            if not np.all(np.isfinite(ring)):
                raise ScenarioError(f"polygon {index} has a non-finite vertex",
                                    key=f"obstacles[{index}].vertices", fix="use finite numbers")
            if abs(_signed_area(ring)) < 1e-12:
                raise ScenarioError(f"polygon {index} has zero area",
                                    key=f"obstacles[{index}].vertices",
                                    fix="list the vertices of a polygon with an interior")
            rings.append(ring)
        object.__setattr__(self, "polygons", tuple(rings))
        starts = [ring for ring in rings]
        ends = [np.roll(ring, -1, axis=0) for ring in rings]
        edges = (np.concatenate([np.hstack([s, e]) for s, e in zip(starts, ends)])
                 if rings else np.zeros((0, 4)))
        owner = (np.concatenate([np.full(len(r), i) for i, r in enumerate(rings)])
                 if rings else np.zeros(0, dtype=np.int64))
        bounds = (np.array([[*r.min(axis=0), *r.max(axis=0)] for r in rings])
                  if rings else np.zeros((0, 4)))
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "owner", owner.astype(np.int64))
        object.__setattr__(self, "bounds", bounds)

    def __len__(self) -> int:
        return len(self.polygons)


def _signed_area(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def points_inside(points: np.ndarray, obstacles: Obstacles) -> np.ndarray:
    """``(P, n_polygons)`` bool: point strictly inside each polygon (even-odd rule)."""
    px, py = points[:, 0:1], points[:, 1:2]
    x0, y0, x1, y1 = (obstacles.edges[:, k] for k in range(4))
    straddles = (y0 > py) != (y1 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
    crossings = straddles & (px < x_at)
    counts = np.zeros((len(points), len(obstacles)), dtype=np.int64)
    for poly in range(len(obstacles)):
        counts[:, poly] = crossings[:, obstacles.owner == poly].sum(axis=1)
    return counts % 2 == 1


def segments_blocked(a: np.ndarray, b: np.ndarray, obstacles: Obstacles) -> np.ndarray:
    """``(P,)`` bool: segment a_k–b_k intersects (crosses or touches) some polygon."""
    if len(obstacles) == 0:
        return np.zeros(len(a), dtype=bool)
    ax, ay = a[:, 0:1], a[:, 1:2]
    bx, by = b[:, 0:1], b[:, 1:2]
    cx, cy, dx, dy = (obstacles.edges[None, :, k] for k in range(4))
    o1 = _cross(bx - ax, by - ay, cx - ax, cy - ay)
    o2 = _cross(bx - ax, by - ay, dx - ax, dy - ay)
    o3 = _cross(dx - cx, dy - cy, ax - cx, ay - cy)
    o4 = _cross(dx - cx, dy - cy, bx - cx, by - cy)
    proper = (o1 * o2 <= 0) & (o3 * o4 <= 0)
    collinear = (o1 == 0) & (o2 == 0)
    overlap = ((np.maximum(ax, bx) >= np.minimum(cx, dx)) & (np.maximum(cx, dx) >= np.minimum(ax, bx))
               & (np.maximum(ay, by) >= np.minimum(cy, dy)) & (np.maximum(cy, dy) >= np.minimum(ay, by)))
    hits = np.where(collinear, overlap, proper).any(axis=1)
    return hits | points_inside(a, obstacles).any(axis=1)


def ray_distances(origins: np.ndarray, directions: np.ndarray, max_range: float,
                  obstacles: Obstacles) -> np.ndarray:
    """Distance along each ray to the first obstacle edge, ``max_range`` if none.

    ``origins`` is ``(N, 2)``, ``directions`` ``(N, R, 2)`` unit vectors; returns ``(N, R)``.
    """
    n_agents, n_rays = directions.shape[:2]
    if len(obstacles) == 0:
        return np.full((n_agents, n_rays), float(max_range))
    ox, oy = origins[:, None, None, 0], origins[:, None, None, 1]
    ux, uy = directions[:, :, None, 0], directions[:, :, None, 1]
    cx, cy, dx, dy = (obstacles.edges[None, None, :, k] for k in range(4))
    ex, ey = dx - cx, dy - cy
    denom = _cross(ux, uy, ex, ey)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(cx - ox, cy - oy, ex, ey) / denom
        s = _cross(cx - ox, cy - oy, ux, uy) / denom
    hit = (denom != 0) & (t >= 0) & (s >= 0) & (s <= 1) & (t <= max_range)
    return np.where(hit, t, max_range).min(axis=2)
