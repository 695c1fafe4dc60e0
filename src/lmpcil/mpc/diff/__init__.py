"""Cross-check backward methods of the layer (``LayerConfig(diff=...)``).

The default ``diff="kkt"`` is the QP core's own implicit backward (:mod:`lmpcil.mpc.qp`); these
are the references it is tested against:

* :mod:`~lmpcil.mpc.diff.osqp_adjoint` -- OSQP's adjoint derivative (``diff="osqp"``).
* :mod:`~lmpcil.mpc.diff.cvxpylayers` -- the condensed QP as a cvxpylayers layer
  (``diff="cvxpylayers"``, extra ``cvxpylayers``).

They use the QP core (its KKT residual and active-set rule), so they live above it.
"""
