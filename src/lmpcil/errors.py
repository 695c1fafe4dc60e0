"""Exceptions raised by lmpcil.

Every user-facing error is a subclass of :class:`LmpcilError`, and also of the matching builtin
(``ValueError`` for bad input, ``RuntimeError`` for solver failures, ``FileNotFoundError`` for a
missing file, ``ImportError`` for a missing optional dependency), so callers can catch either.
The layer's errors are defined in :mod:`lmpcil.mpc.errors` (the generic layer imports nothing
outside :mod:`lmpcil.mpc`); the data errors here.
"""

from __future__ import annotations

from .mpc.errors import (
    InfeasibleError,
    InvalidInputError,
    LmpcilError,
    MissingDependencyError,
    NonFiniteLinearizationError,
    SolverError,
    UnknownOptionError,
    import_optional,
)


class DataFormatError(LmpcilError, ValueError):
    """A data file (track, demonstration) is malformed; the message names file and field."""


class MissingFileError(LmpcilError, FileNotFoundError):
    """A file the call needs (a track, a demonstration lap) does not exist; the message names
    it and says what was expected there."""


class OutputExistsError(LmpcilError, FileExistsError):
    """An output file or directory already exists (refused unless ``--overwrite`` /
    ``overwrite=True``), or is a directory where a file was asked for."""


class IncompleteOutputError(LmpcilError, ValueError):
    """An output directory is not complete (no manifest, or files missing or changed since
    they were written): an interrupted run, never to be read as a result."""


__all__ = [
    "DataFormatError",
    "IncompleteOutputError",
    "OutputExistsError",
    "InfeasibleError",
    "InvalidInputError",
    "LmpcilError",
    "MissingDependencyError",
    "MissingFileError",
    "NonFiniteLinearizationError",
    "SolverError",
    "UnknownOptionError",
    "import_optional",
]
