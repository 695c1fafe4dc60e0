"""The declared plant interface (lmpcil.vehicle.Plant): every built-in plant satisfies it, its
record names the car, and resolve_plant turns what a user names into a plant."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import lmpcil
from lmpcil.errors import InvalidInputError
from lmpcil.vehicle import (
    CommonRoadBatch,
    FrenetBicycle,
    ModelPlant,
    MultiBodyBatch,
    NonlinearPlant,
    Plant,
    PlantNotNamedError,
    VehicleParams,
    check_plant,
    make_plant,
    plant_from_record,
    resolve_plant,
)

DEMOS = Path(lmpcil.__file__).parent / "data" / "demos"


def _meta(name: str) -> dict:
    return json.loads((DEMOS / name / "meta.json").read_text(encoding="utf-8"))


def _builtin(track):
    return {
        "nonlinear": NonlinearPlant(VehicleParams(), track),
        "commonroad": MultiBodyBatch(track),
        "commonroad-reference": CommonRoadBatch(track),
        "model": ModelPlant(FrenetBicycle(VehicleParams(), track)),
    }


def test_every_builtin_plant_is_a_plant_and_names_its_car(track):
    for name, plant in _builtin(track).items():
        assert isinstance(plant, Plant), name
        assert check_plant(plant, dt=0.1) is plant
        record = plant.describe()
        assert json.loads(json.dumps(record, allow_nan=False)) == record  # JSON as it is
        assert record["name"] == name and isinstance(record["model"], str)
        assert isinstance(record["params"], dict) and record["params"]
    mb = MultiBodyBatch(track, params_id=2, overrides={"m": 1400.0}).describe()["params"]
    assert mb["params_id"] == 2 and "BMW 320i" in mb["vehicle"]
    assert mb["overrides"] == {"m": 1400.0}
    nl = NonlinearPlant(VehicleParams(m=1500.0), track).describe()["params"]
    assert nl["m"] == 1500.0 and set(nl) == set(VehicleParams.__dataclass_fields__)


def test_the_plant_interface_is_exported_from_lmpcil():
    assert lmpcil.Plant is Plant and lmpcil.resolve_plant is resolve_plant
    assert issubclass(lmpcil.PlantNotNamedError, InvalidInputError)


def test_a_builtin_plant_steps_through_the_interface(track):
    x0 = torch.tensor([[0.0, 0.0, 10.0, 0.5, 0.01, 0.0], [0.0, 0.0, 20.0, -0.5, 0.0, 0.0]])
    for name, plant in _builtin(track).items():
        xp = plant.initial_state(x0.double())
        xp = plant.step(xp, torch.full((2, 1), 0.01, dtype=torch.float64))
        x = plant.observe(xp)
        assert x.shape == (2, 6), name
        assert plant.lateral_acceleration(xp).shape == (2,), name
        assert torch.all(x[:, 2] > x0[:, 2]), name  # the cars went forward


class _NoObserve:
    dt = 0.1

    def initial_state(self, x):
        return x

    def step(self, xp, u):
        return xp

    def lateral_acceleration(self, xp):
        return xp[:, 0]


def test_a_non_plant_is_refused_naming_what_it_lacks(track):
    with pytest.raises(InvalidInputError, match=r"lacks observe, describe"):
        check_plant(_NoObserve())
    assert not isinstance(_NoObserve(), Plant)
    with pytest.raises(InvalidInputError, match=r"lacks observe, describe"):
        resolve_plant(_NoObserve(), track)
    with pytest.raises(InvalidInputError, match=r"lacks dt, initial_state"):
        check_plant("nonlinear")

    class BadRecord(_NoObserve):
        def observe(self, xp):
            return xp

        def describe(self):
            return {"model": "no name"}

    with pytest.raises(InvalidInputError, match=r"must name the car"):
        check_plant(BadRecord())
    BadRecord.describe = lambda self: {"name": "mine", "params": {"k": float("nan")}}
    with pytest.raises(InvalidInputError, match=r"JSON-serialisable"):
        check_plant(BadRecord())
    BadRecord.describe = lambda self: {"name": "mine", "params": {}}
    check_plant(BadRecord())
    with pytest.raises(InvalidInputError, match=r"dt must be 0.05 s"):
        check_plant(BadRecord(), dt=0.05)


def test_resolve_plant_by_name_and_object(track):
    assert (
        resolve_plant("commonroad", track).describe() == make_plant("commonroad", track).describe()
    )
    assert isinstance(resolve_plant("commonroad-reference", track), CommonRoadBatch)
    car = VehicleParams(m=1400.0)
    nl = resolve_plant("nonlinear", track, params=car)
    assert isinstance(nl, NonlinearPlant) and nl.params == car
    mine = NonlinearPlant(VehicleParams(), track)
    assert resolve_plant(mine, track) is mine
    with pytest.raises(InvalidInputError, match=r"unknown plant 'bicycle'.*auto"):
        resolve_plant("bicycle", track)


@pytest.mark.parametrize("dataset", ["D1", "D2"])
def test_auto_on_the_shipped_data_is_todays_plant(track, dataset):
    meta = _meta(dataset)
    plant = resolve_plant("auto", track, meta=meta)
    today = make_plant("commonroad", track)  # the training plant of the shipped data
    assert type(plant) is MultiBodyBatch and plant.params_id == 1
    np.testing.assert_array_equal(plant.q, today.q)  # every parameter, bit for bit
    assert plant.describe() == today.describe()
    assert (plant.dt, plant.rtol, plant.atol, plant.max_steps) == (
        today.dt,
        today.rtol,
        today.atol,
        today.max_steps,
    )


def test_auto_on_a_pacejka_dataset_and_a_record(track):
    params = {k: float(v) for k, v in vars(VehicleParams(m=1300.0)).items()}
    meta = {"dataset": "mine", "plant": {"name": "nonlinear", "vehicle_params": params}}
    plant = resolve_plant("auto", track, meta=meta)
    assert isinstance(plant, NonlinearPlant) and plant.params == VehicleParams(m=1300.0)
    # a plant's own record builds it back
    for original in (plant, MultiBodyBatch(track, params_id=3, overrides={"p_dy1": 0.8})):
        rebuilt = plant_from_record(original.describe(), track)
        assert type(rebuilt) is type(original) and rebuilt.describe() == original.describe()
    with pytest.raises(InvalidInputError, match=r"unknown vehicle parameters wheels"):
        resolve_plant("auto", track, meta={"plant": {"name": "nonlinear", "params": {"wheels": 4}}})
    with pytest.raises(InvalidInputError, match=r"cannot build from a record"):
        plant_from_record({"name": "kinematic", "params": {}}, track)


@pytest.mark.parametrize("meta", [{"dataset": "mine", "laps": []}, {"plant": {}}, None])
def test_auto_on_a_dataset_that_names_no_car_says_what_to_pass(track, meta):
    with pytest.raises(PlantNotNamedError) as info:
        resolve_plant("auto", track, meta=meta)
    text = str(info.value)
    for advice in (
        "--plant commonroad",
        "--plant nonlinear",
        "--plant car.json",
        "lmpcil identify",
    ):
        assert advice in text
    if meta and "dataset" in meta:
        assert "dataset 'mine' names no car" in text


def test_auto_reads_a_datasets_meta_attribute(track):
    class Data:
        meta = _meta("D2")

    assert isinstance(resolve_plant("auto", track, meta=Data()), MultiBodyBatch)


def test_a_car_file_is_read_by_the_car_file_module(track, tmp_path):
    from dataclasses import asdict

    from lmpcil.vehicle import NonlinearPlant, car_of_commonroad, save_car

    missing = tmp_path / "none.json"
    with pytest.raises(Exception, match=r"none\.json"):
        resolve_plant(missing, track)
    with pytest.raises(Exception, match=r"none\.json"):
        resolve_plant(str(missing), track)
    # a car file's car, as a Path or a string: the Pacejka plant of its parameters
    car = car_of_commonroad(2)
    save_car(car, tmp_path / "bmw.json")
    for spec in (tmp_path / "bmw.json", str(tmp_path / "bmw.json")):
        plant = resolve_plant(spec, track)
        assert isinstance(plant, NonlinearPlant) and plant.params == car.params
        assert plant.describe()["params"] == asdict(car.params)
        assert plant.describe()["params"]["m"] != 1225.8878467253344  # not vehicle 1's
