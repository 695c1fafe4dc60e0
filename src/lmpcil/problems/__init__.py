"""MPC problems declared with the public API of :mod:`lmpcil.mpc`.

* :mod:`lmpcil.problems.lane_keeping` -- the paper's lane-keeping MPC (D1 and D2 costs):
  :class:`~lmpcil.problems.lane_keeping.QPMPC` (the linearized QP layer on it),
  :class:`~lmpcil.problems.lane_keeping.LaneKeepingNLP` (the NLP layer on it) and their
  :class:`~lmpcil.problems.lane_keeping.LaneKeepingConfig`. Its model is the vehicle's
  (:mod:`lmpcil.vehicle.model`), its road a :class:`~lmpcil.road.Track`.
* :mod:`lmpcil.problems.kinematic_car` -- a kinematic single-track car with speed as a state,
  two inputs and a nonlinear lateral-acceleration limit (Jacobians by :mod:`torch.func`).
* :mod:`lmpcil.problems.feasibility` -- physical checks run before a lane-keeping problem is
  built or a lap driven: the lane against the car's width
  (:func:`~lmpcil.problems.feasibility.check_lane_width`), the road's curvature against the
  car's speed, tyres and steering (:func:`~lmpcil.problems.feasibility.check_track_feasible`).
"""

from .feasibility import (
    CAR_WIDTH,
    FRICTION_MARGIN,
    TrackFeasibility,
    check_lane_width,
    check_track_feasible,
)

__all__ = [
    "CAR_WIDTH",
    "FRICTION_MARGIN",
    "TrackFeasibility",
    "check_lane_width",
    "check_track_feasible",
]
