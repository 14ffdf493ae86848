"""Exceptions raised by simtune.

Every error names the offending value, so that a message read in a terminal next to a robot is
enough to know what to fix. All of them derive from :class:`SimtuneError`; the ones about bad
arguments also derive from :class:`ValueError` (or :class:`KeyError`) so generic handlers work.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from simtune.loop import Result


class SimtuneError(Exception):
    """Base class of every simtune error."""


class InvalidValueError(SimtuneError, ValueError):
    """An observed value is not a finite real number."""


class ShapeError(SimtuneError, ValueError):
    """An array has the wrong shape (for example a theta of the wrong dimension)."""


class OutOfBoundsError(SimtuneError, ValueError):
    """A parameter vector lies outside the search bounds."""


class UnknownQueryError(SimtuneError, KeyError):
    """A query id was told that the optimizer never issued (or is not the pending one)."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


class AlreadyToldError(SimtuneError, ValueError):
    """A query id was told twice."""


class EvaluationError(SimtuneError, RuntimeError):
    """An information source failed to return a usable value."""

    #: The evaluations told before the failure (set by the loop that raises the error).
    result: Result


class ReplayError(SimtuneError, RuntimeError):
    """Replaying stored events did not reproduce the stored queries."""


class MissingDependencyError(SimtuneError, ImportError):
    """An optional dependency of a feature is not installed, or too old; the message names it
    and the extra that installs it (for example ``pip install 'simtune[report]'``)."""


class CommitmentInfeasibleWarning(UserWarning):
    """The HCI commitment can never hold with the given Lipschitz constant and step size."""
