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
* :mod:`~lmpcil.vehicle.plant` -- the plant interface (:class:`Plant`, which every plant
  above satisfies and a class of your own can implement; :func:`check_plant`), the plants by
  name (:func:`make_plant`), and the model as a plant (:class:`ModelPlant`).
* :mod:`~lmpcil.vehicle.resolve` -- which plant: a name, ``"auto"`` (the car a dataset's
  ``meta.json`` names), a car file or a plant object made a plant (:func:`resolve_plant`).
* :mod:`~lmpcil.vehicle.steady_state` -- steady-state cornering of any of them.
* :mod:`~lmpcil.vehicle.carfile` -- a car as a file (:class:`Car`, :func:`load_car`,
  :func:`save_car`) and CommonRoad's cars' known parameters (:func:`car_of_commonroad`).
* :mod:`~lmpcil.vehicle.identify` -- a car identified from its laps (:func:`identify`).
"""

from ._parameter_sets import commonroad_parameters
from .carfile import Car, car_of_commonroad, load_car, save_car
from .commonroad import CommonRoadBatch, CommonRoadPlant
from .identify import Identification, identify, prediction_error
from .model import FrenetBicycle, VehicleParams, zero_state
from .multibody import MultiBodyBatch
from .pacejka import NXP, NonlinearPlant, pacejka_lateral_force
from .plant import PLANTS, ModelPlant, Plant, check_plant, make_plant
from .resolve import (
    MPCModelNotNamedError,
    PlantNotNamedError,
    plant_from_record,
    resolve_mpc_model,
    resolve_plant,
)
from .steady_state import SteadyStateResponse, effective_understeer_gradient, steady_state_response

__all__ = [
    "NXP",
    "PLANTS",
    "Car",
    "Identification",
    "CommonRoadBatch",
    "CommonRoadPlant",
    "FrenetBicycle",
    "ModelPlant",
    "MultiBodyBatch",
    "NonlinearPlant",
    "Plant",
    "MPCModelNotNamedError",
    "PlantNotNamedError",
    "SteadyStateResponse",
    "car_of_commonroad",
    "identify",
    "load_car",
    "prediction_error",
    "save_car",
    "VehicleParams",
    "check_plant",
    "commonroad_parameters",
    "effective_understeer_gradient",
    "make_plant",
    "pacejka_lateral_force",
    "plant_from_record",
    "resolve_mpc_model",
    "resolve_plant",
    "steady_state_response",
    "zero_state",
]
