"""The compiled (numba) kernel of the in-process simulator.

It is a line-by-line transcription of :func:`chaoslink.simulate.run_reference`
and of the NumPy functions it calls (oscillators, estimator, channel, geometry,
motion), written as loops so that numba compiles one tight loop per run. The
NumPy code stays the readable reference; ``tests/test_kernel.py`` checks that
both give the same trajectories for every built-in scenario and coupling mode.

Differences that are not numerical: static networks (no motion) keep their
gains in CSR form so that a sparse random geometric graph of 1000 nodes costs
O(links) per evaluation, and polygons are skipped by bounding box before their
edges are tested.

The sampled exchange (:mod:`chaoslink.exchange`: the swarm's processes and
``simulate``'s sampled mode) calls four of these loops on its small arrays through
:func:`gains`, :func:`scan`, :func:`leader_control` and :func:`repulsion`, each tested
against its NumPy function (tests/test_geometry.py, tests/test_motion.py).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from .estimator import N_FLOOR, RESCALE
from .motion import ray_directions
from .oscillators import HARMONIC, LORENZ
from .tracks import C_A as T_A
from .tracks import C_B as T_B
from .tracks import C_LAP as T_LAP
from .tracks import C_ROT as T_ROT
from .tracks import C_SIGN as T_SIGN
from .tracks import C_SPEED as T_SPEED
from .tracks import C_START as T_START
from .tracks import C_THETA as T_THETA
from .tracks import C_Y as T_Y
from .tracks import C_Z as T_Z
from .tracks import TABLE as TRACK_TABLE

# Indices into the float parameter vector ``prm``.
(P_DT, P_GAMMA, P_NU, P_CLAMP, P_TAU, P_RANGE, P_DMIN, P_FOV, P_MAXR, P_ETA, P_RHO0,
 P_DAMP, P_AMAX, P_AMP, P_LEN, P_O0, P_O1, P_O2, P_NRAYS, P_KIND, P_W, P_PHID,
 P_BLOCKED) = range(23)
N_PARAMS = 23
# motion kinds
STATIC, LEADER, TRACKS, FORMATION = 0, 1, 2, 3
KINDS = {"static": STATIC, "leader": LEADER, "tracks": TRACKS, "formation": FORMATION}
# columns of the formation array: epsilon, drag c, omega, theta, then desired distances
F_EPS, F_C, F_OMEGA, F_THETA, F_DESIRED = range(5)


# --------------------------------------------------------------------------- oscillators


@njit(cache=True, inline='always')
def _oscillator_field(kind: int, o0: float, o1: float, o2: float, x: np.ndarray,
                      out: np.ndarray) -> None:
    for i in range(x.shape[0]):
        if kind == LORENZ:
            out[i, 0] = o0 * (x[i, 1] - x[i, 0])
            out[i, 1] = x[i, 0] * (o1 - x[i, 2]) - x[i, 1]
            out[i, 2] = x[i, 0] * x[i, 1] - o2 * x[i, 2]
        elif kind == HARMONIC:
            out[i, 0] = -o0 * x[i, 1]
            out[i, 1] = o0 * x[i, 0]
        else:
            out[i, 0] = -x[i, 1] - x[i, 2]
            out[i, 1] = x[i, 0] + o0 * x[i, 1]
            out[i, 2] = o1 + (x[i, 0] - o2) * x[i, 2]


@njit(cache=True, inline='always')
def _chaos_rhs(prm: np.ndarray, x: np.ndarray, m: np.ndarray, n: np.ndarray, r: np.ndarray,
               dx: np.ndarray, dm: np.ndarray, dn: np.ndarray) -> None:
    _oscillator_field(int(prm[P_KIND]), prm[P_O0], prm[P_O1], prm[P_O2], x, dx)
    gamma, nu, clamp = prm[P_GAMMA], prm[P_NU], prm[P_CLAMP] != 0.0
    for i in range(x.shape[0]):
        h = x[i, 0]
        if r[i] != 0.0:
            s = m[i] / n[i]
            if clamp and s < 0.0:
                s = 0.0
            dx[i, 0] += gamma * (s * r[i] - h)
        dm[i] = -nu * m[i] + r[i] * h
        dn[i] = -nu * n[i] + r[i] * r[i]


# --------------------------------------------------------------------------- geometry


@njit(cache=True, inline='always')
def _segment_blocked(ax: float, ay: float, bx: float, by: float, edges: np.ndarray,
                     owner: np.ndarray, bounds: np.ndarray) -> bool:
    for poly in range(bounds.shape[0]):
        if (max(ax, bx) < bounds[poly, 0] or min(ax, bx) > bounds[poly, 2]
                or max(ay, by) < bounds[poly, 1] or min(ay, by) > bounds[poly, 3]):
            continue
        for e in range(edges.shape[0]):
            if owner[e] != poly:
                continue
            cx, cy, dx, dy = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
            o1 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            o2 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
            if o1 == 0.0 and o2 == 0.0:
                if (max(ax, bx) >= min(cx, dx) and max(cx, dx) >= min(ax, bx)
                        and max(ay, by) >= min(cy, dy) and max(cy, dy) >= min(ay, by)):
                    return True
                continue
            if o1 * o2 > 0.0:
                continue
            o3 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
            o4 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
            if o3 * o4 <= 0.0:
                return True
        # no edge crossed: blocked only if the segment lies inside the polygon
        if (ax < bounds[poly, 0] or ax > bounds[poly, 2]
                or ay < bounds[poly, 1] or ay > bounds[poly, 3]):
            continue
        crossings = 0
        for e in range(edges.shape[0]):
            if owner[e] != poly:
                continue
            cx, cy, dx, dy = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
            if (cy > ay) != (dy > ay) and ax < cx + (ay - cy) * (dx - cx) / (dy - cy):
                crossings += 1
        if crossings % 2 == 1:
            return True
    return False


@njit(cache=True)
def _ray_distance(ox: float, oy: float, ux: float, uy: float, max_range: float,
                  edges: np.ndarray, bounds: np.ndarray, owner: np.ndarray) -> float:
    best = max_range
    for poly in range(bounds.shape[0]):
        # distance from the origin to the polygon's bounding box
        gx = max(bounds[poly, 0] - ox, 0.0, ox - bounds[poly, 2])
        gy = max(bounds[poly, 1] - oy, 0.0, oy - bounds[poly, 3])
        if gx * gx + gy * gy > best * best:
            continue
        for e in range(edges.shape[0]):
            if owner[e] != poly:
                continue
            cx, cy = edges[e, 0], edges[e, 1]
            ex, ey = edges[e, 2] - cx, edges[e, 3] - cy
            denom = ux * ey - uy * ex
            if denom == 0.0:
                continue
            num_t = (cx - ox) * ey - (cy - oy) * ex
            if num_t != 0.0 and (num_t < 0.0) != (denom < 0.0):
                continue  # t < 0: the edge is behind the sensor, no division needed
            t = num_t / denom
            if t > max_range or t >= best:
                continue
            s = ((cx - ox) * uy - (cy - oy) * ux) / denom
            if s >= 0.0 and s <= 1.0:
                best = t
    return best


@njit(cache=True)
def _ray_distances(origins: np.ndarray, directions: np.ndarray, max_range: float,
                   edges: np.ndarray, bounds: np.ndarray, owner: np.ndarray,
                   out: np.ndarray) -> None:
    for i in range(directions.shape[0]):
        for k in range(directions.shape[1]):
            out[i, k] = _ray_distance(origins[i, 0], origins[i, 1], directions[i, k, 0],
                                      directions[i, k, 1], max_range, edges, bounds, owner)


def scan(p: np.ndarray, v: np.ndarray, sensor, obstacles) -> tuple[np.ndarray, np.ndarray]:
    """:func:`chaoslink.motion.scan` with the ranges compiled: the same rays, each range
    within 1e-12 of NumPy's (tests/test_geometry.py), so the same centimetres on the
    wire; for five vehicles' 72 rays and an obstacle, a fraction of NumPy's 78 µs. The
    plant's range finder and simulate's sampled mode sweep with it."""
    directions = np.ascontiguousarray(ray_directions(v, sensor))
    ranges = np.empty(directions.shape[:2])
    _ray_distances(np.ascontiguousarray(p, dtype=np.float64), directions,
                   float(sensor.max_range), obstacles.edges, obstacles.bounds, obstacles.owner,
                   ranges)
    return ranges, directions


# --------------------------------------------------------------------------- channel


@njit(cache=True)
def _dense_gains(prm: np.ndarray, p: np.ndarray, beta: np.ndarray, use_beta: bool,
                 edges: np.ndarray, owner: np.ndarray, bounds: np.ndarray,
                 a: np.ndarray) -> None:
    count = p.shape[0]
    tau, range_max, dmin = prm[P_TAU], prm[P_RANGE], prm[P_DMIN]
    for i in range(count):
        a[i, i] = 0.0
        for j in range(i + 1, count):
            dxy0 = p[i, 0] - p[j, 0]
            dxy1 = p[i, 1] - p[j, 1]
            d = max(math.sqrt(dxy0 * dxy0 + dxy1 * dxy1), dmin)
            g = 0.0
            if d <= range_max and not _segment_blocked(p[i, 0], p[i, 1], p[j, 0], p[j, 1],
                                                         edges, owner, bounds):
                g = 1.0 / (d * d) if tau == 2.0 else d ** -tau
                if use_beta:
                    g = g * max(1.0 + beta[i, j], 0.0)
            a[i, j] = g
            a[j, i] = g


_NO_BETA = np.zeros((0, 0))


def gains(positions: np.ndarray, obstacles, channel, beta: np.ndarray | None = None
          ) -> np.ndarray:
    """:func:`chaoslink.channel.gains`, compiled: the same bits (tests/test_geometry.py),
    in about 1 µs for five vehicles and an obstacle where NumPy's calls on such small
    arrays take 85. The sampled exchange (the swarm's channel emulator and ``simulate``'s
    sampled mode) forms r with it every period."""
    p = np.ascontiguousarray(positions, dtype=np.float64)
    a = np.empty((len(p), len(p)))
    _dense_gains(_channel_parameters(channel.tau, channel.range_max, channel.min_distance), p,
                 _NO_BETA if beta is None else np.ascontiguousarray(beta, dtype=np.float64),
                 beta is not None, obstacles.edges, obstacles.owner, obstacles.bounds, a)
    return a


@functools.lru_cache(maxsize=16)
def _channel_parameters(tau: float, range_max: float, min_distance: float) -> np.ndarray:
    prm = np.zeros(N_PARAMS)
    _set_channel(prm, tau, range_max, min_distance)
    return prm


def _set_channel(prm: np.ndarray, tau: float, range_max: float, min_distance: float) -> None:
    """The channel's slots of a parameter vector (:func:`_parameters`, :func:`gains`)."""
    prm[P_TAU], prm[P_RANGE], prm[P_DMIN] = tau, range_max, min_distance


