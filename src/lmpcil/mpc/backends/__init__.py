"""QP backends: forward solvers and the cross-check backward methods.

* :mod:`~lmpcil.mpc.backends.solvers` -- OSQP (persistent, warm-started) and any ``qpsolvers``
  solver (DAQP, Clarabel, ...), behind :func:`make_backend`.
* :mod:`~lmpcil.mpc.backends.osqp_adjoint` -- backward through OSQP's own adjoint
  (``diff="osqp"``).
* :mod:`~lmpcil.mpc.backends.cvxpylayers` -- the condensed QP as a cvxpylayers layer
  (``diff="cvxpylayers"``).

Optional solvers are imported only when used.
"""

from .solvers import OSQPBackend, QPBackend, QpsolversBackend, RawSolution, make_backend

__all__ = ["OSQPBackend", "QPBackend", "QpsolversBackend", "RawSolution", "make_backend"]
