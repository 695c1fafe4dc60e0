"""Tests of lmpcil.vehicle.identify: a car's parameters recovered from laps it drove."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lmpcil.errors import InvalidInputError, UnknownOptionError
from lmpcil.human.demos import Lap
from lmpcil.vehicle import (
    Car,
    FrenetBicycle,
    NonlinearPlant,
    VehicleParams,
    identify,
    load_car,
    prediction_error,
    save_car,
)


def _steering(n: int, amp: float, seed: int) -> np.ndarray:
    """A multi-sine steering-rate command [rad/s] at 10 Hz (random phases)."""
    t = np.arange(n) * 0.1
    ph = np.random.default_rng(seed).uniform(0, 2 * np.pi, 3)
    return amp * (
        np.sin(0.8 * t + ph[0]) + 0.6 * np.sin(2.1 * t + ph[1]) + 0.3 * np.sin(4.3 * t + ph[2])
    )


def _lap(number: int, sim, track, n: int, amp: float, seed: int, s0: float = 0.0) -> Lap:
    """``n`` samples of a model steered along the road by a simple feedback (wheel angle
    toward ``L kappa - 0.04 d - 0.4 th``) plus a multi-sine, as a lap (states read before each
    step; ``steering_angle`` the wheel angle the model reports)."""
    exc = _steering(n, amp, seed)
    x0 = torch.tensor([0.0, 0.0, s0, 0.3, 0.0, 0.0], dtype=torch.float64)
    rows, inputs = [], []
    with torch.no_grad():
        z = sim.initial_state(x0)
        for k in range(n):
            x = sim.observe(z)
            kappa = float(track.curvature(x[2]))
            want = 2.39 * kappa - 0.04 * float(x[3]) - 0.4 * float(x[4]) + exc[k]
            u = min(max((want - float(x[5])) / 0.3, -0.3), 0.3)
            rows.append(x.numpy().copy())
            inputs.append(u)
            z = sim.step(z, torch.tensor([u], dtype=torch.float64))
    xs = np.asarray(rows)
    kappa = track.curvature(torch.as_tensor(xs[:, 2])).numpy()
    data = {
        "time": np.arange(n) * 0.1,
        "s": xs[:, 2],
        "d": xs[:, 3],
        "heading_error": xs[:, 4],
        "vy": xs[:, 0],
        "yaw_rate": xs[:, 1],
        "steering_angle": xs[:, 5],
        "steering_rate": np.asarray(inputs),
        "curvature": kappa,
    }
    return Lap(Path(f"lap{number:02d}.csv"), number, data)


class _Model:
    """FrenetBicycle behind the plant's ``initial_state``/``observe``/``step``."""

    def __init__(self, params, track):
        self.m = FrenetBicycle(params, track)

    def initial_state(self, x):
        return x

    def observe(self, x):
        return x

    def step(self, x, u):
        return self.m.step(x, u)


def _dataset(laps) -> SimpleNamespace:
    return SimpleNamespace(name="synthetic", laps=tuple(laps), meta={"speed_mps": 50 / 3.6})


#: Options of a fast fit (the data are simulated with 2 substeps too).
FAST = {"substeps": 2, "horizon_s": 2.0}

TRUE = replace(VehicleParams(), cf=VehicleParams().cf * 1.2, cr=VehicleParams().cr * 0.8)


@pytest.fixture(scope="module")
def pacejka_laps(track):
    plant = NonlinearPlant(TRUE, track, substeps=2)  # (2 substeps: a fast test)
    return [
        _lap(1, plant, track, 160, 0.01, 1, s0=60.0),
        _lap(2, plant, track, 120, 0.01, 2, s0=300.0),
    ]


def test_pacejka_recovers_the_cornering_stiffnesses(pacejka_laps, track):
    ds = _dataset(pacejka_laps)
    res = identify(ds, [1], val_laps=[2], fit=("cf", "cr"), track=track, reference=TRUE, **FAST)
    found = res.car.params
    assert found.cf == pytest.approx(TRUE.cf, rel=0.02)
    assert found.cr == pytest.approx(TRUE.cr, rel=0.02)
    assert found.m == TRUE.m and found.steer_lag_s == TRUE.steer_lag_s  # not fitted
    rms = res.report["prediction_rms"]
    assert set(rms) == {"identified", "default", "reference"}
    assert rms["identified"]["3s"]["d"] < 0.1 * rms["default"]["3s"]["d"]
    # the truth predicts its own data but for the lag's start at the lap start (cmd = delta)
    assert rms["reference"]["3s"]["d"] < 0.005
    assert res.report["held_out"] and res.report["val_laps"] == [2]
    assert res.car.model == "pacejka" and res.car.source["laps"] == [1]
    assert "| identified |" in res.table()
    assert res.unidentifiable == []  # cf and cr are both determined


