"""Tests of lmpcil.vehicle.carfile: the car file's round trip and every refusal."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from lmpcil.errors import DataFormatError, InvalidInputError, MissingFileError, UnknownOptionError
from lmpcil.vehicle import (
    Car,
    FrenetBicycle,
    ModelPlant,
    NonlinearPlant,
    VehicleParams,
    car_of_commonroad,
    load_car,
    save_car,
)
from lmpcil.vehicle.carfile import check_multibody_vehicle, params_dict


def _car(**kw) -> Car:
    params = replace(VehicleParams(), cf=80_000.0, cr=120_000.0)
    return Car(name="test car", model="pacejka", params=params, source={"laps": [1, 2]}, **kw)


def test_round_trip_is_exact(tmp_path):
    car = _car()
    path = save_car(car, tmp_path / "car.json")
    back = load_car(path)
    assert back == car
    data = json.loads(path.read_text())
    assert data["format"] == "lmpcil-car" and data["version"] == 1
    assert set(data) == {"format", "version", "name", "model", "params", "source"}
    assert data["params"] == params_dict(car.params)
    assert save_car(back, tmp_path / "again.json").read_bytes() == path.read_bytes()


def test_car_members(track):
    car = _car()
    plant = car.make_plant(track)
    assert isinstance(plant, NonlinearPlant) and plant.params == car.params
    assert car.mpc_params() == car.params
    rec = car.describe()
    assert rec["name"] == "test car" and rec["model"] == "pacejka"
    assert rec["params"]["cf"] == 80_000.0 and rec["source"] == {"laps": [1, 2]}
    json.dumps(rec)
    lin = Car("bicycle", "linear-bicycle", car.params)
    model_plant = lin.make_plant(track)
    assert isinstance(model_plant, ModelPlant) and isinstance(model_plant.model, FrenetBicycle)


def test_car_of_commonroad_is_the_known_car():
    car = car_of_commonroad(2)
    assert car.model == "pacejka" and "BMW 320i" in car.name
    assert car.params.m == pytest.approx(1093.2952334674046)
    assert car.params.lf == pytest.approx(1.1561957064)
    assert car.source["params_id"] == 2
    assert car_of_commonroad(3, vx=10.0).params.vx == 10.0
    with pytest.raises(InvalidInputError, match="no multi-body model"):
        car_of_commonroad(4)
    with pytest.raises(InvalidInputError, match="one of 1, 2, 3"):
        check_multibody_vehicle(True)
    with pytest.raises(InvalidInputError, match="one of 1, 2, 3"):
        check_multibody_vehicle(7)


def test_car_refuses_bad_fields():
    p = VehicleParams()
    with pytest.raises(InvalidInputError, match="name"):
        Car("", "pacejka", p)
    with pytest.raises(UnknownOptionError, match="Car.model"):
        Car("x", "kinematic", p)
    with pytest.raises(InvalidInputError, match="VehicleParams"):
        Car("x", "pacejka", {"m": 1.0})  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="source"):
        Car("x", "pacejka", p, source=[1])  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="Car"):
        save_car("car", "x.json")  # type: ignore[arg-type]


def _write(tmp_path, data, raw: str | None = None):
    path = tmp_path / "car.json"
    path.write_text(raw if raw is not None else json.dumps(data))
    return path


def _valid() -> dict:
    return {
        "format": "lmpcil-car",
        "version": 1,
        "name": "x",
        "model": "pacejka",
        "params": params_dict(VehicleParams()),
        "source": {},
    }


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.update(format="lmpcil-track"), "field 'format': unknown format"),
        (lambda d: d.pop("format"), "field 'format': unknown format"),
        (lambda d: d.update(version=2), "field 'version': unsupported version 2"),
        (lambda d: d.update(version=True), "field 'version': unsupported version"),
        (lambda d: d.update(colour="red"), "field 'colour': unknown key"),
        (lambda d: d.pop("params"), "field 'params': missing required key"),
        (lambda d: d.update(name=""), "field 'name': must be a non-empty string"),
        (lambda d: d.update(model="mb"), "field 'model': must be one of"),
        (lambda d: d.update(params=[1.0]), "field 'params': must be an object"),
        (lambda d: d["params"].update(wings=2.0), "field 'params.wings': unknown key"),
        (lambda d: d["params"].pop("cf"), "field 'params.cf': missing required key"),
        (lambda d: d["params"].update(m="heavy"), "field 'params.m': must be a number"),
        (lambda d: d["params"].update(m=True), "field 'params.m': must be a number"),
        (lambda d: d["params"].update(m=-1.0), "field 'params.m': .*must be > 0"),
        (lambda d: d["params"].update(steer_lag_s=-0.1), "field 'params.steer_lag_s'"),
        (lambda d: d.update(source="x"), "field 'source': must be an object"),
    ],
)
def test_load_refuses(tmp_path, edit, match):
    data = _valid()
    edit(data)
    with pytest.raises(DataFormatError, match=match):
        load_car(_write(tmp_path, data))


def test_load_refuses_non_json_and_non_finite(tmp_path):
    text = json.dumps(_valid()).replace('"m": 1225.8878467253344', '"m": NaN')
    with pytest.raises(DataFormatError, match="field 'params.m': must be a finite number"):
        load_car(_write(tmp_path, None, text))
    text = json.dumps({**_valid(), "source": {"a": [1.0]}}).replace("1.0]", "Infinity]")
    with pytest.raises(DataFormatError, match=r"field 'source.a\[0\]': must be finite"):
        load_car(_write(tmp_path, None, text))
    with pytest.raises(DataFormatError, match="not valid JSON"):
        load_car(_write(tmp_path, None, "{"))
    with pytest.raises(DataFormatError, match="given twice"):
        load_car(_write(tmp_path, None, '{"name": "a", "name": "b"}'))
    with pytest.raises(DataFormatError, match="must be an object"):
        load_car(_write(tmp_path, None, "[1, 2]"))
    path = tmp_path / "latin.json"
    path.write_bytes(b'{"name": "\xe9"}')
    with pytest.raises(DataFormatError, match="not UTF-8"):
        load_car(path)


def test_load_refuses_a_path_that_is_not_a_file(tmp_path):
    with pytest.raises(MissingFileError, match="does not exist"):
        load_car(tmp_path / "missing.json")
    with pytest.raises(MissingFileError, match="is a directory"):
        load_car(tmp_path)


def test_save_refuses_source_that_is_not_json(tmp_path):
    car = Car("x", "pacejka", VehicleParams(), source={"f": object()})
    with pytest.raises(InvalidInputError, match="not JSON data"):
        save_car(car, tmp_path / "car.json")
    assert not (tmp_path / "car.json").exists()
