"""The plants the MPC drives, by name: the Pacejka plant, CommonRoad's car, or the MPC's own model.

* :class:`~lmpcil.vehicle.pacejka.NonlinearPlant` (``"nonlinear"``) -- the Pacejka plant.
* :class:`~lmpcil.vehicle.multibody.MultiBodyBatch` (``"commonroad"``) -- the
  demonstrator's multi-body car, a whole batch compiled and integrated at once.
* :class:`~lmpcil.vehicle.commonroad.CommonRoadBatch` (``"commonroad-reference"``) -- the same
  car through CommonRoad's own Python function and SciPy, one car at a time (the reference the
  batched car is tested against; about 10x slower).
* :class:`ModelPlant` -- the MPC's own model as a simulator (ground-truth checks).
"""

from __future__ import annotations

from typing import Any

import torch

from ..errors import InvalidInputError
from .commonroad import CommonRoadBatch
from .model import (
    FrenetBicycle,
    VehicleParams,
)
from .multibody import MultiBodyBatch
from .pacejka import NonlinearPlant


class ModelPlant:
    """The MPC's own model as a simulator (``step`` = one RK4 step of ``FrenetBicycle``).

    Plant state = MPC state (6). For ground-truth checks: demonstrations produced by the MPC on
    its own model must be learned back exactly, with exact gradients through ``step``.
    """

    def __init__(self, model: FrenetBicycle):
        self.model = model
        self.dt = model.dt

    def initial_state(self, x: Any) -> torch.Tensor:
        """The MPC state itself."""
        return self.model.check_state(x)

    def observe(self, x: torch.Tensor) -> torch.Tensor:
        """The MPC state itself."""
        return x

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """One RK4 step of ``dt`` with ``u`` held."""
        return self.model.step(x, u)

    def lateral_acceleration(self, x: torch.Tensor) -> torch.Tensor:
        """``vy_dot + vx r`` of the model at zero input [m/s^2]."""
        return self.model.lateral_acceleration(x)


PLANTS = ("nonlinear", "commonroad", "commonroad-reference")


def make_plant(name: str, track: Any, params: VehicleParams | None = None):
    """The batched plant called ``name``: ``"nonlinear"`` (:class:`NonlinearPlant`, Pacejka
    tires, torch), ``"commonroad"`` (:class:`MultiBodyBatch`, the demonstrator's car) or
    ``"commonroad-reference"`` (:class:`CommonRoadBatch`, the same car through CommonRoad's
    own function and SciPy)."""
    if name == "nonlinear":
        return NonlinearPlant(params or VehicleParams(), track)
    if name == "commonroad":
        return MultiBodyBatch(track)
    if name == "commonroad-reference":
        return CommonRoadBatch(track)
    raise InvalidInputError(f"unknown plant {name!r}; expected one of {PLANTS}")


__all__ = [
    "ModelPlant",
    "PLANTS",
    "make_plant",
]