@njit(cache=True, inline='always')
def _dense_matvec(a: np.ndarray, x: np.ndarray, r: np.ndarray) -> None:
    for i in range(a.shape[0]):
        acc = 0.0
        for j in range(a.shape[1]):
            acc += a[i, j] * x[j, 0]
        r[i] = acc


@njit(cache=True, inline='always')
def _csr_matvec(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, x: np.ndarray,
                r: np.ndarray) -> None:
    for i in range(indptr.shape[0] - 1):
        acc = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            acc += data[k] * x[indices[k], 0]
        r[i] = acc


# --------------------------------------------------------------------------- motion


@njit(cache=True, inline='always')
def _push_magnitude(nearest: float, rho0: float, eta: float) -> float:
    """|F_O| from the nearest return (motion.repulsion): rho floored at 1e-3 rho0, zero
    beyond rho0 (and for a NaN)."""
    rho = max(nearest, 1e-3 * rho0)
    return eta * (1.0 / rho - 1.0 / rho0) / (rho * rho) if rho <= rho0 else 0.0


@njit(cache=True)
def _repulsion(prm: np.ndarray, p: np.ndarray, v: np.ndarray, edges: np.ndarray,
               owner: np.ndarray, bounds: np.ndarray, rays: np.ndarray,
               push: np.ndarray) -> None:
    """F_O from one sweep; ``rays`` holds the world-aligned directions of a full scan."""
    n_rays = int(prm[P_NRAYS])
    fov = prm[P_FOV] * (math.pi / 180.0)
    full = prm[P_FOV] >= 360.0
    max_range, rho0, eta = prm[P_MAXR], prm[P_RHO0], prm[P_ETA]
    for i in range(p.shape[0]):
        heading = 0.0 if full else math.atan2(v[i, 1], v[i, 0])
        best, bx, by = np.inf, 0.0, 0.0
        for k in range(n_rays):
            if full:
                ux, uy = rays[k, 0], rays[k, 1]
            else:
                angle = heading + fov * ((k + 0.5) / n_rays - 0.5)
                ux, uy = math.cos(angle), math.sin(angle)
            dist = _ray_distance(p[i, 0], p[i, 1], ux, uy, max_range, edges, bounds, owner)
            if dist < best:
                best, bx, by = dist, ux, uy
        mag = _push_magnitude(best, rho0, eta)
        push[i, 0] = -mag * bx
        push[i, 1] = -mag * by


