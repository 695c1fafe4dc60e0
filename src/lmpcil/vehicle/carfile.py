"""A car as a file: its model, its parameters and where they came from.

A :class:`Car` names the model its parameters belong to (``"pacejka"``: the plant
:class:`~lmpcil.vehicle.NonlinearPlant`; ``"linear-bicycle"``: the MPC's model
:class:`~lmpcil.vehicle.FrenetBicycle`) and the :class:`~lmpcil.vehicle.VehicleParams` of it,
with a free provenance record (``source``: how it was identified, from which data). The car
file is UTF-8 JSON::

    {
      "format": "lmpcil-car",             # required, exactly this string
      "version": 1,                        # required, only 1 is supported
      "name": "identified from D2",        # required, a non-empty string
      "model": "pacejka",                  # required, "pacejka" or "linear-bicycle"
      "params": {"m": 1225.9, ...},        # required: every VehicleParams field, a number
      "source": {...}                      # optional object (provenance; JSON data only)
    }

:func:`save_car` writes it atomically; :func:`load_car` checks every field (unknown or
missing key, wrong type, a non-finite number, a value :class:`VehicleParams` refuses, the
format and version) and raises :class:`~lmpcil.errors.DataFormatError` naming the file and
the field. Loading reads JSON only: nothing in a car file is executed.

:func:`car_of_commonroad` gives the known parameters of CommonRoad's vehicles 1-3 in the
Pacejka model (:meth:`~lmpcil.vehicle.CommonRoadPlant.equivalent_params`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from .._io import json_safe, read_text, write_text
from ..errors import DataFormatError, InvalidInputError, MissingFileError
from ..mpc.validate import check_option
from ..paper import SPEED
from .model import FrenetBicycle, VehicleParams
from .pacejka import vehicle_params_record

FORMAT_NAME = "lmpcil-car"
FORMAT_VERSION = 1

#: The car models a car file's parameters may belong to.
CAR_MODELS = ("pacejka", "linear-bicycle")

#: CommonRoad's vehicle parameter sets by id (``vehiclemodels.parameters_vehicleK``).
COMMONROAD_VEHICLES: dict[int, str] = {
    1: "Ford Escort",
    2: "BMW 320i",
    3: "VW Vanagon",
    4: "semi-trailer truck",
}

#: The largest car file read [bytes] (a car file is about 1 kB).
MAX_CAR_BYTES = 1 << 20

_KEYS = ("format", "version", "name", "model", "params", "source")
_REQUIRED = ("format", "version", "name", "model", "params")
_PARAM_NAMES = tuple(f.name for f in fields(VehicleParams))


@dataclass(frozen=True)
class Car:
    """A car: a model and its parameters, with their provenance.

    Attributes
    ----------
    name : str
        A label (``"CommonRoad vehicle 2 (BMW 320i)"``, ``"identified from D2 laps 1-2"``).
    model : {"pacejka", "linear-bicycle"}
        What ``params`` parameterize: the Pacejka plant
        (:class:`~lmpcil.vehicle.NonlinearPlant`, every field used) or the MPC's linear-tire
        bicycle (:class:`~lmpcil.vehicle.FrenetBicycle`; ``mu``, ``pacejka_*`` and
        ``steer_lag_s`` unused).
    params : VehicleParams
        The parameters.
    source : dict
        Provenance (JSON data: how the parameters were obtained).
    """

    name: str
    model: str
    params: VehicleParams
    source: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InvalidInputError(f"Car.name must be a non-empty string, got {self.name!r}")
        check_option(self.model, CAR_MODELS, "Car.model")
        if not isinstance(self.params, VehicleParams):
            raise InvalidInputError(
                f"Car.params must be a VehicleParams, got {type(self.params).__name__}"
            )
        if not isinstance(self.source, dict):
            raise InvalidInputError(f"Car.source must be a dict, got {type(self.source).__name__}")

    def make_plant(self, track: Any) -> Any:
        """The car as a plant on ``track``: a :class:`~lmpcil.vehicle.NonlinearPlant` for
        ``"pacejka"``, the MPC's model as a plant (:class:`~lmpcil.vehicle.ModelPlant`) for
        ``"linear-bicycle"``."""
        if self.model == "pacejka":
            from .pacejka import NonlinearPlant

            return NonlinearPlant(self.params, track)
        from .plant import ModelPlant

        return ModelPlant(FrenetBicycle(self.params, track))

    def mpc_params(self) -> VehicleParams:
        """The :class:`VehicleParams` for the MPC's model (the same parameters: the linear
        bicycle uses ``m, iz, lf, lr, cf, cr, vx`` and the steering limits)."""
        return self.params

    def describe(self) -> dict[str, Any]:
        """``{"name", "model", "params", "source"}`` as JSON data, for metrics records."""
        return {
            "name": self.name,
            "model": self.model,
            "params": params_dict(self.params),
            "source": json_safe(self.source),
        }


def params_dict(params: VehicleParams) -> dict[str, float]:
    """Every field of ``params`` as a float, in field order
    (:func:`~lmpcil.vehicle.pacejka.vehicle_params_record`)."""
    return vehicle_params_record(params)


def save_car(car: Car, path: str | Path) -> Path:
    """Write ``car`` to ``path`` as a car file (strict JSON, atomically).

    Raises
    ------
    InvalidInputError
        If ``car`` is not a :class:`Car` or its ``source`` is not JSON data.
    """
    if not isinstance(car, Car):
        raise InvalidInputError(f"car must be a Car, got {type(car).__name__}")
    data = {"format": FORMAT_NAME, "version": FORMAT_VERSION, **car.describe()}
    try:
        text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"Car.source is not JSON data: {exc}") from None
    return write_text(path, text)


def _got(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, float) and not math.isfinite(value):
        return f"non-finite number {value} (strict JSON has no NaN or Infinity)"
    return f"{type(value).__name__} {value!r}"[:80]


def _parse(text: str, fail: Any) -> Any:
    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in items:
            if k in out:
                raise fail(k, "is given twice in an object")
            out[k] = v
        return out

    try:
        return json.loads(text, object_pairs_hook=pairs)
    except json.JSONDecodeError as exc:
        raise fail("<root>", f"not valid JSON ({exc})") from None


def _check_keys(obj: dict, allowed: tuple[str, ...], required: tuple[str, ...], where: str, fail):
    for k in obj:
        if k not in allowed:
            raise fail(f"{where}{k}", f"unknown key; allowed keys are {sorted(allowed)}")
    for k in required:
        if k not in obj:
            raise fail(f"{where}{k}", "missing required key")


def _check_finite_json(value: Any, where: str, fail: Any) -> None:
    """No NaN or infinity anywhere in ``source`` (strict JSON)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise fail(where, f"must be finite, got {_got(value)}")
    if isinstance(value, dict):
        for k, v in value.items():
            _check_finite_json(v, f"{where}.{k}", fail)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_finite_json(v, f"{where}[{i}]", fail)


