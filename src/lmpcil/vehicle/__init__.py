"""The car: the MPC's model and the plants it drives.

* :mod:`~lmpcil.vehicle.model` -- :class:`VehicleParams` and :class:`FrenetBicycle`, the
  MPC's Frenet-frame linear-tire bicycle (RK4, analytic Jacobians).
* :mod:`~lmpcil.vehicle.pacejka` -- :class:`NonlinearPlant`, the Pacejka plant (torch,
  differentiable).
* :mod:`~lmpcil.vehicle.commonroad` -- :class:`CommonRoadPlant` and :class:`CommonRoadBatch`,
  CommonRoad's multi-body car, which drove the demonstrations, through CommonRoad's own
  function (one car at a time; the reference).
* :mod:`~lmpcil.vehicle.multibody` -- :class:`MultiBodyBatch`, the same car for a whole batch
  at once (the equations compiled, adaptive Dormand-Prince), the default training plant.
* :mod:`~lmpcil.vehicle.plant` -- the plants by name (:func:`make_plant`), and the model as a
  plant (:class:`ModelPlant`).
* :mod:`~lmpcil.vehicle.steady_state` -- steady-state cornering of any of them.
"""

from .commonroad import CommonRoadBatch, CommonRoadPlant
from .model import FrenetBicycle, VehicleParams, zero_state
from .multibody import MultiBodyBatch
from .pacejka import NXP, NonlinearPlant, pacejka_lateral_force
from .plant import PLANTS, ModelPlant, make_plant
from .steady_state import SteadyStateResponse, effective_understeer_gradient, steady_state_response

__all__ = [
    "NXP",
    "PLANTS",
    "CommonRoadBatch",
    "CommonRoadPlant",
    "FrenetBicycle",
    "ModelPlant",
    "MultiBodyBatch",
    "NonlinearPlant",
    "SteadyStateResponse",
    "VehicleParams",
    "effective_understeer_gradient",
    "make_plant",
    "pacejka_lateral_force",
    "steady_state_response",
    "zero_state",
]
