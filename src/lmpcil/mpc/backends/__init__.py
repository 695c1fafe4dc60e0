"""Forward QP solvers, behind one registry (:func:`make_backend`).

* :mod:`~lmpcil.mpc.backends.base` -- :class:`RawSolution` and the :class:`QPBackend` protocol.
* :mod:`~lmpcil.mpc.backends.solvers` -- DAQP (called directly), OSQP (persistent,
  warm-started) and any ``qpsolvers`` solver (Clarabel, ...).
* :mod:`~lmpcil.mpc.backends.torch_ipm` -- a batched interior point written in torch.

The QP core (:mod:`lmpcil.mpc.qp`, with :mod:`lmpcil.mpc.polish`) polishes and certifies what
they return; the cross-check backward methods are in :mod:`lmpcil.mpc.diff`. Optional solvers are
imported only when used.
"""

from __future__ import annotations

from .base import QPBackend, RawSolution
from .solvers import DAQPBackend, OSQPBackend, QpsolversBackend


def make_backend(solver: str, **options) -> QPBackend:
    """The forward solver named ``solver``: ``"daqp"`` (direct), ``"osqp"`` (persistent),
    ``"torch"`` (batched interior point in torch, :mod:`lmpcil.mpc.backends.torch_ipm`) or a
    qpsolvers name."""
    if solver == "osqp":
        return OSQPBackend(**options)
    if solver == "torch":
        from .torch_ipm import TorchIPMBackend

        return TorchIPMBackend(**options)
    if solver == "daqp":
        return DAQPBackend(**options)
    return QpsolversBackend(solver, **options)


__all__ = [
    "DAQPBackend",
    "OSQPBackend",
    "QPBackend",
    "QpsolversBackend",
    "RawSolution",
    "make_backend",
]
