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

The workspace (y, z) is a local east-north frame around the scenario's geodetic
origin (``[site] origin = [lat, lon, alt]``).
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
    """Where the workspace is on Earth: its origin (y = z = 0) and altitude."""

    origin: tuple[float, float, float] = (35.0842, -106.6504, 1500.0)  # Albuquerque, NM
    altitude: float = 10.0  # flight height above the origin, metres

    def __post_init__(self) -> None:
        lat, lon, alt = self.origin
        if not (-89.0 <= lat <= 89.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
            raise ScenarioError(f"bad origin {self.origin}", key="origin",
                                fix="origin = [latitude deg, longitude deg, altitude m]")
        if not math.isfinite(self.altitude):
            raise ScenarioError("must be finite", key="altitude", fix="e.g. altitude = 10")


def f32(values: np.ndarray | float) -> np.ndarray:
    """The float32 a message field carries, back as float64."""
    return np.asarray(values, dtype=np.float64).astype(np.float32).astype(np.float64)


@functools.lru_cache(maxsize=64)
def _topocentric(origin: tuple[float, float, float]) -> Transformer:
    """WGS84 (lon, lat, h) ↔ local east-north-up around ``origin``, by PROJ."""
    lat0, lon0, alt0 = origin
    return Transformer.from_pipeline(
        "+proj=pipeline +step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={lat0!r} +lon_0={lon0!r} +h_0={alt0!r}")


def to_global(p: np.ndarray, site: Site) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat, lon) in 1e-7 degrees (int64 holding int32 values) and altitude in mm."""
    lon, lat, alt = _topocentric(tuple(map(float, site.origin))).transform(
        np.asarray(p[:, 0], dtype=float), np.asarray(p[:, 1], dtype=float),
        np.full(len(p), float(site.altitude)), direction="INVERSE")
    return (np.rint(np.asarray(lat) * 1e7).astype(np.int64),
            np.rint(np.asarray(lon) * 1e7).astype(np.int64),
            np.rint(np.asarray(alt) * 1e3).astype(np.int64))


def from_global(lat_e7: np.ndarray, lon_e7: np.ndarray, alt_mm: np.ndarray,
                site: Site) -> np.ndarray:
    """Local (y, z) = (east, north) from GLOBAL_POSITION_INT fields."""
    east, north, _ = _topocentric(tuple(map(float, site.origin))).transform(
        np.asarray(lon_e7) / 1e7, np.asarray(lat_e7) / 1e7, np.asarray(alt_mm) / 1e3)
    return np.stack([np.asarray(east, dtype=float), np.asarray(north, dtype=float)], axis=-1)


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


def scan_wire(ranges: np.ndarray, max_range: float) -> np.ndarray:
    """A full 72-ray scan as the agent gets it back from OBSTACLE_DISTANCE (metres)."""
    return ranges_from_cm(ranges_to_cm(ranges, max_range), max_range)