def test_the_lap_curvature_stands_in_for_the_road(pacejka_laps, track):
    """Without a road, kappa(s) from the laps' column: the same fit to a fraction of 1 %."""
    ds = _dataset(pacejka_laps)
    res = identify(ds, [1], fit=("cf", "cr"), max_iter=30, **FAST)
    assert res.car.params.cf == pytest.approx(TRUE.cf, rel=0.02)
    assert res.car.params.cr == pytest.approx(TRUE.cr, rel=0.02)
    assert not res.report["held_out"]


def test_linear_bicycle_recovers_its_stiffnesses(track):
    true = replace(VehicleParams(), cf=150_000.0, cr=95_000.0)
    lap = _lap(1, _Model(true, track), track, 150, 0.04, 3, s0=80.0)
    res = identify(_dataset([lap]), model="linear-bicycle", track=track)
    assert res.car.model == "linear-bicycle"
    assert res.car.params.cf == pytest.approx(true.cf, rel=0.01)
    assert res.car.params.cr == pytest.approx(true.cr, rel=0.01)
    assert res.report["fitted"] == ["cf", "cr"]
    err = prediction_error(_dataset([lap]), res.car, track=track)
    assert err["3s"]["d"] < 1e-3 and set(err) == {"1s", "3s"}


def test_the_curvature_names_what_a_straight_cannot_determine(track):
    """On a straight with small steering the tires stay linear: the friction coefficient is
    not seen, and m, iz, cf, cr scaled together never are."""
    straight = SimpleNamespace(
        curvature=lambda s: torch.zeros_like(torch.as_tensor(s, dtype=torch.float64)),
        curvature_derivative=lambda s: torch.zeros_like(torch.as_tensor(s, dtype=torch.float64)),
    )
    lap = _lap(1, NonlinearPlant(VehicleParams(), straight), straight, 60, 0.01, 4)
    res = identify(_dataset([lap]), fit=("m", "iz", "cf", "cr", "mu"), track=straight, max_iter=10)
    weak = res.unidentifiable
    assert any(w.startswith("mu") for w in weak), weak
    scale = [w for w in weak if set(w.split(":")[0].split(", ")) == {"m", "iz", "cf", "cr"}]
    assert scale, weak
    assert "+0.50 log m" in scale[0]
    curv = res.report["curvature"]
    assert len(curv["eigenvalues"]) == 5 and min(curv["relative"]) < 1e-4
    assert res.car.params.mu == pytest.approx(1.0, rel=1e-3)  # held by the prior


def test_the_car_file_of_an_identification_loads(pacejka_laps, tmp_path):
    res = identify(_dataset(pacejka_laps), [1], fit=("cf",), max_iter=5, **FAST)
    back = load_car(save_car(res.car, tmp_path / "car.json"))
    assert back == res.car and back.source["fitted"] == ["cf"]


def test_identify_refuses_bad_arguments(pacejka_laps):
    ds = _dataset(pacejka_laps)
    with pytest.raises(InvalidInputError, match=r"laps \[7\] not in the dataset"):
        identify(ds, [7])
    with pytest.raises(InvalidInputError, match="val_laps"):
        identify(ds, [1], val_laps=[3])
    with pytest.raises(UnknownOptionError, match="model"):
        identify(ds, [1], model="kinematic")
    with pytest.raises(UnknownOptionError, match="fitted parameter"):
        identify(ds, [1], model="linear-bicycle", fit=("mu",))
    with pytest.raises(InvalidInputError, match="distinct"):
        identify(ds, [1], fit=("cf", "cf"))
    with pytest.raises(InvalidInputError, match="horizon_s"):
        identify(ds, [1], horizon_s=0.0)
    with pytest.raises(InvalidInputError, match="too short"):
        identify(ds, [2], horizon_s=20.0)
    with pytest.raises(InvalidInputError, match="start must be a Car or VehicleParams"):
        identify(ds, [1], start={"m": 1.0})
    with pytest.raises(InvalidInputError, match="dataset must have laps"):
        identify(SimpleNamespace(laps=()), [1])
    assert isinstance(Car("x", "pacejka", TRUE), Car)