@njit(cache=True)
def _nearest_push(rho0: float, eta: float, ranges: np.ndarray, directions: np.ndarray,
                  push: np.ndarray) -> None:
    """Mirror of :func:`chaoslink.motion.repulsion`: the nearest return of each scan (the
    first of equal ones, and a NaN before any, as ``np.argmin``)."""
    for i in range(ranges.shape[0]):
        nearest, best = 0, ranges[i, 0]
        for k in range(1, ranges.shape[1]):
            if math.isnan(best):
                break
            r = ranges[i, k]
            if r < best or math.isnan(r):
                nearest, best = k, r
        mag = _push_magnitude(best, rho0, eta)  # (a NaN range: no push)
        push[i, 0] = -mag * directions[i, nearest, 0]
        push[i, 1] = -mag * directions[i, nearest, 1]


def repulsion(ranges: np.ndarray, directions: np.ndarray, motion) -> np.ndarray:
    """:func:`chaoslink.motion.repulsion`, compiled: the same bits (tests/test_motion.py)
    in under 2 µs where NumPy's calls on an agent's one scan take some 12. Every agent
    and simulate's sampled mode (exchange.sensed_push) push with it."""
    r = np.ascontiguousarray(ranges, dtype=np.float64)
    push = np.empty((len(r), 2))
    _nearest_push(float(motion.rho0), float(motion.eta), r,
                  np.ascontiguousarray(directions, dtype=np.float64), push)
    return push


@njit(cache=True, inline='always')
def _leader(t: float, wp: np.ndarray) -> tuple[float, float]:
    last = wp.shape[0] - 1
    if t < wp[0, 0]:
        return wp[0, 1], wp[0, 2]
    j = 0
    while j < last and wp[j + 1, 0] <= t:
        j += 1
    if j >= last:
        return wp[last, 1], wp[last, 2]
    frac = (t - wp[j, 0]) / (wp[j + 1, 0] - wp[j, 0])
    return wp[j, 1] + frac * (wp[j + 1, 1] - wp[j, 1]), wp[j, 2] + frac * (wp[j + 1, 2] - wp[j, 2])


