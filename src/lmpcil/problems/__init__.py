"""MPC problems declared with the public API of :mod:`lmpcil.mpc`.

* :mod:`lmpcil.problems.lane_keeping` -- the paper's lane-keeping MPC (D1 and D2 costs):
  :class:`~lmpcil.problems.lane_keeping.QPMPC` (the linearized QP layer on it),
  :class:`~lmpcil.problems.lane_keeping.LaneKeepingNLP` (the NLP layer on it) and their
  :class:`~lmpcil.problems.lane_keeping.LaneKeepingConfig`. Its model is the vehicle's
  (:mod:`lmpcil.vehicle.model`), its road a :class:`~lmpcil.road.Track`.
* :mod:`lmpcil.problems.kinematic_car` -- a kinematic single-track car with speed as a state,
  two inputs and a nonlinear lateral-acceleration limit (Jacobians by :mod:`torch.func`).
"""
