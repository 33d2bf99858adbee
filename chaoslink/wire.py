"""How each exchanged quantity is represented on the MAVLink links.

The swarm moves numbers between processes in standard MAVLink 2 messages, which
carry them at fixed precision. Sampled coupling in process applies exactly these
representations at exactly the same points, which is what makes a lockstep swarm
and an in-process sampled run give the same trajectories:

    agent → medium    H(x_i), σ_i          DEBUG_FLOAT_ARRAY  float32
    medium → agent    r_i, relayed σ_j,    DEBUG_FLOAT_ARRAY  float32
                      bearings φ_ij
    vehicle → agent   position, velocity   LOCAL_POSITION_NED float32 (north = z, east = y)
                      range scan           OBSTACLE_DISTANCE  uint16 centimetres, 72 sectors
    vehicle → medium  position             GLOBAL_POSITION_INT int32 1e-7 degrees (WGS84),
                                           back to the local frame around the site origin
    agent → vehicle   acceleration or      SET_POSITION_TARGET_LOCAL_NED float32
                      position setpoint

The workspace (y, z) is mapped onto a real site (``[site]``): its origin (y = z = 0) at
``origin = [lat, lon, alt]``, its y axis pointing ``heading`` degrees clockwise from
true north (90 by default: y east, z north) and ``scale`` metres per workspace unit
(1 by default). Every vehicle reports and takes its local NED in that one frame's
metres; GLOBAL_POSITION_INT is its WGS84 position (PROJ). The defaults are the
identity, exactly (no rounding added to what the in-process run models).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from pyproj import Transformer

from .errors import ScenarioError

SECTORS = 72          # OBSTACLE_DISTANCE carries exactly 72 distances
SECTOR_DEG = 5.0
UINT16_MAX = 65535


@dataclass(frozen=True)
class Site:
    """Where the workspace is on Earth (see the module docstring)."""

    origin: tuple[float, float, float] = (35.0842, -106.6504, 1500.0)  # Albuquerque, NM
    altitude: float = 10.0  # flight height above the origin, metres
    heading: float = 90.0   # compass bearing of the workspace's y axis, degrees
    scale: float = 1.0      # metres per workspace unit

    def __post_init__(self) -> None:
        lat, lon, alt = self.origin
        if not (-89.0 <= lat <= 89.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
            raise ScenarioError(f"bad origin {self.origin}", key="origin",
                                fix="origin = [latitude deg, longitude deg, altitude m]")
        if not math.isfinite(self.altitude):
            raise ScenarioError("must be finite", key="altitude", fix="e.g. altitude = 10")
        if not math.isfinite(self.heading):
            raise ScenarioError("must be finite", key="heading",
                                fix="degrees clockwise from north of the workspace's y "
                                    "axis, e.g. heading = 90 (y east)")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ScenarioError(f"must be a positive number, got {self.scale!r}", key="scale",
                                fix="metres per workspace unit, e.g. scale = 1")

    @property
    def identity(self) -> bool:
        return self.heading == 90.0 and self.scale == 1.0

    @functools.cached_property
    def _axes(self) -> np.ndarray:
        """Rows: the workspace's y and z axes in (east, north), times the scale."""
        b = math.radians(self.heading)
        return self.scale * np.array([[math.sin(b), math.cos(b)],
                                      [-math.cos(b), math.sin(b)]])

    def to_en(self, vectors: np.ndarray) -> np.ndarray:
        """Workspace (y, z) positions or vectors, (..., 2), as (east, north) metres."""
        vectors = np.asarray(vectors, dtype=float)
        return vectors if self.identity else vectors @ self._axes

    def from_en(self, en: np.ndarray) -> np.ndarray:
        """(east, north) metres, (..., 2), as workspace (y, z)."""
        en = np.asarray(en, dtype=float)
        return en if self.identity else (en @ self._axes.T) / self.scale**2


def f32(values: np.ndarray | float) -> np.ndarray:
    """The float32 a message field carries, back as float64."""
    if type(values) is not np.ndarray:
        values = np.asarray(values, dtype=np.float64)
    return values.astype(np.float32).astype(np.float64)


@functools.lru_cache(maxsize=64)
def _topocentric(origin: tuple[float, float, float]) -> Transformer:
    """WGS84 (lon, lat, h) ↔ local east-north-up around ``origin``, by PROJ."""
    lat0, lon0, alt0 = origin
    return Transformer.from_pipeline(
        "+proj=pipeline +step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={lat0!r} +lon_0={lon0!r} +h_0={alt0!r}")


def to_global(p: np.ndarray, site: Site) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat, lon) in 1e-7 degrees (int64 holding int32 values) and altitude in mm."""
    en = site.to_en(p)
    lon, lat, alt = _topocentric(tuple(map(float, site.origin))).transform(
        np.asarray(en[:, 0], dtype=float), np.asarray(en[:, 1], dtype=float),
        np.full(len(p), float(site.altitude)), direction="INVERSE")
    return (np.rint(np.asarray(lat) * 1e7).astype(np.int64),
            np.rint(np.asarray(lon) * 1e7).astype(np.int64),
            np.rint(np.asarray(alt) * 1e3).astype(np.int64))


def from_global(lat_e7: np.ndarray, lon_e7: np.ndarray, alt_mm: np.ndarray,
                site: Site) -> np.ndarray:
    """Local (y, z) = (east, north) from GLOBAL_POSITION_INT fields."""
    east, north, _ = _topocentric(tuple(map(float, site.origin))).transform(
        np.asarray(lon_e7) / 1e7, np.asarray(lat_e7) / 1e7, np.asarray(alt_mm) / 1e3)
    return site.from_en(np.stack([np.asarray(east, dtype=float),
                                  np.asarray(north, dtype=float)], axis=-1))


def medium_positions(p: np.ndarray, site: Site) -> np.ndarray:
    """The positions the channel emulator sees: through GLOBAL_POSITION_INT."""
    return from_global(*to_global(p, site), site)


def ranges_to_cm(ranges: np.ndarray, max_range: float) -> np.ndarray:
    """OBSTACLE_DISTANCE distances: cm, ``max_distance + 1`` for no return."""
    cm = np.rint(np.asarray(ranges) * 100.0)
    top = int(round(max_range * 100.0))
    return np.where(np.asarray(ranges) >= max_range, top + 1, np.clip(cm, 1, top)).astype(np.int64)


def ranges_from_cm(cm: np.ndarray, max_range: float) -> np.ndarray:
    top = int(round(max_range * 100.0))
    cm = np.asarray(cm)
    return np.where((cm > top) | (cm >= UINT16_MAX), max_range, cm / 100.0)


def sector_of_ray(k: int | np.ndarray) -> int | np.ndarray:
    """OBSTACLE_DISTANCE sector (clockwise from north, offset −87.5°, 5° each) of our
    ray k (counter-clockwise from east, ray k at −180° + 5°(k + ½))."""
    return SECTORS - 1 - np.asarray(k)


def scan_offset(site: Site) -> float:
    """OBSTACLE_DISTANCE ``angle_offset``: the bearing (clockwise from north) of sector 0,
    for our rays on a workspace whose y axis points ``site.heading`` (−87.5 for 90)."""
    return (site.heading - 177.5 + 180.0) % 360.0 - 180.0


def scan_wire(ranges: np.ndarray, max_range: float) -> np.ndarray:
    """A full 72-ray scan as the agent gets it back from OBSTACLE_DISTANCE (metres)."""
    return ranges_from_cm(ranges_to_cm(ranges, max_range), max_range)
