"""Exceptions raised by lmpcil.

Every user-facing error is a subclass of :class:`LmpcilError`, and also of the matching builtin
(``ValueError`` for bad input, ``RuntimeError`` for solver failures), so callers can catch either.
"""

from __future__ import annotations


class LmpcilError(Exception):
    """Base class of all lmpcil errors."""


class InvalidInputError(LmpcilError, ValueError):
    """An argument has the wrong shape, dtype, value range, or contains NaN/inf."""


class DataFormatError(LmpcilError, ValueError):
    """A data file (track, demonstration) is malformed; the message names file and field."""


class MissingFileError(LmpcilError, FileNotFoundError):
    """A file the call needs (a track, a demonstration lap) does not exist; the message names
    it and says what was expected there."""


class UnknownOptionError(LmpcilError, ValueError):
    """An option string is not one of the accepted values; the message lists them."""


class SolverError(LmpcilError, RuntimeError):
    """A numerical solver did not return a usable solution (status is in the message)."""


class InfeasibleError(SolverError):
    """A hard-constrained MPC problem has no feasible solution.

    Attributes
    ----------
    batch_index : int
        Index of the first infeasible batch element.
    state : list[float]
        The current state of that element.
    rows : list[str]
        Human-readable names of the constraint rows that the solver's infeasibility certificate
        involves (e.g. ``"lane_upper[k=3]"``).
    """

    def __init__(self, message: str, batch_index: int, state, rows):
        super().__init__(message)
        self.batch_index = batch_index
        self.state = list(state)
        self.rows = list(rows)
