"""The in-process simulator: all N agents as arrays, one fixed-step RK4 loop.

Theory of operation
-------------------
The joint state is (p, v, x, m, n): positions and velocities of the platforms,
oscillator states and the estimator's two averages. Each step of length dt is
one classical RK4 step of the joint system. What is re-evaluated inside a step
depends on the coupling mode:

* **continuous** — the gains A(p) and the received signal r = A·H(x) are
  recomputed at every RK stage, as are the leader attraction and damping; this
  is the paper's model.
* **sampled** — at every exchange (every k steps) the gains, r and the control
  command u are computed once and held for the k steps; this is exactly what
  the distributed swarm does, where r arrives as a message each exchange period
  and the vehicle flies the last setpoint until the next one.

In both modes the range finder sweeps every ``sensor.period`` and its repulsion
F_O is held between sweeps (a scanner has a scan rate), and shadowing noise β
is redrawn every ``channel.noise_period``. The order of the per-step updates
(sweep, noise, exchange, record, step) is the contract the compiled kernel
(:mod:`chaoslink.kernel`) follows, so both give the same trajectories.

The recorded ``Trace`` holds the state every ``record_interval``, the signal r
each agent had at that time and the true gains A at that time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import estimator as est_mod
from .channel import gains as channel_gains
from .channel import true_sigma
from .errors import SimulationError
from .formation import control as formation_control
from .formation import drag
from .integrate import rk4_step
from .motion import Motion, control, leader_center, repulsion, scan
from .oscillators import attractor_samples, output
from .scenario import Scenario
from .topology import estimated_distances, three_node_adjacency
from .tracks import Tracks
from .tracks import positions as track_positions

Progress = Callable[[int, int], None]


class State(NamedTuple):
    """The joint state: p, v (N, 2); x (N, dim); m, n (N,)."""

    p: np.ndarray
    v: np.ndarray
    x: np.ndarray
    m: np.ndarray
    n: np.ndarray


@dataclass(frozen=True)
class Setup:
    """A scenario turned into arrays: initial state, step counts and noise draws."""

    scenario: Scenario
    initial: State
    offsets: np.ndarray
    n_steps: int
    record_every: int
    scan_every: int
    exchange_every: int
    noise_every: int
    base_gains: np.ndarray | None = None
    noise: np.ndarray | None = None
    track_table: np.ndarray | None = None

    @property
    def kind(self) -> str:
        """"static", "leader", "tracks" or "formation"."""
        motion = self.scenario.motion
        return "static" if motion is None else motion.kind

    @property
    def moving(self) -> bool:
        return self.scenario.motion is not None


def prepare(scenario: Scenario) -> Setup:
    """Draw every random quantity of the run from one generator seeded by the scenario."""
    rng = np.random.default_rng(scenario.seed)
    agents = scenario.agents
    count = agents.count
    x0 = _initial_oscillators(scenario, rng)
    p0 = np.array(agents.positions, dtype=float)
    if agents.jitter > 0:
        p0 = p0 + rng.uniform(-agents.jitter, agents.jitter, size=p0.shape)
    v0 = (np.zeros((count, 2)) if agents.velocities is None
          else np.array(agents.velocities, dtype=float))
    offsets = (np.zeros((count, 2)) if agents.offsets is None
               else np.array(agents.offsets, dtype=float))
    n_steps = scenario.steps("duration", scenario.duration)
    exchange = scenario.exchange_steps
    motion = scenario.motion
    table = motion.table() if isinstance(motion, Tracks) else None
    if table is not None:
        p0, v0 = track_positions(0.0, table)
    scan_every = (scenario.steps("motion.sensor.period", motion.sensor.period)
                  if isinstance(motion, Motion) else 0)
    noise_every = 0
    noise = None
    if scenario.channel.noise_std > 0:
        noise_every = scenario.steps("channel.noise_period", scenario.channel.noise_period)
        draws = n_steps // noise_every + 1
        noise = _noise_table(rng, draws, count, scenario.channel.noise_std)
    base = None if motion else channel_gains(p0, scenario.obstacles, scenario.channel)
    initial = State(p0, v0, x0, agents.initial_m(), agents.initial_n())
    return Setup(scenario, initial, offsets, n_steps,
                 scenario.steps("record_interval", scenario.record_interval),
                 scan_every, exchange, noise_every, base, noise, table)


def _initial_oscillators(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    agents, osc = scenario.agents, scenario.oscillator
    if agents.x0 == "attractor":
        return attractor_samples(osc, agents.count, rng)
    if agents.x0 == "near":
        centre = attractor_samples(osc, 1, rng)[0]
        return centre + rng.normal(0.0, agents.x0_spread, size=(agents.count, osc.dim))
    return np.array(agents.x0, dtype=float)


def _noise_table(rng: np.random.Generator, draws: int, count: int, std: float) -> np.ndarray:
    """(draws, N, N) symmetric relative perturbations β, one matrix per noise period."""
    i, j = np.triu_indices(count, k=1)
    table = np.zeros((draws, count, count))
    values = rng.normal(0.0, std, size=(draws, len(i)))
    table[:, i, j] = values
    table[:, j, i] = values
    return table


@dataclass
class Trace:
    """What a run produced, sampled every ``record_interval``.

    ``t`` (T,); ``p``, ``v`` (T, N, 2); ``x`` (T, N, dim); ``m``, ``n``, ``r`` (T, N);
    ``gains`` (T, N, N) the true A at each sample; ``leader`` (T, 2) or None.
    """

    scenario: Scenario
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    x: np.ndarray
    m: np.ndarray
    n: np.ndarray
    r: np.ndarray
    gains: np.ndarray
    leader: np.ndarray | None
    backend: str = "numpy"
    extras: dict = field(default_factory=dict)

    @property
    def h(self) -> np.ndarray:
        return self.x[..., 0]

    @property
    def sigma(self) -> np.ndarray:
        return est_mod.sigma(self.m, self.n, self.scenario.estimator)

    @property
    def sigma_true(self) -> np.ndarray:
        return true_sigma(self.gains)

    @property
    def isolated(self) -> np.ndarray:
        return est_mod.isolated(self.r)

    @property
    def rho(self) -> np.ndarray:
        """ρ = H(x)/r; NaN-free: 0 where the agent receives nothing (see ``isolated``)."""
        safe = np.where(self.r == 0.0, 1.0, self.r)
        return np.where(self.r == 0.0, 0.0, self.h / safe)

    @property
    def neighbours(self) -> np.ndarray:
        """(T, N) ground-truth neighbour count: links with a non-zero gain."""
        return (self.gains > 0).sum(axis=-1)


class _Held(NamedTuple):
    """Quantities held between their updates (see the module docstring)."""

    push: np.ndarray
    beta: np.ndarray | None
    a: np.ndarray | None
    r: np.ndarray
    u: np.ndarray


def run_reference(setup: Setup, *, progress: Progress | None = None) -> Trace:
    """The readable NumPy simulator; the compiled kernel must reproduce it."""
    sc = setup.scenario
    dt = sc.dt
    count = sc.n_agents
    state = setup.initial
    zeros = np.zeros((count, 2))
    held = _Held(zeros, None, setup.base_gains, np.zeros(count), zeros)
    n_records = setup.n_steps // setup.record_every + 1
    rec = _allocate(n_records, count, sc.oscillator.dim, setup.kind == "leader")
    report = max(1, setup.n_steps // 200)
    for step in range(setup.n_steps + 1):
        t = step * dt
        held = _update_held(setup, step, t, state, held)
        if step % setup.record_every == 0:
            _record(rec, step // setup.record_every, setup, t, state, held)
        if step == setup.n_steps:
            break
        state = rk4_step(_field(setup, held), t, state, dt)
        state = state._replace(**dict(zip(("m", "n"), est_mod.renormalize(state.m, state.n))))
        if setup.track_table is not None:
            p, v = track_positions((step + 1) * dt, setup.track_table)
            state = state._replace(p=p, v=v)
        if progress is not None and (step + 1) % report == 0:
            _check_finite(state, t + dt)
            progress(step + 1, setup.n_steps)
    _check_finite(state, setup.n_steps * dt)
    return Trace(sc, **rec, backend="numpy")


def _update_held(setup: Setup, step: int, t: float, state: State, held: _Held) -> _Held:
    sc = setup.scenario
    if setup.kind == "leader" and step % setup.scan_every == 0:
        ranges, directions = scan(state.p, state.v, sc.motion.sensor, sc.obstacles)
        held = held._replace(push=repulsion(ranges, directions, sc.motion))
    if setup.noise is not None and step % setup.noise_every == 0:
        beta = setup.noise[step // setup.noise_every]
        held = held._replace(beta=beta)
        if not setup.moving:
            held = held._replace(a=setup.base_gains * np.maximum(1.0 + beta, 0.0))
    if setup.exchange_every and step % setup.exchange_every == 0:
        a = _gains_now(setup, state.p, held)
        held = held._replace(r=a @ output(state.x), u=_command(setup, t, state, held))
    return held


def _command(setup: Setup, t: float, s: State, held: _Held) -> np.ndarray:
    """The acceleration command of every platform (zero where nothing is controlled)."""
    sc = setup.scenario
    if setup.kind == "leader":
        return control(t, s.p, s.v, held.push, setup.offsets, sc.motion)
    if setup.kind == "formation":
        return formation_command(s.p, est_mod.sigma(s.m, s.n, sc.estimator), sc)
    return np.zeros_like(s.p)


def formation_command(p: np.ndarray, sigma: np.ndarray, sc: Scenario) -> np.ndarray:
    """(N, 2) commands of the formation law from the broadcast σ and true bearings."""
    blocked = sc.identification.blocked_fraction if sc.identification else 0.05
    d_hat, linked = estimated_distances(three_node_adjacency(sigma), sc.channel.tau, blocked)
    u = formation_control(p, d_hat, linked, sc.motion) * sc.motion.epsilon()
    return np.stack([np.zeros_like(u), u], axis=1)


def _gains_now(setup: Setup, p: np.ndarray, held: _Held) -> np.ndarray:
    if not setup.moving:
        return held.a
    sc = setup.scenario
    return channel_gains(p, sc.obstacles, sc.channel, held.beta)


def _field(setup: Setup, held: _Held) -> Callable[[float, State], State]:
    sc = setup.scenario
    zeros = np.zeros_like(setup.initial.p)

    def f(t: float, s: State) -> State:
        p = s.p if setup.track_table is None else track_positions(t, setup.track_table)[0]
        if setup.exchange_every:
            r, u = held.r, held.u
        else:
            r = _gains_now(setup, p, held) @ output(s.x)
            u = _command(setup, t, s, held)
        dx, dm, dn = est_mod.rhs(sc.oscillator, sc.estimator, s.x, s.m, s.n, r)
        if setup.kind == "leader":
            return State(s.v, u, dx, dm, dn)
        if setup.kind == "formation":
            dz = s.v[:, 1] + drag(t, sc.motion)
            return State(np.stack([np.zeros_like(dz), dz], axis=1), u, dx, dm, dn)
        return State(zeros, zeros, dx, dm, dn)  # fixed, or tracks (set after each step)

    return f


def _allocate(n_records: int, count: int, dim: int, moving: bool) -> dict[str, np.ndarray | None]:
    return {
        "t": np.zeros(n_records),
        "p": np.zeros((n_records, count, 2)),
        "v": np.zeros((n_records, count, 2)),
        "x": np.zeros((n_records, count, dim)),
        "m": np.zeros((n_records, count)),
        "n": np.zeros((n_records, count)),
        "r": np.zeros((n_records, count)),
        "gains": np.zeros((n_records, count, count)),
        "leader": np.zeros((n_records, 2)) if moving else None,
    }


def _record(rec: dict, k: int, setup: Setup, t: float, state: State, held: _Held) -> None:
    a = _gains_now(setup, state.p, held)
    rec["t"][k] = t
    rec["p"][k], rec["v"][k], rec["x"][k] = state.p, state.v, state.x
    rec["m"][k], rec["n"][k] = state.m, state.n
    rec["r"][k] = held.r if setup.exchange_every else a @ output(state.x)
    rec["gains"][k] = a
    if rec["leader"] is not None:
        rec["leader"][k] = leader_center(t, setup.scenario.motion.leader)


def _check_finite(state: State, t: float) -> None:
    for name, value in zip(State._fields, state):
        bad = ~np.isfinite(value)
        if bad.any():
            agent = int(np.argwhere(bad)[0][0])
            raise SimulationError(f"the state {name} of agent {agent} became non-finite by "
                                  f"t = {t:g}", t=t, agent=agent)


def run_sampled(setup: Setup, *, compiled: bool, progress: Progress | None = None) -> Trace:
    """Sampled coupling: the swarm's exchange, period by period (see :mod:`chaoslink.exchange`).

    Every ``exchange_period`` the plant reports, the medium forms r from what the agents
    transmitted, the agents command their vehicles; then agents and vehicles integrate
    one period with those values held. ``compiled`` picks the numba or NumPy steps of the
    integration; the exchange's own (gains, scan, control, push) are the kernel's either
    way, as in every process of the swarm (the one rule).
    """
    from . import exchange as ex

    sc = setup.scenario
    k_ex = setup.exchange_every
    period = k_ex * sc.dt  # t_k = k·period, as every process of the swarm computes it
    ticks = setup.n_steps // k_ex
    rec_ticks = setup.record_every // k_ex
    scan_ticks = max(1, setup.scan_every // k_ex) if setup.kind == "leader" else 0
    noise_ticks = max(1, setup.noise_every // k_ex) if setup.noise is not None else 0
    s0 = setup.initial
    p, v, x, m, n = (np.array(a, dtype=float) for a in s0)
    count = sc.n_agents
    rec = _allocate(ticks // rec_ticks + 1, count, sc.oscillator.dim, setup.kind == "leader")
    push = np.zeros((count, 2))
    steps = _compiled_steps(setup) if compiled else None
    report = max(1, ticks // 200)
    for tick in range(ticks + 1):
        t = tick * period
        if scan_ticks and tick % scan_ticks == 0:
            push = ex.sensed_push(p, v, sc)
        beta = (setup.noise[(tick * k_ex) // setup.noise_every] if noise_ticks else None)
        p_medium = ex.plant_positions(p, sc) if setup.moving else p
        h_tx, sigma_tx = ex.transmit(x, m, n, sc)
        if setup.moving:
            r_rx, a = ex.medium_signal(p_medium, h_tx, sc, beta)
        else:
            a = setup.base_gains if beta is None else setup.base_gains * np.maximum(1.0 + beta,
                                                                                    0.0)
            r_rx = ex.f32(a @ h_tx)
        relay = ex.medium_relay(p_medium, sigma_tx) if setup.kind == "formation" else None
        cmd = ex.command(sc, t, t + period, ex.telemetry(p, v), push, setup.offsets, relay)
        if tick % rec_ticks == 0:
            k = tick // rec_ticks
            rec["t"][k] = t
            rec["p"][k], rec["v"][k], rec["x"][k] = p, v, x
            rec["m"][k], rec["n"][k], rec["r"][k], rec["gains"][k] = m, n, r_rx, a
            if rec["leader"] is not None:
                rec["leader"][k] = ex.leader_of(sc, t)
        if tick == ticks:
            break
        if compiled:
            steps(x, m, n, r_rx, p, v, cmd, t)
        else:
            x, m, n = ex.chaos_steps_numpy(x, m, n, r_rx, k_ex, sc)
            p, v = ex.plant_steps_numpy(p, v, cmd, t, k_ex, sc)
        if progress is not None and (tick + 1) % report == 0:
            _check_finite(State(p, v, x, m, n), t)
            progress((tick + 1) * k_ex, setup.n_steps)
    _check_finite(State(p, v, x, m, n), ticks * period)
    return Trace(sc, **rec, backend="numba" if compiled else "numpy")


def _compiled_steps(setup: Setup):
    from . import kernel as K

    sc = setup.scenario
    prm = K._parameters(setup)
    form = K._formation_array(sc) if setup.kind == "formation" else np.zeros((1, 6))
    kind = K.KINDS[setup.kind]
    k_ex = setup.exchange_every

    def steps(x, m, n, r, p, v, cmd, t):
        K.chaos_steps(prm, x, m, n, np.ascontiguousarray(r), k_ex)
        if setup.kind in ("leader", "formation"):
            K.plant_steps(sc.dt, kind, p, v, np.ascontiguousarray(cmd.accel), t, k_ex, form)
        elif setup.kind == "tracks":
            p[:], v[:] = cmd.position, cmd.velocity

    return steps


def simulate(scenario: Scenario, *, backend: str = "auto",
             progress: Progress | None = None) -> Trace:
    """Run ``scenario`` in process. ``backend``: "numba", "numpy" or "auto" (numba if present)."""
    setup = prepare(scenario)
    if backend == "auto":
        backend = "numba" if _numba_available() else "numpy"
    if backend not in ("numpy", "numba"):
        raise ValueError(f"unknown backend {backend!r}: use 'numba', 'numpy' or 'auto'")
    if setup.exchange_every:
        return run_sampled(setup, compiled=backend == "numba", progress=progress)
    if backend == "numpy":
        return run_reference(setup, progress=progress)
    if backend == "numba":
        from .kernel import run_compiled
        return run_compiled(setup, progress=progress)
    raise ValueError(f"unknown backend {backend!r}: use 'numba', 'numpy' or 'auto'")


def _numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True
