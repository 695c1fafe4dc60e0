"""Exceptions of the layer (and of the whole package: :mod:`lmpcil.errors` re-exports them).

Every user-facing error is a subclass of :class:`LmpcilError`, and also of the matching builtin
(``ValueError`` for bad input, ``RuntimeError`` for solver failures, ``ImportError`` for a
missing optional dependency), so callers can catch either.
"""

from __future__ import annotations

import importlib
from types import ModuleType


class LmpcilError(Exception):
    """Base class of all lmpcil errors."""


class InvalidInputError(LmpcilError, ValueError):
    """An argument has the wrong shape, dtype, value range, or contains NaN/inf."""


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
        involves (e.g. ``"accel_upper[k=3]"``).
    """

    def __init__(self, message: str, batch_index: int, state, rows):
        super().__init__(message)
        self.batch_index = batch_index
        self.state = list(state)
        self.rows = list(rows)


class NonFiniteLinearizationError(SolverError):
    """The linearized problem of a call holds a NaN or an infinity (a model or row Jacobian, a
    value, an affine term, a cost weight or reference), so no QP is solved and nothing is
    returned: the message names the item, the batch element and the stage.

    Attributes
    ----------
    item : str
        The declaration item, e.g. ``"Dynamics"``, ``"Nonlinear 'obstacle'"``, ``"cost term
        'goal'"``.
    quantity : str
        Which of its values is not finite, e.g. ``"the Jacobian dh/dx"``.
    batch_index : int
        The first element (of the call) where it is not finite.
    stage : int
        The stage ``k`` of that element where it is not finite.
    elements : list[int]
        Every element of the call whose linearization is not finite (any item).
    """

    def __init__(
        self, message: str, item: str, quantity: str, batch_index: int, stage: int, elements
    ):
        super().__init__(message)
        self.item = item
        self.quantity = quantity
        self.batch_index = batch_index
        self.stage = stage
        self.elements = list(elements)


class MissingDependencyError(LmpcilError, ImportError):
    """An optional dependency is not installed (the message names the extra to install)."""


def import_optional(module: str, extra: str, purpose: str) -> ModuleType:
    """Import ``module``, or raise :class:`MissingDependencyError` naming the ``extra``.

    ``purpose`` completes the sentence "... needs <module>", e.g. ``"the cvxpylayers
    backward (diff='cvxpylayers')"``.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(
            f"{purpose} needs {module.split('.')[0]}, which is not installed: install the "
            f"{extra!r} extra: pip install 'lmpcil[{extra}]'"
        ) from exc


__all__ = [
    "InfeasibleError",
    "InvalidInputError",
    "LmpcilError",
    "MissingDependencyError",
    "NonFiniteLinearizationError",
    "SolverError",
    "UnknownOptionError",
    "import_optional",
]