@njit(cache=True, inline='always')
def _control(prm: np.ndarray, t: float, p: np.ndarray, v: np.ndarray, push: np.ndarray,
             offsets: np.ndarray, waypoints: np.ndarray, u: np.ndarray) -> None:
    cy, cz = _leader(t, waypoints)
    k = prm[P_AMP] / prm[P_LEN]
    length, damping, limit = prm[P_LEN], prm[P_DAMP], prm[P_AMAX]
    for i in range(p.shape[0]):
        d0 = p[i, 0] - (cy + offsets[i, 0])
        d1 = p[i, 1] - (cz + offsets[i, 1])
        w = math.exp(-(d0 * d0 + d1 * d1) / length)
        u0 = (push[i, 0] + (-k) * d0 * w) - damping * v[i, 0]
        u1 = (push[i, 1] + (-k) * d1 * w) - damping * v[i, 1]
        norm = math.sqrt(u0 * u0 + u1 * u1)
        scale = limit / max(norm, 1e-300) if norm > limit else 1.0
        u[i, 0] = u0 * scale
        u[i, 1] = u1 * scale


def leader_control(t: float, p: np.ndarray, v: np.ndarray, push: np.ndarray,
                   offsets: np.ndarray, motion) -> np.ndarray:
    """:func:`chaoslink.motion.control`, compiled (the kernel's own control law): within a
    bit or two of NumPy's (tests/test_motion.py), in a few µs where NumPy's calls on an
    agent's one row take some 25. Every agent of the swarm and simulate's sampled mode
    command with it (exchange.command)."""
    prm, waypoints = _leader_parameters(motion)
    u = np.empty((len(p), 2))
    _control(prm, float(t), np.ascontiguousarray(p, dtype=np.float64),
             np.ascontiguousarray(v, dtype=np.float64),
             np.ascontiguousarray(push, dtype=np.float64),
             np.ascontiguousarray(offsets, dtype=np.float64), waypoints, u)
    return u


@functools.lru_cache(maxsize=16)
def _leader_parameters(motion) -> tuple[np.ndarray, np.ndarray]:
    prm = np.zeros(N_PARAMS)
    _set_leader(prm, motion)
    return prm, np.ascontiguousarray(motion.leader.array())


def _set_leader(prm: np.ndarray, mo) -> None:
    """The leader kind's slots of a parameter vector: its range finder, push and control
    (:func:`_parameters`, :func:`leader_control`)."""
    prm[P_FOV], prm[P_MAXR], prm[P_NRAYS] = (mo.sensor.fov_deg, mo.sensor.max_range,
                                             mo.sensor.n_rays)
    prm[P_ETA], prm[P_RHO0], prm[P_DAMP], prm[P_AMAX] = (mo.eta, mo.rho0, mo.damping,
                                                         mo.accel_max)
    prm[P_AMP], prm[P_LEN] = mo.leader.amplitude, mo.leader.length


# --------------------------------------------------------------------------- tracks, formation


@njit(cache=True)
def _track_positions(t: float, table: np.ndarray, p: np.ndarray, v: np.ndarray) -> None:
    """Mirror of :func:`chaoslink.tracks.positions`."""
    for i in range(table.shape[0]):
        lap = table[i, T_LAP]
        s = table[i, T_START] + table[i, T_SPEED] * t
        u = (s % lap) / lap * TRACK_TABLE
        k = min(int(math.floor(u)), TRACK_TABLE - 1)
        frac = u - k
        th0 = table[i, T_THETA + k]
        th1 = table[i, T_THETA + k + 1]
        sign = table[i, T_SIGN]
        theta = sign * (th0 + frac * (th1 - th0))
        a, b, rot = table[i, T_A], table[i, T_B], table[i, T_ROT]
        lx, ly = a * math.cos(theta), b * math.sin(theta)
        tx, ty = -a * math.sin(theta) * sign, b * math.cos(theta) * sign
        cos, sin = math.cos(rot), math.sin(rot)
        p[i, 0] = table[i, T_Y] + (cos * lx - sin * ly)
        p[i, 1] = table[i, T_Z] + (sin * lx + cos * ly)
        dx, dy = cos * tx - sin * ty, sin * tx + cos * ty
        scale = table[i, T_SPEED] / math.sqrt(dx * dx + dy * dy)
        v[i, 0] = dx * scale
        v[i, 1] = dy * scale


