"""The human driver model drives any lmpcil.vehicle.Plant (a batch of one): the Pacejka plant
as the removed adapter drove it, bit for bit; the batched multi-body car as CommonRoad's own
function drives it; a class of the user's own; anything else is refused naming what it lacks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lmpcil.errors import InvalidInputError
from lmpcil.human import HumanDriver, StyleD1, StyleD2, TorchPlantAdapter, drive
from lmpcil.vehicle import CommonRoadPlant, MultiBodyBatch, NonlinearPlant, VehicleParams


def _drive(track, plant, style=StyleD2, steps=40, laps=1):
    return drive(track, HumanDriver(track, style(), seed=3), plant, laps=laps, max_steps=steps)


def test_the_pacejka_plant_drives_as_the_deprecated_adapter_did(track):
    with pytest.warns(DeprecationWarning, match=r"pass NonlinearPlant"):
        old = TorchPlantAdapter(track, substeps=4)
    assert isinstance(old, NonlinearPlant)
    a = _drive(track, old, steps=900, laps=2)  # across the start line (a 1200 m lap)
    b = _drive(track, NonlinearPlant(VehicleParams(), track, substeps=4), steps=900, laps=2)
    assert len(a) == len(b) == 2
    for ra, rb in zip(a, b, strict=True):
        for k in ra.columns:
            np.testing.assert_array_equal(ra.columns[k], rb.columns[k])
    assert b[1].columns["s"][0] < 15.0  # the second lap starts at the line, s wrapped
    # the pose is the road's of the observed state, the speed the car's vx
    cols = b[0].columns
    gx, gy, _ = track.to_cartesian(
        torch.as_tensor(cols["s"]),
        torch.as_tensor(cols["d"]),
        torch.as_tensor(cols["heading_error"]),
    )
    np.testing.assert_allclose(cols["x"], gx.numpy(), atol=1e-9)
    np.testing.assert_array_equal(cols["vx"], VehicleParams().vx)


def test_the_batched_multibody_car_drives_as_commonroads_function(track):
    a = _drive(track, MultiBodyBatch(track), steps=30)[0].columns
    b = _drive(track, CommonRoadPlant(track), steps=30)[0].columns
    for k in ("s", "d", "heading_error", "steering_angle", "x", "y", "vx"):
        np.testing.assert_allclose(a[k], b[k], atol=1e-6, err_msg=k)


class KinematicCar:
    """A plant of the user's own, without global_pose or speed."""

    def __init__(self, track):
        self.track, self.dt = track, 0.1

    def initial_state(self, x):
        return torch.as_tensor(x, dtype=torch.float64).clone()

    def observe(self, xp):
        return xp

    def step(self, xp, u):
        vx, kappa = 10.0, self.track.curvature(xp[:, 2])
        s_dot = vx * torch.cos(xp[:, 4]) / (1 - kappa * xp[:, 3])
        r = vx * torch.tan(xp[:, 5]) / 2.5
        rates = [0 * r, 0 * r, s_dot, vx * torch.sin(xp[:, 4]), r - kappa * s_dot, u[:, 0]]
        out = xp + self.dt * torch.stack(rates, dim=1)
        out[:, 1] = vx * torch.tan(out[:, 5]) / 2.5
        return out

    def lateral_acceleration(self, xp):
        return 10.0 * xp[:, 1]

    def describe(self):
        return {"name": "kinematic", "model": "kinematic bicycle", "params": {"vx": 10.0}}


def test_a_users_own_plant_is_driven_and_its_speed_recorded(track):
    recs = _drive(track, KinematicCar(track), style=StyleD1, steps=50)
    cols = recs[0].columns
    assert cols["s"].size == 50 and np.all(np.abs(cols["d"]) < 2.0)
    np.testing.assert_array_equal(cols["vx"], 10.0)  # describe()["params"]["vx"]


def test_a_non_plant_is_refused_naming_what_it_lacks(track):
    class Half:
        dt = 0.1

        def step(self, xp, u):
            return xp

    with pytest.raises(InvalidInputError, match=r"lacks initial_state, observe"):
        _drive(track, Half())
