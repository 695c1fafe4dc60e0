"""What every forward solver returns and provides: :class:`RawSolution` and :class:`QPBackend`.

The lowest room of the layer's solver wing: the solvers (:mod:`.solvers`, :mod:`.torch_ipm`)
import it, the QP core (:mod:`lmpcil.mpc.qp`) uses them, and nothing here imports upward.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class RawSolution:
    """What a backend returns, numpy, per batch element."""

    x: np.ndarray  # (B, n)
    y: np.ndarray  # (B, m)
    status: list[str]
    iterations: np.ndarray  # (B,)
    infeasible_rows: list[np.ndarray] = field(default_factory=list)  # per element: row indices
    solvers: list | None = None  # the solver objects, for backends that keep them (OSQP)


class QPBackend(Protocol):
    """A forward solver: ``solve(H, g, C, l, u) -> RawSolution`` on numpy arrays (batch first).

    ``status`` entries are ``"solved"``, ``"infeasible"`` or another solver message.
    """

    name: str

    def solve(self, H, g, C, lower, upper) -> RawSolution: ...

    def reset(self) -> None: ...


__all__ = ["QPBackend", "RawSolution"]