def _params(raw: Any, fail: Any) -> VehicleParams:
    if not isinstance(raw, dict):
        raise fail("params", f"must be an object, got {_got(raw)}")
    _check_keys(raw, _PARAM_NAMES, _PARAM_NAMES, "params.", fail)
    values = {}
    for k in _PARAM_NAMES:
        v = raw[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise fail(f"params.{k}", f"must be a number, got {_got(v)}")
        if not math.isfinite(v):
            raise fail(f"params.{k}", f"must be a finite number, got {_got(v)}")
        values[k] = float(v)
    try:
        return VehicleParams(**values)
    except InvalidInputError as exc:
        field_name = str(exc).split(" ", 1)[0].removeprefix("VehicleParams.")
        raise fail(f"params.{field_name}", str(exc)) from None


def load_car(path: str | Path) -> Car:
    """Read and check a car file (format in the module docstring).

    Raises
    ------
    MissingFileError
        If ``path`` is not a file.
    DataFormatError
        Naming the file and the field: not UTF-8 or not JSON, an unknown or missing key, a
        wrong type, a non-finite number, a value :class:`VehicleParams` refuses, another
        format or an unsupported version.
    """
    p = Path(path)
    fname = str(p)

    def fail(key: str, msg: str) -> DataFormatError:
        return DataFormatError(f"car file {fname!r}: field {key!r}: {msg}")

    if not p.is_file():
        what = "is a directory, not a car file" if p.is_dir() else "does not exist"
        raise MissingFileError(f"car file {fname!r} {what} (expected a JSON file: save_car)")
    size = p.stat().st_size
    if size > MAX_CAR_BYTES:
        raise DataFormatError(
            f"car file {fname!r} is {size} bytes, larger than any car file "
            f"(at most {MAX_CAR_BYTES} bytes)"
        )
    data = _parse(read_text(p, "car file"), fail)
    if not isinstance(data, dict):
        raise fail("<root>", f"must be an object, got {_got(data)}")
    if data.get("format") != FORMAT_NAME:
        raise fail("format", f"unknown format {data.get('format')!r}, expected {FORMAT_NAME!r}")
    version = data.get("version")
    if isinstance(version, bool) or version != FORMAT_VERSION:
        raise fail("version", f"unsupported version {version!r}, expected {FORMAT_VERSION}")
    _check_keys(data, _KEYS, _REQUIRED, "", fail)
    name, model = data["name"], data["model"]
    if not isinstance(name, str) or not name:
        raise fail("name", f"must be a non-empty string, got {_got(name)}")
    if model not in CAR_MODELS:
        raise fail("model", f"must be one of {list(CAR_MODELS)}, got {_got(model)}")
    params = _params(data["params"], fail)
    source = data.get("source", {})
    if not isinstance(source, dict):
        raise fail("source", f"must be an object, got {_got(source)}")
    _check_finite_json(source, "source", fail)
    return Car(name=name, model=model, params=params, source=source)


def check_multibody_vehicle(vehicle_id: Any) -> int:
    """``vehicle_id`` checked as a CommonRoad vehicle the multi-body model is defined for.

    CommonRoad's parameter sets 1-3 are multi-body cars; set 4 (a semi-trailer truck) is a
    kinematic single-track model with a trailer, without the masses and inertias the
    multi-body model needs.

    Raises
    ------
    InvalidInputError
        If ``vehicle_id`` is not 1, 2 or 3 (4 with the reason).
    """
    if isinstance(vehicle_id, bool) or vehicle_id not in COMMONROAD_VEHICLES:
        raise InvalidInputError(
            f"vehicle must be a CommonRoad vehicle id, one of 1, 2, 3, got {vehicle_id!r}"
        )
    from ._parameter_sets import commonroad_parameters

    p = commonroad_parameters(int(vehicle_id))
    if getattr(p, "m", None) is None or getattr(p, "I_z", None) is None:
        raise InvalidInputError(
            f"CommonRoad vehicle {int(vehicle_id)} ({COMMONROAD_VEHICLES[int(vehicle_id)]}) has "
            "no multi-body model (its parameter set is a kinematic single-track model with a "
            "trailer: no mass or yaw inertia); use vehicle 1, 2 or 3"
        )
    return int(vehicle_id)


def commonroad_vehicle_name(vehicle_id: int) -> str:
    """``"CommonRoad vehicle K (name)"``, as the datasets' ``meta.json`` records it."""
    return f"CommonRoad vehicle {int(vehicle_id)} ({COMMONROAD_VEHICLES[int(vehicle_id)]})"


class _NoRoad:
    """A placeholder road for reading a parameter set (no curvature is ever asked)."""

    name = "none"
    length = 1.0
    closed = False

    def curvature(self, s: Any) -> Any:  # pragma: no cover - never called
        raise InvalidInputError("no road")

    def curvature_derivative(self, s: Any) -> Any:  # pragma: no cover - never called
        raise InvalidInputError("no road")


def car_of_commonroad(vehicle_id: int, vx: float = SPEED) -> Car:
    """CommonRoad vehicle ``vehicle_id``'s known parameters in the Pacejka model.

    Mass, yaw inertia, axle distances, steering limits, the small-slip cornering stiffnesses
    of its tires at the static axle loads and ``mu``
    (:meth:`~lmpcil.vehicle.CommonRoadPlant.equivalent_params`); the Pacejka shape factors and
    the steering lag, which the multi-body model does not have, are
    :class:`VehicleParams`' defaults.

    Parameters
    ----------
    vehicle_id : {1, 2, 3}
        CommonRoad's parameter set (1 Ford Escort, 2 BMW 320i, 3 VW Vanagon).
    vx : float
        Speed [m/s].
    """
    from .commonroad import CommonRoadPlant

    vid = check_multibody_vehicle(vehicle_id)
    params = CommonRoadPlant(_NoRoad(), params_id=vid, vx=vx).equivalent_params()
    return Car(
        name=commonroad_vehicle_name(vid),
        model="pacejka",
        params=params,
        source={"kind": "commonroad", "params_id": vid, "how": "CommonRoadPlant.equivalent_params"},
    )


__all__ = [
    "CAR_MODELS",
    "COMMONROAD_VEHICLES",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "Car",
    "car_of_commonroad",
    "check_multibody_vehicle",
    "commonroad_vehicle_name",
    "load_car",
    "params_dict",
    "save_car",
]
