"""Tests of ``generate_demos(..., vehicle=K)``: demonstrations driven by CommonRoad's other cars."""

from __future__ import annotations

import json

import pytest

from lmpcil.errors import InvalidInputError
from lmpcil.human import SHIPPED_DEMOS, generate_demos, load_dataset

KW = dict(datasets=("D1",), laps=1, plant="commonroad", progress=False, max_steps=12, plots=False)


def test_vehicle_2_is_driven_and_recorded(tmp_path, track):
    generate_demos(tmp_path / "v1", track=track, **KW)
    generate_demos(tmp_path / "v2", track=track, vehicle=2, **KW)
    meta1 = json.loads((tmp_path / "v1" / "D1" / "meta.json").read_text())
    meta2 = json.loads((tmp_path / "v2" / "D1" / "meta.json").read_text())
    assert meta2["plant"]["params_id"] == 2
    assert meta2["plant"]["vehicle"] == "CommonRoad vehicle 2 (BMW 320i)"
    assert meta1["plant"]["params_id"] == 1
    shipped = json.loads((SHIPPED_DEMOS / "D1" / "meta.json").read_text())
    assert meta1["plant"]["vehicle"] == shipped["plant"]["vehicle"]  # vehicle 1 unchanged
    lap1 = load_dataset(tmp_path / "v1" / "D1").laps[0]
    lap2 = load_dataset(tmp_path / "v2" / "D1").laps[0]
    assert lap1.n == lap2.n == 12
    assert abs(lap1["yaw_rate"] - lap2["yaw_rate"]).max() > 1e-6  # another car


def test_vehicle_3_is_accepted(tmp_path, track):
    generate_demos(tmp_path, track=track, vehicle=3, **{**KW, "max_steps": 3})
    meta = json.loads((tmp_path / "D1" / "meta.json").read_text())
    assert meta["plant"]["vehicle"] == "CommonRoad vehicle 3 (VW Vanagon)"


def test_vehicles_without_a_multibody_model_are_refused(tmp_path, track):
    with pytest.raises(InvalidInputError, match="vehicle 4 .*semi-trailer truck.*no multi-body"):
        generate_demos(tmp_path, track=track, vehicle=4, **KW)
    for bad in (0, 5, True, "2"):
        with pytest.raises(InvalidInputError, match="one of 1, 2, 3"):
            generate_demos(tmp_path, track=track, vehicle=bad, **KW)
    with pytest.raises(InvalidInputError, match="needs plant='commonroad'"):
        generate_demos(tmp_path, track=track, vehicle=2, **{**KW, "plant": "nonlinear"})
    assert not any(tmp_path.iterdir())  # refused before anything is driven or written
