"""Which plant: what a user names (a plant, a name, ``"auto"``, a car file) made a plant.

:func:`resolve_plant` is what every entry point that takes a plant calls: a
:class:`~lmpcil.vehicle.plant.Plant` object is checked and kept; a name of
:data:`~lmpcil.vehicle.plant.PLANTS` is built (:func:`~lmpcil.vehicle.plant.make_plant`);
``"auto"`` is the car the dataset's ``meta.json`` names under ``"plant"`` (the shipped data's:
CommonRoad's multi-body car, vehicle 1, the ``"commonroad"`` plant), and a dataset that names
none is refused with :class:`PlantNotNamedError`, which says what to pass; a car file
(:mod:`lmpcil.vehicle.carfile`, written by ``lmpcil identify``) gives its car.
:func:`plant_from_record` builds a plant back from its ``describe()``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

from ..errors import InvalidInputError
from .commonroad import CommonRoadBatch
from .model import FrenetBicycle, VehicleParams
from .multibody import MultiBodyBatch
from .pacejka import NonlinearPlant
from .plant import PLANTS, ModelPlant, check_plant, make_plant


class PlantNotNamedError(InvalidInputError):
    """``plant="auto"`` on a dataset whose ``meta.json`` names no car: the message says what
    to pass instead (a plant's name, or a car file made by ``lmpcil identify``)."""


#: What to pass when a dataset names no car (the end of :class:`PlantNotNamedError`'s message).
PLANT_ADVICE = (
    "pass the car to use: --plant commonroad (CommonRoad's multi-body car, vehicle 1) or "
    "--plant nonlinear (the Pacejka plant), or --plant car.json, a car file identified from "
    "the laps by `lmpcil identify --data DIR --out car.json` (from Python: plant= a name, a "
    "car file's path or a lmpcil.vehicle.Plant object)"
)

#: What :func:`resolve_plant` accepts, for its messages.
PLANT_SPECS = ("auto", *PLANTS, "a car file (.json)", "a Plant object")


def resolve_plant(
    spec: Any,
    track: Any,
    *,
    meta: Mapping[str, Any] | None = None,
    params: VehicleParams | None = None,
) -> Any:
    """The plant ``spec`` names, on ``track``.

    Parameters
    ----------
    spec : Plant, str or Path
        A :class:`Plant` object (checked by :func:`check_plant`, returned as it is); a name of
        :data:`PLANTS` (:func:`make_plant`; ``params`` the Pacejka plant's car); ``"auto"``:
        the car the dataset's ``meta.json`` names (``meta``; :func:`plant_from_record` of its
        ``"plant"``: the shipped data's is the multi-body car, vehicle 1, the
        ``"commonroad"`` plant); or the path of a car file (a :class:`~pathlib.Path`, or a
        string ending in ``.json``; ``lmpcil identify`` writes them), whose car is built on
        ``track``.
    track
        The road the plant drives (e.g. :class:`lmpcil.road.Track`).
    meta : dict, optional
        The dataset's ``meta.json`` (or an object with such a ``meta`` attribute, e.g. a
        :class:`lmpcil.human.Dataset`), for ``"auto"``.
    params : VehicleParams, optional
        The Pacejka plant's car for ``spec="nonlinear"`` (default :class:`VehicleParams`).

    Raises
    ------
    PlantNotNamedError
        ``"auto"`` and the dataset names no car (or no ``meta`` was given); the message says
        what to pass.
    InvalidInputError
        Any other ``spec`` that is none of these, or an object that is not a :class:`Plant`
        (naming the members it lacks).
    """
    if isinstance(spec, Path) or (isinstance(spec, str) and spec.lower().endswith(".json")):
        from .carfile import load_car

        return check_plant(load_car(spec).make_plant(track), f"the car of {os.fspath(spec)}")
    if isinstance(spec, str):
        if spec == "auto":
            return plant_from_meta(meta, track)
        if spec in PLANTS:
            return make_plant(spec, track, params)
        raise InvalidInputError(f"unknown plant {spec!r}; expected one of {', '.join(PLANT_SPECS)}")
    return check_plant(spec)


def plant_from_meta(meta: Any, track: Any) -> Any:
    """The plant of the car a dataset's ``meta.json`` (``meta``, or an object with a ``meta``
    dict) names in its ``"plant"``; :class:`PlantNotNamedError` when it names none."""
    if meta is not None and not isinstance(meta, Mapping):
        meta = getattr(meta, "meta", meta)
    if meta is None:
        raise PlantNotNamedError(f"plant 'auto' needs the dataset's meta.json; {PLANT_ADVICE}")
    if not isinstance(meta, Mapping):
        raise InvalidInputError(f"meta must be a dataset's meta.json (a dict), got {meta!r}")
    record = meta.get("plant")
    where = f"dataset {meta['dataset']!r}" if isinstance(meta.get("dataset"), str) else "the data"
    if record is None or (isinstance(record, Mapping) and not record.get("name")):
        raise PlantNotNamedError(
            f"{where} names no car (its meta.json has no 'plant' with a 'name'), and lmpcil will "
            f"not guess one; {PLANT_ADVICE}"
        )
    return plant_from_record(record, track, where=f"{where}'s meta.json 'plant'")


def plant_from_record(record: Any, track: Any, where: str = "the plant record") -> Any:
    """The plant a record names, on ``track``: a plant's ``describe()`` or a dataset's
    ``meta.json`` ``"plant"``.

    ``"commonroad"`` gives :class:`MultiBodyBatch` (``params_id`` (default 1),
    ``speed_set_point_mps``, ``speed_controller`` ``kp``/``ki`` and ``overrides`` when the
    record has them, at the top or under ``"params"``); ``"commonroad-reference"``
    :class:`CommonRoadBatch` of the same; ``"nonlinear"`` :class:`NonlinearPlant` of the
    record's ``vehicle_params`` (or ``params``: :class:`VehicleParams` fields; the defaults
    for the others); ``"model"`` :class:`ModelPlant`. Any other name (a car of the user's own)
    cannot be built from a record: :class:`InvalidInputError` says to pass the plant.
    """
    if not isinstance(record, Mapping) or not isinstance(record.get("name"), str):
        raise InvalidInputError(f"{where} must be a dict with a 'name', got {record!r}")
    name = record["name"]
    values = {**record, **(record.get("params") or {})}
    if name in ("commonroad", "commonroad-reference"):
        options: dict[str, Any] = {"params_id": values.get("params_id", 1)}
        if "speed_set_point_mps" in values:
            options["vx"] = values["speed_set_point_mps"]
        gains = values.get("speed_controller") or {}
        if "kp" in gains:
            options["speed_gain"] = gains["kp"]
        if "ki" in gains:
            options["speed_integral_gain"] = gains["ki"]
        if name == "commonroad-reference":
            if values.get("overrides"):
                raise InvalidInputError(f"{where}: the reference car takes no overrides")
            return CommonRoadBatch(track, **options)
        return MultiBodyBatch(track, overrides=values.get("overrides") or None, **options)
    if name in ("nonlinear", "model"):
        car = vehicle_params_from(record.get("vehicle_params", record.get("params")) or {}, where)
        if name == "model":
            return ModelPlant(FrenetBicycle(car, track))
        return NonlinearPlant(car, track, **_nonlinear_options(record.get("options"), where))
    raise InvalidInputError(
        f"{where} names plant {name!r}, which lmpcil cannot build from a record (its own are "
        f"{', '.join(PLANTS)} and 'model'); pass the plant object itself"
    )


#: The Pacejka plant's options a record may carry (its ``describe()["options"]``).
_NONLINEAR_OPTIONS = ("dt", "substeps", "saturate")


def _nonlinear_options(options: Any, where: str) -> dict[str, Any]:
    """The keyword arguments of :class:`NonlinearPlant` a record's ``options`` give (its
    sample time, RK4 substeps and saturation; none: the defaults)."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise InvalidInputError(f"{where}: 'options' must be a dict, got {options!r:.80}")
    unknown = sorted(set(options) - set(_NONLINEAR_OPTIONS))
    if unknown:
        raise InvalidInputError(
            f"{where}: unknown plant options {', '.join(unknown)}; expected some of "
            f"{', '.join(_NONLINEAR_OPTIONS)}"
        )
    out: dict[str, Any] = {}
    if "dt" in options:
        out["dt"] = options["dt"]
    if "substeps" in options:
        out["substeps"] = options["substeps"]
    if "saturate" in options:
        if not isinstance(options["saturate"], bool):
            raise InvalidInputError(
                f"{where}: options 'saturate' must be true or false, got {options['saturate']!r}"
            )
        out["saturate"] = options["saturate"]
    return out


def vehicle_params_from(values: Any, where: str) -> VehicleParams:
    """:class:`VehicleParams` of a dict of its fields, ``values`` (unknown names and values
    that are not numbers refused, naming ``where``)."""
    if not isinstance(values, Mapping):
        raise InvalidInputError(f"{where}: the vehicle parameters must be a dict, got {values!r}")
    known = {f.name for f in fields(VehicleParams)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise InvalidInputError(
            f"{where}: unknown vehicle parameters {', '.join(unknown)}; expected some of "
            f"{', '.join(sorted(known))}"
        )
    for k, v in values.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InvalidInputError(f"{where}: vehicle parameter {k!r} must be a number, got {v!r}")
    return VehicleParams(**{k: float(v) for k, v in values.items()})


class MPCModelNotNamedError(InvalidInputError):
    """``mpc_model="auto"`` on a dataset whose car has no known parameters (``meta.json``
    names none, or a car lmpcil has no parameters of): the message says what to pass."""


#: What :func:`resolve_mpc_model` accepts, for its messages.
MPC_MODEL_SPECS = ("paper", "auto", "a car file (.json)", "a Car", "a VehicleParams")

#: What to pass when the MPC's model cannot come from the data.
MPC_MODEL_ADVICE = (
    "pass the MPC's model: --mpc-model car.json, a car identified from the laps by "
    "`lmpcil identify --data DIR --model linear-bicycle --out car.json`, or --mpc-model paper "
    "(VehicleParams(): the paper's car, cornering stiffnesses 90 and 110 kN/rad); from Python "
    "mpc_model= a car file's path, a lmpcil.vehicle.Car or a VehicleParams"
)


def paper_model_record() -> dict[str, Any]:
    """The record of the MPC's model at the package's default car (``"paper"``)."""
    from .carfile import params_dict

    return {
        "name": "paper",
        "what": "VehicleParams(): the paper's car (CommonRoad vehicle 1's mass, inertia and "
        "axle distances; cornering stiffnesses 90 and 110 kN/rad)",
        "params": params_dict(VehicleParams()),
    }


def resolve_mpc_model(spec: Any = None, *, meta: Any = None) -> tuple[VehicleParams, dict]:
    """The parameters of the MPC's model (:class:`FrenetBicycle`) that ``spec`` names, and
    their record (``{"name", "params", ...}``, for run configs and metrics).

    Parameters
    ----------
    spec : None, str, Path, Car or VehicleParams
        ``None`` or ``"paper"``: :class:`VehicleParams` ``()``, the paper's car (the shipped
        reproduction's model); ``"auto"``: the known parameters of the car the dataset's
        ``meta.json`` names (``meta``; CommonRoad's vehicle ``params_id``:
        :func:`~lmpcil.vehicle.car_of_commonroad`; the Pacejka plant: its
        ``vehicle_params``); a car file's path (:func:`~lmpcil.vehicle.load_car`, e.g. written
        by ``lmpcil identify``); a :class:`~lmpcil.vehicle.Car` (its
        :meth:`~lmpcil.vehicle.Car.mpc_params`) or :class:`VehicleParams` itself.
    meta : dict or Dataset, optional
        The dataset's ``meta.json`` (or an object with a ``meta``), for ``"auto"``.

    Raises
    ------
    MPCModelNotNamedError
        ``"auto"`` and the data names no car whose parameters lmpcil knows.
    InvalidInputError
        Any other ``spec``.
    """
    from .carfile import Car, load_car, params_dict

    if spec is None or (isinstance(spec, str) and spec == "paper"):
        return VehicleParams(), paper_model_record()
    if isinstance(spec, VehicleParams):
        if spec == VehicleParams():
            return spec, paper_model_record()
        return spec, {"name": "given", "params": params_dict(spec)}
    if isinstance(spec, Car):
        return spec.mpc_params(), {**spec.describe(), "name": spec.name}
    if isinstance(spec, Path) or (isinstance(spec, str) and spec.lower().endswith(".json")):
        car = load_car(spec)
        return car.mpc_params(), {**car.describe(), "file": os.fspath(spec)}
    if isinstance(spec, str) and spec == "auto":
        return _known_model(meta)
    raise InvalidInputError(
        f"unknown MPC model {spec!r}; expected one of {', '.join(MPC_MODEL_SPECS)}"
    )


def _known_model(meta: Any) -> tuple[VehicleParams, dict]:
    """The known parameters of the car a dataset's ``meta.json`` names (``"auto"``)."""
    from .carfile import car_of_commonroad, params_dict

    if meta is not None and not isinstance(meta, Mapping):
        meta = getattr(meta, "meta", meta)
    if not isinstance(meta, Mapping):
        raise MPCModelNotNamedError(
            f"MPC model 'auto' needs the dataset's meta.json; {MPC_MODEL_ADVICE}"
        )
    found = meta.get("plant")
    record: Mapping[str, Any] = found if isinstance(found, Mapping) else {}
    where = f"dataset {meta['dataset']!r}" if isinstance(meta.get("dataset"), str) else "the data"
    name = record.get("name")
    if name in ("commonroad", "commonroad-reference"):
        extra = record.get("params") or {}
        if not isinstance(extra, Mapping):
            raise InvalidInputError(
                f"{where}'s meta.json 'plant' 'params' must be a dict, got {extra!r}"
            )
        values = {**record, **extra}
        if values.get("overrides"):
            raise MPCModelNotNamedError(
                f"{where}'s car is CommonRoad's with changed parameters ({values['overrides']}), "
                f"whose model lmpcil does not know; {MPC_MODEL_ADVICE}"
            )
        speed = values.get("speed_set_point_mps", VehicleParams().vx)
        if isinstance(speed, bool) or not isinstance(speed, int | float) or not speed > 0:
            raise InvalidInputError(
                f"{where}'s meta.json 'plant' 'speed_set_point_mps' must be a number > 0 [m/s], "
                f"got {speed!r}"
            )
        car = car_of_commonroad(values.get("params_id", 1), vx=float(speed))
        return car.params, {**car.describe(), "name": f"known: {car.name}", "from": where}
    if name == "nonlinear":
        params = vehicle_params_from(
            record.get("vehicle_params", record.get("params")) or {}, where
        )
        return params, {"name": "known: the Pacejka plant", "params": params_dict(params)}
    raise MPCModelNotNamedError(
        f"{where} names {'no car' if name is None else f'car {name!r}'}, whose parameters "
        f"lmpcil does not know, and lmpcil will not guess them; {MPC_MODEL_ADVICE}"
    )


__all__ = [
    "MPC_MODEL_ADVICE",
    "MPC_MODEL_SPECS",
    "MPCModelNotNamedError",
    "paper_model_record",
    "resolve_mpc_model",
    "PLANT_ADVICE",
    "PLANT_SPECS",
    "PlantNotNamedError",
    "plant_from_meta",
    "plant_from_record",
    "resolve_plant",
]
