"""The plant interface, and the plants the MPC drives by name.

:class:`Plant` is the interface every closed loop of lmpcil drives (training, evaluation, the
conditions, the Gymnasium environment, the human driver model): a batched simulator of a car
seen through the MPC's Frenet state. The built-in plants satisfy it:

* :class:`~lmpcil.vehicle.pacejka.NonlinearPlant` (``"nonlinear"``) -- the Pacejka plant.
* :class:`~lmpcil.vehicle.multibody.MultiBodyBatch` (``"commonroad"``) -- the
  demonstrator's multi-body car, a whole batch compiled and integrated at once.
* :class:`~lmpcil.vehicle.commonroad.CommonRoadBatch` (``"commonroad-reference"``) -- the same
  car through CommonRoad's own Python function and SciPy, one car at a time (the reference the
  batched car is tested against; about 10x slower).
* :class:`ModelPlant` -- the MPC's own model as a simulator (ground-truth checks).

A class of your own that has the members of :class:`Plant` is one too (``docs/own-plant.md``
has a kinematic bicycle trained on); :func:`check_plant` names what an object lacks.
:mod:`lmpcil.vehicle.resolve` turns what a user names (a plant, a name, ``"auto"``: the car a
dataset's ``meta.json`` names, or a car file) into a plant.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import torch

from ..errors import InvalidInputError
from .commonroad import CommonRoadBatch
from .model import (
    FrenetBicycle,
    VehicleParams,
)
from .multibody import MultiBodyBatch
from .pacejka import NonlinearPlant, vehicle_params_record


@runtime_checkable
class Plant(Protocol):
    """A batched car simulator seen through the MPC's Frenet state: what a closed loop drives.

    Every method is batched over a leading dimension ``B`` (a batch of cars; a single car is
    ``B = 1``); states and inputs are float64 torch tensors. The plant state ``xp`` is the
    plant's own (any width ``n``: 7 for :class:`~lmpcil.vehicle.NonlinearPlant`, the Frenet
    state itself for the multi-body car); the closed loop only passes it back to the plant.

    Attributes
    ----------
    dt : float
        Sample time [s] of :meth:`step` (lmpcil's closed loops run at
        :data:`lmpcil.paper.DT` = 0.1 s).

    Methods
    -------
    initial_state(x)
        Place one car per row of ``x``, MPC states ``(B, 6)`` = ``(vy, r, s, d, th, delta)``
        (:mod:`lmpcil.paper`); returns the plant states ``(B, n)``.
    observe(xp)
        The Frenet state ``(B, 6)`` a policy sees (``s`` not wrapped at the start line: it
        grows by a lap's length each lap).
    step(xp, u)
        Advance every car ``dt`` with its steering-rate command ``u`` ``(B, 1)`` [rad/s] held;
        returns the next plant states ``(B, n)``. ``xp`` is the state the plant last returned
        (a plant may keep state of its own, as the multi-body car does).
    lateral_acceleration(xp)
        Body-frame lateral acceleration ``(B,)`` [m/s^2] of each car (the comfort metric).
    describe()
        This car for a record: a JSON-serialisable dict with ``"name"`` (a short name),
        ``"model"`` (what it is) and ``"params"`` (a dict of its parameters), enough for a
        metrics file to say which car a number comes from.

    Notes
    -----
    Training with ``gradient="plant"`` differentiates through :meth:`step` and
    :meth:`observe` (torch autograd); a plant that is not differentiable trains with
    ``gradient="model"`` (forward on the plant, backward through the MPC's model).
    :func:`lmpcil.human.drive` also reads two optional members when a plant has them:
    ``global_pose(xp) -> (B, 3)`` (global ``x, y, psi``; else the road's
    ``to_cartesian`` of the observed pose) and ``speed(xp) -> (B,)`` [m/s] (else the
    ``"vx"`` of ``describe()["params"]``, else :attr:`VehicleParams.vx`).
    :func:`check_plant` names the members an object lacks.
    """

    dt: float

    def initial_state(self, x: Any) -> torch.Tensor:
        """Plant states ``(B, n)`` from MPC states ``(B, 6)``."""
        ...

    def observe(self, xp: torch.Tensor) -> torch.Tensor:
        """The Frenet state ``(B, 6)`` a policy sees."""
        ...

    def step(self, xp: torch.Tensor, u: Any) -> torch.Tensor:
        """The plant states ``(B, n)`` one ``dt`` later, steering rate ``u`` ``(B, 1)`` held."""
        ...

    def lateral_acceleration(self, xp: torch.Tensor) -> torch.Tensor:
        """Lateral accelerations ``(B,)`` [m/s^2]."""
        ...

    def describe(self) -> dict[str, Any]:
        """``{"name": ..., "model": ..., "params": {...}}``, JSON-serialisable."""
        ...


#: The members of :class:`Plant`, in the order :func:`check_plant` names missing ones.
PLANT_MEMBERS = ("dt", "initial_state", "observe", "step", "lateral_acceleration", "describe")


def check_plant(plant: Any, name: str = "plant", dt: float | None = None) -> Any:
    """Return ``plant`` if it is a :class:`Plant`; raise :class:`InvalidInputError` otherwise.

    Checked: every member of :data:`PLANT_MEMBERS` present (the methods callable), ``dt`` a
    finite number > 0 (equal to ``dt`` when given), and ``describe()`` a JSON-serialisable
    dict whose ``"name"`` is a non-empty string and ``"params"`` (when present) a dict. The
    message names what is missing or wrong.
    """
    missing = [
        m
        for m in PLANT_MEMBERS
        if not hasattr(plant, m) or (m != "dt" and not callable(getattr(plant, m)))
    ]
    what = f"{name} ({type(plant).__name__})"
    if missing:
        raise InvalidInputError(
            f"{what} is not a plant (lmpcil.vehicle.Plant): it lacks {', '.join(missing)}; a "
            "plant has dt, initial_state(x), observe(xp), step(xp, u), lateral_acceleration(xp) "
            "and describe() (see docs/own-plant.md)"
        )
    step = plant.dt
    if isinstance(step, bool) or not isinstance(step, (int, float)) or not math.isfinite(step):
        raise InvalidInputError(f"{what}.dt must be a finite number > 0, got {step!r}")
    if step <= 0 or (dt is not None and float(step) != float(dt)):
        want = "> 0" if dt is None else f"{dt} s (the closed loop's sample time)"
        raise InvalidInputError(f"{what}.dt must be {want}, got {step!r}")
    describe_record(plant, name)
    return plant


def describe_record(plant: Any, name: str = "plant") -> dict[str, Any]:
    """``plant.describe()``, checked: a JSON-serialisable dict with a non-empty string
    ``"name"`` (and a dict ``"params"`` when it has one); a copy through JSON."""
    record = plant.describe()
    what = f"{name}.describe() ({type(plant).__name__})"
    if not isinstance(record, Mapping):
        raise InvalidInputError(f"{what} must return a dict, got {type(record).__name__}")
    if not isinstance(record.get("name"), str) or not record.get("name"):
        raise InvalidInputError(f"{what} must name the car: a non-empty string 'name'")
    if "params" in record and not isinstance(record["params"], Mapping):
        raise InvalidInputError(f"{what}['params'] must be a dict")
    try:
        return json.loads(json.dumps(record, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(
            f"{what} must be JSON-serialisable (finite numbers): {exc}"
        ) from None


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

    def describe(self) -> dict[str, Any]:
        """This plant for a record: ``name`` ``"model"``, ``params`` the model's
        :class:`VehicleParams` fields."""
        return {
            "name": "model",
            "model": "lmpcil.vehicle.FrenetBicycle (the MPC's linear-tire bicycle, RK4)",
            "params": vehicle_params_record(self.model.params),
            "options": {"dt": float(self.dt)},
        }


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
    "PLANTS",
    "PLANT_MEMBERS",
    "ModelPlant",
    "Plant",
    "check_plant",
    "describe_record",
    "make_plant",
]
