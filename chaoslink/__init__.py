"""chaoslink: decentralized topology identification of mobile swarms from synchronized chaos.

Each platform carries a chaotic oscillator and transmits H(x); what it receives is
the superposition of the others weighted by the channel gains. An adaptive law run
by each platform alone makes its σ_i converge to 1/Σ_j A_ij, from which it detects
links lost and gained. See the README for the equations and the command line.
"""

from .channel import Channel, gains, line_of_sight, true_sigma
from .errors import ChaoslinkError, RecordingError, ScenarioError, SimulationError
from .estimator import Estimator
from .geometry import Obstacles
from .metrics import Samples, summarize
from .motion import Leader, Motion, RangeSensor
from .oscillators import Harmonic, Lorenz, Rossler
from .scenario import Agents, Scenario, builtin_names, load, loads, with_overrides
from .simulate import Trace, prepare, simulate
from .topology import Detector, Event, EventDetector, detect_events, score_events

__version__ = "0.1.0"

__all__ = [
    "Agents",
    "Channel",
    "ChaoslinkError",
    "Detector",
    "Estimator",
    "Event",
    "EventDetector",
    "Harmonic",
    "Leader",
    "Lorenz",
    "Motion",
    "Obstacles",
    "RangeSensor",
    "RecordingError",
    "Rossler",
    "Samples",
    "Scenario",
    "ScenarioError",
    "SimulationError",
    "Trace",
    "__version__",
    "builtin_names",
    "detect_events",
    "gains",
    "line_of_sight",
    "load",
    "loads",
    "prepare",
    "score_events",
    "simulate",
    "summarize",
    "true_sigma",
    "with_overrides",
]