@njit(cache=True)
def _formation_u(prm: np.ndarray, p: np.ndarray, m: np.ndarray, n: np.ndarray,
                 form: np.ndarray, u: np.ndarray) -> None:
    """Mirror of :func:`chaoslink.simulate.formation_command` (three agents)."""
    clamp = prm[P_CLAMP] != 0.0
    k = np.empty(3)
    for i in range(3):
        s = m[i] / n[i]
        if clamp and s < 0.0:
            s = 0.0
        k[i] = 1.0 / s if s > 0 else np.nan
    total = k[0] + k[1] + k[2]
    a = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            if i != j:
                a[i, j] = (k[i] + k[j] - (total - k[i] - k[j])) / 2
    totals = np.zeros(3)
    for i in range(3):
        for j in range(3):
            if not math.isnan(a[i, j]):
                totals[i] += a[i, j]
    w, phi_d, tau, blocked = prm[P_W], prm[P_PHID], prm[P_TAU], prm[P_BLOCKED]
    for i in range(3):
        acc = 0.0
        for j in range(3):
            if i == j:
                acc += 0.0
                continue
            floor = blocked * max(totals[i], totals[j])
            linked = math.isfinite(a[i, j]) and a[i, j] > floor and a[i, j] > 0
            phi = math.atan2(p[j, 1] - p[i, 1], abs(p[j, 0] - p[i, 0]))
            term = (a[i, j] ** (-1.0 / tau)) * math.sin(phi) if linked else 0.0
            desired = form[i, F_DESIRED + j]
            acc += term - (desired * math.sin(phi_d) if desired > 0 else 0.0)
        u[i, 0] = 0.0
        u[i, 1] = (w * acc) * form[i, F_EPS]


@njit(cache=True, inline='always')
def _drag(t: float, form: np.ndarray, i: int) -> float:
    c = form[i, F_C]
    return c + 0.5 * c * math.sin(form[i, F_OMEGA] * t + form[i, F_THETA])


# --------------------------------------------------------------------------- the loop


@njit(cache=True)
def _received(prm, p, x, dense, beta, use_beta, edges, owner, bounds, a, indptr, indices,
              data, r) -> None:
    if dense:
        _dense_gains(prm, p, beta, use_beta, edges, owner, bounds, a)
        _dense_matvec(a, x, r)
    else:
        _csr_matvec(indptr, indices, data, x, r)


@njit(cache=True)
def _command(prm, kind, t, p, v, m, n, push, offsets, waypoints, form, u) -> None:
    if kind == LEADER:
        _control(prm, t, p, v, push, offsets, waypoints, u)
    elif kind == FORMATION:
        _formation_u(prm, p, m, n, form, u)


@njit(cache=True)
def _stage(prm, t, sampled, kind, p, v, x, m, n, held_r, held_u, push, offsets, waypoints,
           beta, use_beta, edges, owner, bounds, a, indptr, indices, data, r_work, u_work,
           tracks, form, pos, vel, dp, dv, dx, dm, dn) -> None:
    """One RK stage: the derivatives of the joint state at (t, p, v, x, m, n)."""
    if sampled:
        _chaos_rhs(prm, x, m, n, held_r, dx, dm, dn)
        u = held_u
    else:
        where = p
        if kind == TRACKS:
            _track_positions(t, tracks, pos, vel)
            where = pos
        _received(prm, where, x, kind != STATIC, beta, use_beta, edges, owner, bounds, a,
                  indptr, indices, data, r_work)
        _chaos_rhs(prm, x, m, n, r_work, dx, dm, dn)
        _command(prm, kind, t, p, v, m, n, push, offsets, waypoints, form, u_work)
        u = u_work
    if kind == LEADER:
        _motion_rhs(v, u, dp, dv)
    elif kind == FORMATION:
        for i in range(p.shape[0]):
            dp[i, 0] = 0.0
            dp[i, 1] = v[i, 1] + _drag(t, form, i)
            dv[i, 0], dv[i, 1] = u[i, 0], u[i, 1]


@njit(cache=True, inline='always')
def _motion_rhs(v: np.ndarray, u: np.ndarray, dp: np.ndarray, dv: np.ndarray) -> None:
    for i in range(v.shape[0]):
        dp[i, 0], dp[i, 1] = v[i, 0], v[i, 1]
        dv[i, 0], dv[i, 1] = u[i, 0], u[i, 1]


@njit(cache=True)
def _views(y: np.ndarray, count: int, dim: int):
    """(p, v, x, m, n) as views into the flat joint state ``y``."""
    o1, o2, o3, o4 = 2 * count, 4 * count, (4 + dim) * count, (5 + dim) * count
    return (y[:o1].reshape((count, 2)), y[o1:o2].reshape((count, 2)),
            y[o2:o3].reshape((count, dim)), y[o3:o4], y[o4:])


