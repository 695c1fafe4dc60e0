"""MPC problems declared with the public API of :mod:`lmpcil.mpc` (nothing else).

* :mod:`lmpcil.problems.lane_keeping` -- the paper's lane-keeping MPC (D1 and D2 costs) and
  :class:`~lmpcil.problems.lane_keeping.QPMPC`.
* :mod:`lmpcil.problems.kinematic_car` -- a kinematic single-track car with speed as a state,
  two inputs and a nonlinear lateral-acceleration limit (Jacobians by :mod:`torch.func`).
"""
