"""Sampled coupling: what the vehicles, the channel and the agents exchange each period.

Theory of operation
-------------------
In the distributed swarm three kinds of process meet once per exchange period T:

* the **plant** (or a real vehicle) reports position, velocity and a range scan to
  its agent and its position to the channel emulator, then flies the last command
  for T;
* the **medium** (channel emulator) combines every agent's transmitted H(x_j) into
  r_i = Σ_j A_ij H(x_j) with gains from the positions it was told, and relays the
  broadcast σ_j and the bearings the formation law needs;
* each **agent** turns r_i and its telemetry into a command and integrates its
  oscillator and estimator over T with r_i held.

This module holds those steps as pure functions, each applying the precision of the
message that carries its inputs (:mod:`chaoslink.wire`). ``run_sampled`` calls them
in the order the swarm's clock does, so an in-process sampled run and a lockstep swarm
of the same scenario and seed produce the same trajectories. The plant and agent
integrations over one period are RK4 steps of the decoupled subsystems, compiled
(:mod:`chaoslink.kernel`) or in NumPy.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

import numpy as np

from . import estimator as est_mod
from .formation import bearings as formation_bearings
from .formation import control_from_bearings as formation_control
from .formation import drag
from .kernel import gains as compiled_gains
from .kernel import leader_control as compiled_control
from .kernel import repulsion as compiled_repulsion
from .kernel import scan as compiled_scan
from .motion import leader_center
from .oscillators import output
from .topology import estimated_distances, three_node_adjacency
from .tracks import positions as track_positions
from .wire import Site, f32, medium_positions, scan_wire

# Real time: a late or lost sample (an agent's H at the emulator, r at the agent) is
# replaced by the latest one for at most this many time units, then taken as silent
# (H = 0: that agent contributes nothing; r = 0: the oscillator runs uncoupled and
# σ = m/n stays put). Held on longer, a stale value biases everyone's estimate: one r
# held while the emulator is down drives σ to mean(h)/r, about 0.
HOLD_TIME = 0.25

# Real time: the vehicles' telemetry (to its agent) and positions (to the emulator) come at
# this rate, in Hz of the vehicle's clock (never faster than the exchange), and each fix is
# dead-reckoned to when it is used, for at most RECKON_INTERVALS of its intervals
# (chaoslink.agent, sitl.medium). Lockstep takes every period's, stamped t_k.
TELEMETRY_RATE = 20.0
RECKON_INTERVALS = 2

# Real time: an agent streams its setpoints at this rate at least, in Hz of the vehicle's
# clock, each flown until the next (what a companion computer streams to an autopilot:
# PX4's offboard mode needs more than 2 Hz, ArduPilot's GUIDED holds after 3 s without).
# Lockstep, the formation law and tracks: every period's.
SETPOINT_RATE = 20.0


def _checked_rate(rate: float, what: str) -> None:
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"{what} must be a positive number of Hz, got {rate!r}")


def fix_interval(kind: str, period: float, lockstep: bool, rate: float,
                 what: str = "telemetry rate") -> tuple[float, bool]:
    """The interval (vehicle s) between the fixes asked for at ``rate`` Hz, and whether
    they are dead-reckoned: every period, as they are, in lockstep and for the formation
    kind (its SITL vehicles report a velocity that is not their position's rate: the
    paper's drift); else at ``rate``, never faster than the exchange, carried on."""
    _checked_rate(rate, what)
    if lockstep or kind == "formation":
        return period, False
    return max(period, 1.0 / rate), True


def setpoint_every(kind: str, period: float, lockstep: bool, rate: float) -> int:
    """The periods from one of an agent's setpoints to the next at ``rate`` Hz: as many
    as fit in 1/rate (never fewer setpoints than the rate, never more than one a period);
    one in lockstep, for the formation kind (the paper's law on each period's relay) and
    for tracks (a position setpoint is where the vehicle is at the next period)."""
    _checked_rate(rate, "setpoint rate")
    if lockstep or kind in ("formation", "tracks"):
        return 1
    return max(1, math.floor(1.0 / (rate * period) + 1e-9))


def hold_periods(period: float) -> int:
    """The periods a sample may be held over (HOLD_TIME), at least one."""
    return max(1, int(HOLD_TIME / period + 1e-9))


class Telemetry(NamedTuple):
    """What an agent knows of its vehicle: LOCAL_POSITION_NED, as float32."""

    p: np.ndarray
    v: np.ndarray


class Relay(NamedTuple):
    """What the medium relays besides r: the broadcast σ_j and the bearings φ_ij."""

    sigma: np.ndarray
    bearings: np.ndarray


class Command(NamedTuple):
    """A setpoint: acceleration (leader, formation) or position + velocity (tracks)."""

    accel: np.ndarray
    position: np.ndarray | None = None
    velocity: np.ndarray | None = None


def site_of(scenario) -> Site:
    return scenario.site if getattr(scenario, "site", None) is not None else Site()


# --------------------------------------------------------------------------- the plant


def telemetry(p: np.ndarray, v: np.ndarray) -> Telemetry:
    return Telemetry(f32(p), f32(v))


def sensed_push(p: np.ndarray, v: np.ndarray, scenario) -> np.ndarray:
    """F_O from a sweep of the true geometry, as OBSTACLE_DISTANCE delivers the ranges."""
    motion = scenario.motion
    ranges, directions = compiled_scan(p, v, motion.sensor, scenario.obstacles)
    return compiled_repulsion(scan_wire(ranges, motion.sensor.max_range), directions, motion)


def plant_positions(p: np.ndarray, scenario) -> np.ndarray:
    """The positions the medium works with (GLOBAL_POSITION_INT)."""
    return medium_positions(p, site_of(scenario))


# --------------------------------------------------------------------------- the medium


def medium_signal(p_medium: np.ndarray, h_tx: np.ndarray, scenario,
                  beta: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(r delivered to every agent, the gains used) from transmitted H."""
    a = compiled_gains(p_medium, scenario.obstacles, scenario.channel, beta)
    return f32(a @ h_tx), a


def medium_relay(p_medium: np.ndarray, sigma_tx: np.ndarray) -> Relay:
    return Relay(f32(sigma_tx), f32(formation_bearings(p_medium)))


# --------------------------------------------------------------------------- the agents


def transmit(x: np.ndarray, m: np.ndarray, n: np.ndarray, scenario) -> tuple[np.ndarray,
                                                                            np.ndarray]:
    """(H(x_i), σ_i) as they go on the air."""
    return f32(output(x)), f32(est_mod.sigma(m, n, scenario.estimator))


_ON_AIR = struct.Struct("<2f")  # (H, σ) as the float32 fields that carry them


def transmit_one(x: np.ndarray, m: np.ndarray, n: np.ndarray, scenario) -> tuple[float, float]:
    """``transmit`` of a swarm of one (an agent's own state: shapes (1, dim), (1,), (1,)),
    as two Python floats with the same bits: on one element NumPy's calls cost more
    than the arithmetic, in every period of every agent."""
    h = x.item(0)  # H(x) = x1 (oscillators.output)
    sigma = est_mod.sigma_one(m.item(0), n.item(0), scenario.estimator)
    try:
        return _ON_AIR.unpack(_ON_AIR.pack(h, sigma))
    except OverflowError:  # beyond float32's range: inf, as NumPy's cast (f32) has it
        h32, sigma32 = f32(np.array([h, sigma])).tolist()
        return h32, sigma32


def command(scenario, t: float, t_next: float, telem: Telemetry, push: np.ndarray,
            offsets: np.ndarray, relay: Relay | None, rows: slice = slice(None)) -> Command:
    """Every agent's setpoint (``rows`` selects the agents computed, e.g. one agent)."""
    motion = scenario.motion
    kind = getattr(motion, "kind", "static")
    count = telem.p.shape[0]
    if kind == "leader":
        return Command(f32(compiled_control(t, telem.p, telem.v, push, offsets, motion)))
    if kind == "formation":
        blocked = scenario.identification.blocked_fraction if scenario.identification else 0.05
        d_hat, linked = estimated_distances(three_node_adjacency(relay.sigma),
                                            scenario.channel.tau, blocked)
        u = formation_control(relay.bearings, d_hat, linked, motion) * motion.epsilon()
        accel = np.stack([np.zeros(len(u)), f32(u)], axis=1)
        return Command(accel[rows])
    if kind == "tracks":
        p_next, v_next = track_positions(t_next, motion.table())
        return Command(np.zeros((count, 2)), f32(p_next[rows]), f32(v_next[rows]))
    return Command(np.zeros((count, 2)))


# --------------------------------------------------------------------------- one period


def chaos_steps_numpy(x, m, n, r, steps: int, scenario):
    """RK4 of the oscillators and estimators over ``steps`` with r held (reference)."""
    from .integrate import rk4_step

    osc, est = scenario.oscillator, scenario.estimator

    def f(_t, s):
        return est_mod.rhs(osc, est, s[0], s[1], s[2], r)

    s = (x, m, n)
    for _ in range(steps):
        s = rk4_step(f, 0.0, s, scenario.dt)
        s = (s[0], *est_mod.renormalize(s[1], s[2]))
    return s


def plant_steps_numpy(p, v, cmd: Command, t0: float, steps: int, scenario):
    """RK4 of the vehicles over ``steps`` with the command held (reference)."""
    from .integrate import rk4_step

    kind = getattr(scenario.motion, "kind", "static")
    if kind == "tracks":
        return cmd.position.copy(), cmd.velocity.copy()
    if kind == "static":
        return p, v
    dt = scenario.dt

    def f(t, s):
        if kind == "leader":
            return (s[1], cmd.accel)
        dz = s[1][:, 1] + drag(t, scenario.motion)
        return (np.stack([np.zeros_like(dz), dz], axis=1), cmd.accel)

    s = (p, v)
    for k in range(steps):
        s = rk4_step(f, t0 + k * dt, s, dt)
    return s


def leader_of(scenario, t: float) -> np.ndarray | None:
    motion = scenario.motion
    return leader_center(t, motion.leader) if getattr(motion, "kind", None) == "leader" else None