@njit(cache=True)
def advance(step0, step1, n_steps, rec_every, scan_every, exchange_every, noise_every,
            kind, dim, prm, y, push, held_r, held_u, offsets, waypoints,
            edges, owner, bounds, rays, noise, base_indptr, base_indices, base_data, data,
            tracks, form,
            rec_t, rec_p, rec_v, rec_x, rec_m, rec_n, rec_r, rec_a, rec_leader, record_gains):
    """Advance the flat joint state ``y`` over steps [step0, step1); step ``n_steps``
    only records the final state. Mirrors ``run_reference`` step for step."""
    dt = prm[P_DT]
    count = push.shape[0]
    sampled = exchange_every > 0
    dense = kind != STATIC
    use_beta = noise.shape[0] > 0
    beta = noise[0] if use_beta else np.zeros((1, 1))
    if use_beta and step0 > 0:
        beta = noise[(step0 - 1) // noise_every]
    a = np.zeros((count, count)) if dense else np.zeros((1, 1))
    p, v, x, m, n = _views(y, count, dim)
    ks = np.zeros((4, y.shape[0]))  # dp = dv = 0 stay zero for fixed platforms and tracks
    tmp = np.empty_like(y)
    # views are made once: building them inside the step loop costs more than the physics
    sp, sv, sx, sm, sn = _views(tmp, count, dim)
    k0, k1, k2, k3 = (_views(ks[0], count, dim), _views(ks[1], count, dim),
                      _views(ks[2], count, dim), _views(ks[3], count, dim))
    f0, f1, f2, f3 = ks[0], ks[1], ks[2], ks[3]
    ny = y.shape[0]
    r_work = np.zeros(count)
    u_work = np.zeros((count, 2))
    pos = np.zeros((count, 2))
    vel = np.zeros((count, 2))
    for step in range(step0, min(step1, n_steps + 1)):
        t = step * dt
        if kind == LEADER and step % scan_every == 0:
            _repulsion(prm, p, v, edges, owner, bounds, rays, push)
        if use_beta and step % noise_every == 0:
            beta = noise[step // noise_every]
            if not dense:
                for i in range(count):
                    for kk in range(base_indptr[i], base_indptr[i + 1]):
                        data[kk] = base_data[kk] * max(1.0 + beta[i, base_indices[kk]], 0.0)
        if sampled and step % exchange_every == 0:
            _received(prm, p, x, dense, beta, use_beta, edges, owner, bounds, a,
                      base_indptr, base_indices, data, held_r)
            _command(prm, kind, t, p, v, m, n, push, offsets, waypoints, form, held_u)
        if step % rec_every == 0:
            k = step // rec_every
            _received(prm, p, x, dense, beta, use_beta, edges, owner, bounds, a,
                      base_indptr, base_indices, data, r_work)
            rec_t[k] = t
            rec_p[k] = p
            rec_v[k] = v
            rec_x[k] = x
            rec_m[k] = m
            rec_n[k] = n
            if sampled:
                rec_r[k] = held_r
            else:
                rec_r[k] = r_work
            if record_gains:
                if dense:
                    rec_a[k] = a
                else:
                    rec_a[k] = 0.0
                    for i in range(count):
                        for kk in range(base_indptr[i], base_indptr[i + 1]):
                            rec_a[k, i, base_indices[kk]] = data[kk]
            if kind == LEADER:
                rec_leader[k, 0], rec_leader[k, 1] = _leader(t, waypoints)
        if step == n_steps:
            break
        # RK4, unrolled: selecting stage buffers at run time costs more than the physics
        for q in range(ny):
            tmp[q] = y[q]
        _stage(prm, t, sampled, kind, sp, sv, sx, sm, sn, held_r, held_u, push, offsets,
               waypoints, beta, use_beta, edges, owner, bounds, a, base_indptr, base_indices,
               data, r_work, u_work, tracks, form, pos, vel, k0[0], k0[1], k0[2], k0[3], k0[4])
        for q in range(ny):
            tmp[q] = y[q] + (0.5 * dt) * f0[q]
        _stage(prm, t + 0.5 * dt, sampled, kind, sp, sv, sx, sm, sn, held_r, held_u, push,
               offsets, waypoints, beta, use_beta, edges, owner, bounds, a, base_indptr,
               base_indices, data, r_work, u_work, tracks, form, pos, vel,
               k1[0], k1[1], k1[2], k1[3], k1[4])
        for q in range(ny):
            tmp[q] = y[q] + (0.5 * dt) * f1[q]
        _stage(prm, t + 0.5 * dt, sampled, kind, sp, sv, sx, sm, sn, held_r, held_u, push,
               offsets, waypoints, beta, use_beta, edges, owner, bounds, a, base_indptr,
               base_indices, data, r_work, u_work, tracks, form, pos, vel,
               k2[0], k2[1], k2[2], k2[3], k2[4])
        for q in range(ny):
            tmp[q] = y[q] + dt * f2[q]
        _stage(prm, t + dt, sampled, kind, sp, sv, sx, sm, sn, held_r, held_u, push,
               offsets, waypoints, beta, use_beta, edges, owner, bounds, a, base_indptr,
               base_indices, data, r_work, u_work, tracks, form, pos, vel,
               k3[0], k3[1], k3[2], k3[3], k3[4])
        for q in range(ny):
            y[q] = y[q] + (dt / 6.0) * (f0[q] + 2.0 * f1[q] + 2.0 * f2[q] + f3[q])
        for i in range(count):
            if n[i] < N_FLOOR:
                m[i] *= RESCALE
                n[i] *= RESCALE
        if kind == TRACKS:
            _track_positions((step + 1) * dt, tracks, p, v)
    return 0


# --------------------------------------------------------------------------- driver


def _parameters(setup) -> np.ndarray:
    sc = setup.scenario
    prm = np.zeros(N_PARAMS)
    prm[P_DT] = sc.dt
    prm[P_GAMMA], prm[P_NU] = sc.estimator.gamma, sc.estimator.nu
    prm[P_CLAMP] = 1.0 if sc.estimator.clamp else 0.0
    _set_channel(prm, sc.channel.tau, sc.channel.range_max, sc.channel.min_distance)
    prm[P_O0], prm[P_O1], prm[P_O2] = sc.oscillator.params()
    prm[P_KIND] = sc.oscillator.kind
    if sc.identification is not None:
        prm[P_BLOCKED] = sc.identification.blocked_fraction
    else:
        prm[P_BLOCKED] = 0.05
    if setup.kind == "formation":
        prm[P_W], prm[P_PHID] = sc.motion.w, math.radians(sc.motion.bearing_deg)
    if setup.kind == "leader":
        _set_leader(prm, sc.motion)
    return prm


def _csr(base: np.ndarray | None, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if base is None:
        return np.zeros(count + 1, np.int64), np.zeros(0, np.int64), np.zeros(0)
    rows, cols = np.nonzero(base)
    indptr = np.zeros(count + 1, np.int64)
    np.add.at(indptr, rows + 1, 1)
    return np.cumsum(indptr), cols.astype(np.int64), base[rows, cols].copy()


def _full_scan(sc) -> np.ndarray:
    """Ray directions of a full 360° scan, computed exactly as the reference computes them."""
    from .motion import ray_directions

    if getattr(sc.motion, "kind", None) != "leader" or sc.motion.sensor.fov_deg < 360.0:
        return np.zeros((1, 2))
    return np.ascontiguousarray(ray_directions(np.zeros((1, 2)), sc.motion.sensor)[0])


def run_compiled(setup, *, progress=None, record_gains: bool = True):
    """Run ``setup`` through the compiled kernel; returns a ``Trace`` like the reference."""
    from .simulate import State, Trace, _check_finite

    sc = setup.scenario
    count, dim = sc.n_agents, sc.oscillator.dim
    init = setup.initial
    y = np.concatenate([init.p.ravel(), init.v.ravel(), init.x.ravel(), init.m, init.n])
    n_records = setup.n_steps // setup.record_every + 1
    rec = {
        "t": np.zeros(n_records), "p": np.zeros((n_records, count, 2)),
        "v": np.zeros((n_records, count, 2)), "x": np.zeros((n_records, count, dim)),
        "m": np.zeros((n_records, count)), "n": np.zeros((n_records, count)),
        "r": np.zeros((n_records, count)),
        "gains": np.zeros((n_records, count, count) if record_gains else (1, 1, 1)),
        "leader": np.zeros((n_records, 2)),
    }
    obstacles = sc.obstacles
    edges = np.ascontiguousarray(obstacles.edges, dtype=float).reshape(-1, 4)
    owner = np.ascontiguousarray(obstacles.owner, dtype=np.int64)
    bounds = np.ascontiguousarray(obstacles.bounds, dtype=float).reshape(-1, 4)
    waypoints = sc.motion.leader.array() if setup.kind == "leader" else np.zeros((1, 3))
    tracks = setup.track_table if setup.track_table is not None else np.zeros((1, TRACK_TABLE + 10))
    form = _formation_array(sc) if setup.kind == "formation" else np.zeros((count, 5 + count))
    indptr, indices, base_data = _csr(setup.base_gains, count)
    noise = setup.noise if setup.noise is not None else np.zeros((0, 1, 1))
    args = (setup.n_steps, setup.record_every, max(setup.scan_every, 1), setup.exchange_every,
            max(setup.noise_every, 1), KINDS[setup.kind], dim, _parameters(setup), y,
            np.zeros((count, 2)), np.zeros(count), np.zeros((count, 2)),
            np.ascontiguousarray(setup.offsets), np.ascontiguousarray(waypoints),
            edges, owner, bounds, _full_scan(sc), np.ascontiguousarray(noise), indptr, indices,
            base_data,
            base_data.copy(), np.ascontiguousarray(tracks), form, rec["t"], rec["p"], rec["v"], rec["x"], rec["m"], rec["n"],
            rec["r"], rec["gains"], rec["leader"], record_gains)
    chunk = max(1, setup.n_steps // 100)
    for step0 in range(0, setup.n_steps + 1, chunk):
        advance(step0, step0 + chunk, *args)
        done = min(step0 + chunk, setup.n_steps)
        p, v, x = y[:2 * count], y[2 * count:4 * count], y[4 * count:(4 + dim) * count]
        _check_finite(State(p, v, x, y[(4 + dim) * count:(5 + dim) * count],
                            y[(5 + dim) * count:]), done * sc.dt)
        if progress is not None:
            progress(done, setup.n_steps)
    if setup.kind != "leader":
        rec["leader"] = None
    return Trace(sc, **rec, backend="numba")


def _formation_array(sc) -> np.ndarray:
    f = sc.motion
    out = np.zeros((f.n_agents, F_DESIRED + f.n_agents))
    out[:, F_EPS] = f.epsilon()
    out[:, F_C], out[:, F_OMEGA], out[:, F_THETA] = f.params().T
    out[:, F_DESIRED:] = f.desired_matrix()
    return out


# --------------------------------------------------------------------------- sampled coupling


@njit(cache=True)
def chaos_steps(prm: np.ndarray, x: np.ndarray, m: np.ndarray, n: np.ndarray, r: np.ndarray,
                steps: int) -> None:
    """RK4 of the oscillators and estimators over ``steps`` with r held, in place.

    Mirrors :func:`chaoslink.exchange.chaos_steps_numpy`; an agent process runs it on
    its one row, the in-process sampled mode on all rows."""
    count, dim = x.shape
    dt = prm[P_DT]
    y = np.empty(count * (dim + 2))
    ks = np.zeros((4, y.shape[0]))
    tmp = np.empty_like(y)
    for i in range(count):
        for d in range(dim):
            y[i * dim + d] = x[i, d]
        y[count * dim + i] = m[i]
        y[count * (dim + 1) + i] = n[i]
    xs, ms, ns = (tmp[:count * dim].reshape((count, dim)), tmp[count * dim:count * (dim + 1)],
                  tmp[count * (dim + 1):])
    for _ in range(steps):
        for stage in range(4):
            c = 0.0 if stage == 0 else (dt if stage == 3 else 0.5 * dt)
            for q in range(y.shape[0]):
                tmp[q] = y[q] + c * ks[stage - 1, q] if stage > 0 else y[q]
            kq = ks[stage]
            _chaos_rhs(prm, xs, ms, ns, r, kq[:count * dim].reshape((count, dim)),
                       kq[count * dim:count * (dim + 1)], kq[count * (dim + 1):])
        for q in range(y.shape[0]):
            y[q] = y[q] + (dt / 6.0) * (ks[0, q] + 2.0 * ks[1, q] + 2.0 * ks[2, q] + ks[3, q])
        for i in range(count):
            if y[count * (dim + 1) + i] < N_FLOOR:
                y[count * dim + i] *= RESCALE
                y[count * (dim + 1) + i] *= RESCALE
    for i in range(count):
        for d in range(dim):
            x[i, d] = y[i * dim + d]
        m[i] = y[count * dim + i]
        n[i] = y[count * (dim + 1) + i]


@njit(cache=True)
def plant_steps(dt: float, kind: int, p: np.ndarray, v: np.ndarray, accel: np.ndarray,
                t0: float, steps: int, form: np.ndarray) -> None:
    """RK4 of the vehicles (leader or formation kind) over ``steps``, command held; in place.

    Mirrors :func:`chaoslink.exchange.plant_steps_numpy`."""
    count = p.shape[0]
    k = np.zeros((4, count, 4))
    s = np.empty((count, 4))
    for step in range(steps):
        t = t0 + step * dt
        for stage in range(4):
            c = 0.0 if stage == 0 else (dt if stage == 3 else 0.5 * dt)
            for i in range(count):
                for q in range(2):
                    s[i, q] = p[i, q] + c * k[stage - 1, i, q] if stage > 0 else p[i, q]
                    s[i, 2 + q] = v[i, q] + c * k[stage - 1, i, 2 + q] if stage > 0 else v[i, q]
            for i in range(count):
                if kind == LEADER:
                    k[stage, i, 0], k[stage, i, 1] = s[i, 2], s[i, 3]
                else:
                    k[stage, i, 0] = 0.0
                    k[stage, i, 1] = s[i, 3] + _drag(t + c, form, i)
                k[stage, i, 2], k[stage, i, 3] = accel[i, 0], accel[i, 1]
        for i in range(count):
            for q in range(2):
                p[i, q] = p[i, q] + (dt / 6.0) * (k[0, i, q] + 2.0 * k[1, i, q]
                                                  + 2.0 * k[2, i, q] + k[3, i, q])
                v[i, q] = v[i, q] + (dt / 6.0) * (k[0, i, 2 + q] + 2.0 * k[1, i, 2 + q]
                                                  + 2.0 * k[2, i, 2 + q] + k[3, i, 2 + q])


def warm(setup, *, chaos: bool = True, plant: bool = True, channel: bool = True,
         control: bool = True) -> None:
    """Call the per-period steps once on throwaway copies: compiles them, or loads them
    from numba's cache, before a swarm process needs them (done in its first period, the
    loading alone made a real-time period 0.1-1 s late). ``channel``: :func:`gains`;
    ``plant``, of the leader kind: its range finder's :func:`scan` too; ``control``, of
    that kind: :func:`leader_control` and :func:`repulsion`."""
    init = setup.initial
    if control and setup.kind == "leader":
        leader_control(0.0, init.p, init.v, np.zeros_like(init.p), setup.offsets,
                       setup.scenario.motion)
        sensor = setup.scenario.motion.sensor
        repulsion(np.full((len(init.p), sensor.n_rays), sensor.max_range),
                  ray_directions(init.v, sensor), setup.scenario.motion)
    if channel:
        sc = setup.scenario
        gains(init.p, sc.obstacles, sc.channel)
        gains(init.p, sc.obstacles, sc.channel, np.zeros((len(init.p), len(init.p))))
    if chaos:
        chaos_steps(_parameters(setup), init.x[:1].copy(), init.m[:1].copy(),
                    init.n[:1].copy(), np.zeros(1), 1)
    if plant:
        sc = setup.scenario
        form = _formation_array(sc) if setup.kind == "formation" else np.zeros((1, 6))
        plant_steps(sc.dt, LEADER, init.p[:1].copy(), init.v[:1].copy(), np.zeros((1, 2)), 0.0,
                    1, form[:1])
        if setup.kind == "leader":
            scan(init.p, init.v, sc.motion.sensor, sc.obstacles)
