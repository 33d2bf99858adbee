"""The exceptions chaoslink raises, in one place.

    ChaoslinkError                     anything chaoslink raises on purpose
     ├── ScenarioError (ValueError)    a scenario file or parameter is wrong; says the fix
     ├── RecordingError (ValueError)   a run directory or .rrd does not follow the layout
     └── SimulationError (ArithmeticError)  the state of a run became non-finite

Local misuse (a bad scenario, a bad argument) is a ``ScenarioError``; data that
came from outside and cannot be read (a foreign or truncated recording) is a
``RecordingError``.
"""

from __future__ import annotations


class ChaoslinkError(Exception):
    """Base class of every error chaoslink raises on purpose."""


class ScenarioError(ChaoslinkError, ValueError):
    """A scenario (file, built-in name or parameter) is invalid.

    ``key`` is the dotted path of the offending setting (``channel.tau``), ``fix``
    a sentence telling the user what to change; ``source`` names the file.
    """

    def __init__(self, message: str, *, key: str | None = None, fix: str | None = None,
                 source: str | None = None) -> None:
        self.message = message
        self.key = key
        self.fix = fix
        self.source = source
        super().__init__(self._render())

    def _render(self) -> str:
        where = ": ".join(part for part in (self.source, self.key) if part)
        text = f"{where}: {self.message}" if where else self.message
        return f"{text} (fix: {self.fix})" if self.fix else text

    def located(self, *, source: str | None = None, prefix: str | None = None) -> ScenarioError:
        """The same error, attributed to a file and/or nested under a key prefix."""
        key = ".".join(part for part in (prefix, self.key) if part) or None
        return ScenarioError(self.message, key=key, fix=self.fix, source=source or self.source)


class RecordingError(ChaoslinkError, ValueError):
    """A recording or run directory cannot be read back."""


class SimulationError(ChaoslinkError, ArithmeticError):
    """A run diverged: some state became NaN or infinite (named with time and agent)."""

    def __init__(self, message: str, *, t: float, agent: int) -> None:
        self.t = t
        self.agent = agent
        super().__init__(message)
