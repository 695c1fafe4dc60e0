"""Which car a command trains and evaluates on, said out loud and recorded.

``lmpcil train`` and ``lmpcil evaluate`` take ``--plant``: ``auto`` (the default: the car the
dataset's ``meta.json`` names; the shipped data's is CommonRoad's multi-body car, vehicle 1),
a plant's name, or a car file (``lmpcil identify``). :func:`choose_plant` resolves it
(:func:`lmpcil.vehicle.resolve_plant`) and says where the choice came from; a run records the
plant's ``describe()`` in its config, and :func:`run_plant` builds that plant back, so that a
run is evaluated on the car it was trained on unless another is asked for.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..errors import InvalidInputError

#: What ``--plant`` takes, for the command line's help and errors.
PLANT_HELP = (
    "auto (the car the dataset's meta.json names: the shipped data's is CommonRoad's "
    "multi-body car, vehicle 1), commonroad (that car, batched), nonlinear (the Pacejka "
    "plant), commonroad-reference (CommonRoad's own function, one car at a time, slow), or a "
    "car file (.json, written by `lmpcil identify`)"
)


def plant_arg(text: str) -> str:
    """``--plant``'s argparse type: a plant's name, ``auto``, or an existing ``.json`` file
    (resolved to an absolute path, so that a run's record names it wherever it is read)."""
    from ..vehicle import PLANTS

    if text == "auto" or text in PLANTS:
        return text
    if text.lower().endswith(".json"):
        path = Path(text)
        if not path.is_file():
            raise argparse.ArgumentTypeError(
                f"car file {text} does not exist; write one with `lmpcil identify --data DIR "
                f"--out {text}`, or give one of: {PLANT_HELP}"
            )
        return str(path.resolve())
    raise argparse.ArgumentTypeError(f"unknown plant {text!r}; give {PLANT_HELP}")


def plant_text(record: dict) -> str:
    """A one-line description of a plant's ``describe()`` record."""
    params = record.get("params") or {}
    if "vehicle" in params:
        return f"{record['name']}: {params['vehicle']}"
    car = record.get("car")
    if isinstance(car, str):
        return f"{record['name']}: {car}"
    return f"{record['name']}: {record.get('model', 'a plant of its own')}"


def model_text(record: dict) -> str:
    """A one-line description of an MPC model's record (:func:`lmpcil.vehicle.resolve_mpc_model`):
    its name and cornering stiffnesses."""
    p = record.get("params") or {}
    if "cf" in p and "cr" in p:
        return f"{record['name']} (cf {p['cf'] / 1e3:.1f}, cr {p['cr'] / 1e3:.1f} kN/rad)"
    return str(record.get("name"))


def choose_plant(spec: Any, track, dataset) -> tuple[Any, dict, str]:
    """``(plant, its describe() record, where the choice came from)`` for ``spec`` (what
    ``--plant`` gave) on ``track``; ``"auto"`` reads ``dataset``'s ``meta.json`` and refuses
    a dataset that names no car (:class:`lmpcil.vehicle.PlantNotNamedError`, which says what to
    pass)."""
    from ..vehicle import resolve_plant
    from ..vehicle.plant import describe_record

    plant = resolve_plant(spec, track, meta=getattr(dataset, "meta", None))
    record = describe_record(plant)
    if spec == "auto":
        origin = f"the car that {Path(dataset.path) / 'meta.json'} names"
    elif isinstance(spec, str) and spec.lower().endswith(".json"):
        origin = f"the car file {spec}"
    else:
        origin = "--plant"
    return plant, record, origin


def run_plant(cfg: dict, track) -> tuple[Any, dict]:
    """The plant a saved run was trained on and its record, from the run's config: its
    ``"plant"`` record (runs of 0.9 on), else its settings' ``train_plant`` (older runs)."""
    from ..vehicle import make_plant, plant_from_record
    from ..vehicle.plant import describe_record

    record = cfg.get("plant")
    if record is None:
        plant = make_plant(cfg["settings"].get("train_plant", "commonroad"), track)
    else:
        plant = plant_from_record(record, track, where="the run's plant record")
    return plant, describe_record(plant)


def evaluation_plant(spec: Any, cfg: dict, track, dataset) -> tuple[Any, dict, str]:
    """``evaluate``'s plant: ``spec`` when given (:func:`choose_plant`), else the run's own
    (:func:`run_plant`)."""
    if spec is None:
        plant, record = run_plant(cfg, track)
        return plant, record, "the run's training plant"
    return choose_plant(spec, track, dataset)


def condition_spec(spec: Any, cfg: dict, plant, track=None) -> Any:
    """What ``evaluate --condition`` drives: ``--plant`` as given (``spec``); else the run's
    plant (``plant``) by its name when it is that built-in plant as :func:`make_plant` builds
    it (so that a condition may change CommonRoad's car), or else the plant object itself
    (under which a condition that changes the car is refused, saying so)."""
    from ..vehicle import PLANTS, make_plant
    from ..vehicle.plant import describe_record

    if spec is not None:
        return spec
    record = describe_record(plant)
    name = record["name"]
    road = getattr(plant, "track", None) if track is None else track
    if name in PLANTS and road is not None and describe_record(make_plant(name, road)) == record:
        return name
    return plant


def check_plant_record(record: Any, where: str) -> None:
    """Refuse a run config's ``"plant"`` that is not a plant's ``describe()`` record."""
    if not isinstance(record, dict) or not isinstance(record.get("name"), str):
        raise InvalidInputError(
            f"{where}: the run's config field 'plant' must be a plant's describe() record (a "
            f"dict with a 'name'), got {record!r}; is this an `lmpcil train` run?"
        )


__all__ = [
    "model_text",
    "PLANT_HELP",
    "check_plant_record",
    "choose_plant",
    "condition_spec",
    "evaluation_plant",
    "plant_arg",
    "plant_text",
    "run_plant",
]
