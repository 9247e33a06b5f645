"""The package's exceptions.

Every error that bad input, an infeasible problem or a failing external tool can cause
is a :class:`BimodalError`. The CLI prints such an error as one line and exits non-zero;
anything else is a bug and shows a traceback.
"""

from __future__ import annotations

__all__ = [
    "BimodalError",
    "InputError",
    "DataError",
    "LatencyModelError",
    "InfeasibleError",
    "SolverError",
    "SumoError",
    "CalibrationCacheError",
    "ValidationCacheError",
]


class BimodalError(Exception):
    """Base class of every error the package raises on purpose.

    Parameters
    ----------
    message
        One line: what is wrong, with the values, naming Python parameters (never CLI flags).
    parameter
        The Python parameter (or scenario field) at fault, if one is; the CLI translates it
        into its flag.
    **values
        The values involved, kept as attributes in :attr:`values` for callers.
    """

    exit_code: int = 1

    def __init__(self, message: str = "", *, parameter: str | None = None, **values: object) -> None:
        super().__init__(message)
        self.parameter = parameter
        self.values = dict(values)

    def __reduce__(self):
        # keep parameter and values across processes (pool workers send errors back pickled)
        return (_rebuild, (type(self), self.args, self.__dict__))


def _rebuild(cls: type, args: tuple, state: dict) -> "BimodalError":
    err = cls.__new__(cls)
    Exception.__init__(err, *args)
    err.__dict__.update(state)
    return err


class InputError(BimodalError, ValueError):
    """Bad user input: a file, field or value that is not what was expected.

    The message names the file (and line or field) and what was expected.
    """

    exit_code = 2


class DataError(BimodalError):
    """A dataset cannot be found, downloaded or verified (hash mismatch, offline)."""

    exit_code = 3


class LatencyModelError(InputError):
    """A latency model that is malformed or violates the convexity conditions."""


class InfeasibleError(BimodalError):
    """The problem has no feasible point; the message says which constraint and by how much."""

    exit_code = 4


class SolverError(BimodalError):
    """A solver backend failed, is not installed, or returned an unverified solution."""

    exit_code = 5


class SumoError(BimodalError):
    """SUMO is missing, or a simulation failed."""

    exit_code = 6


class CalibrationCacheError(BimodalError):
    """A record in a calibration cache is corrupt or belongs to another sweep."""

    exit_code = 7


class ValidationCacheError(BimodalError):
    """A record in a validation cache is corrupt or belongs to another set-up."""

    exit_code = 7
