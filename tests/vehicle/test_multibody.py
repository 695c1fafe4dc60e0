"""The batched multi-body car (lmpcil.vehicle.multibody) against CommonRoad's own function."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from vehiclemodels.init_mb import init_mb
from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb
from vehiclemodels.vehicle_parameters import setup_vehicle_parameters

from lmpcil.errors import InvalidInputError
from lmpcil.human.demos import load_dataset
from lmpcil.vehicle import CommonRoadPlant, MultiBodyBatch, make_plant
from lmpcil.vehicle import _mb_kernels as kernels
from lmpcil.vehicle.multibody import PARAMETER_NAMES, MBParameters, parameter_vector


def test_kernel_parameter_layout_matches_the_names():
    """The compiled right-hand side reads its parameters by name from :class:`MBParameters`,
    whose fields are :data:`PARAMETER_NAMES` (the one list): it reads every one of them, none
    by position, and a record built from the vector holds each value under its name."""
    assert MBParameters._fields == PARAMETER_NAMES
    src = Path(kernels.__file__).read_text()
    assert not re.search(r"\bq\[", src)
    assert set(re.findall(r"\bq\.(\w+)", src)) == set(PARAMETER_NAMES)
    p = setup_vehicle_parameters(vehicle_id=1)
    q = MBParameters(*parameter_vector(p, 13.89, 3.0, 2.0).tolist())
    assert (q.m, q.K_zt, q.steer_v_max, q.p_dy1) == (p.m, p.K_zt, p.steering.v_max, p.tire.p_dy1)
    assert (q.v_set, q.k_p, q.k_i, q.a_y_ext) == (13.89, 3.0, 2.0, 0.0)


@pytest.mark.parametrize("params_id", [1, 2, 3])
def test_rhs_equals_commonroads_function(params_id):
    """At random states near driving (both steering limits and a saturated input included)."""
    p = setup_vehicle_parameters(vehicle_id=params_id)
    q = MBParameters(*parameter_vector(p, 13.89, 3.0, 2.0).tolist())
    rng = np.random.default_rng(params_id)
    f, w = np.empty(30), np.empty(18)
    for trial in range(100):
        delta = rng.uniform(-0.1, 0.1) if trial > 2 else [p.steering.max, p.steering.min, 0][trial]
        x = np.asarray(
            init_mb(
                [0, 0, delta, rng.uniform(5, 30), rng.uniform(-3, 3), rng.uniform(-0.5, 0.5)]
                + [rng.uniform(-0.05, 0.05)],
                p,
            ),
            dtype=float,
        )
        x = x + rng.normal(0, 1e-3, 29) * (np.abs(x) + 1)
        z = np.concatenate([x, [rng.normal() * 0.1]])
        u = rng.uniform(-0.6, 0.6)  # beyond the +-0.4 rad/s limit sometimes
        acc = 3.0 * (13.89 - z[3]) + 2.0 * z[29]
        ref = np.asarray(vehicle_dynamics_mb(list(z[:29]), [u, acc], p) + [13.89 - z[3]])
        kernels.rhs(z, u, q, f, w)
        np.testing.assert_allclose(f, ref, rtol=1e-12, atol=1e-9)


def _windows(n_each: int):
    out = []
    for name in ("D1", "D2"):
        lap = load_dataset(name=name).laps[0]
        x = torch.as_tensor(lap.states, dtype=torch.float64)
        u = torch.as_tensor(lap["steering_rate"], dtype=torch.float64)
        for k0 in (0, 400)[:n_each]:
            out.append((x[k0], u[k0 : k0 + 100], x[k0 + 1 : k0 + 101]))
    return out


def _replay_reference(track, x0, u, **tol):
    car = CommonRoadPlant(track, **tol)
    car.reset(x0)
    return torch.stack([car.step(u[k]) for k in range(u.shape[0])])


def test_replay_agrees_with_commonroad_plant(track):
    """Demonstrated inputs replayed for 10 s from the human's states, every car in one batch:
    within 1e-6 m in ``d`` over 3 s and 1e-4 m over 10 s of CommonRoad's function (LSODA at
    rtol 1e-11; and at its defaults, the demonstrations' own tolerances, over 10 s)."""
    wins = _windows(1)
    car = MultiBodyBatch(track)
    x = car.initial_state(torch.stack([w[0] for w in wins]))
    rows = []
    for k in range(100):
        x = car.step(x, torch.stack([w[1][k] for w in wins]).reshape(-1, 1))
        rows.append(x)
    out = torch.stack(rows, dim=1)
    assert car.failed == []
    for b, (x0, u, recorded) in enumerate(wins):
        tight = _replay_reference(track, x0, u, rtol=1e-11, atol=1e-13)
        default = _replay_reference(track, x0, u)
        assert float((out[b, :30, 3] - tight[:30, 3]).abs().max()) < 1e-6
        assert float((out[b, :, 3] - tight[:, 3]).abs().max()) < 1e-4
        assert float((out[b, :, 3] - default[:, 3]).abs().max()) < 1e-4
        # the whole state, not only d (s unwrapped the same way; angles small)
        assert float((out[b] - tight).abs().max()) < 1e-4
        # and the car is the one that drove: the demonstration's recorded offsets
        assert float((out[b, :, 3] - recorded[:, 3]).abs().max()) < 1e-4


def test_lateral_acceleration_matches_the_reference(track):
    wins = _windows(1)[:1]
    car = MultiBodyBatch(track)
    ref = CommonRoadPlant(track, rtol=1e-11, atol=1e-13)
    x = car.initial_state(wins[0][0][None])
    ref.reset(wins[0][0])
    for k in range(20):
        x = car.step(x, wins[0][1][k].reshape(1, 1))
        ref.step(wins[0][1][k])
    assert abs(float(car.lateral_acceleration(x)[0]) - ref.lateral_acceleration()) < 1e-5


def test_failed_car_is_frozen_and_listed_while_the_others_go_on(track):
    wins = _windows(1)
    car = MultiBodyBatch(track)
    x = car.initial_state(torch.stack([w[0] for w in wins]))
    x = car.step(x, torch.zeros(2, 1))
    car._z[1, 3] = 0.05  # the second car "stops": outside the dynamic model (below 0.1 m/s)
    frozen = x[1].clone()
    x2 = car.step(x, torch.zeros(2, 1))
    assert car.failed == [1]
    assert "non-finite" in car.failures[1]
    assert torch.equal(x2[1], frozen)
    assert float(x2[0, 2]) > float(x[0, 2])  # the first car drove on
    x3 = car.step(x2, torch.zeros(2, 1))
    assert torch.equal(x3[1], frozen) and car.failed == [1]
    assert float(car.lateral_acceleration(x3)[1]) == 0.0


def test_too_many_steps_fails_the_car(track):
    car = MultiBodyBatch(track, max_steps=2)
    x = car.initial_state(_windows(1)[0][0][None])
    x2 = car.step(x, torch.zeros(1, 1))
    assert car.failed == [0] and "too many" in car.failures[0]
    assert torch.equal(x2, x)


def test_overrides_and_bad_input(track):
    heavy = MultiBodyBatch(track, overrides={"m": 1500.0, "m_s": 1368.0})
    assert heavy.q[PARAMETER_NAMES.index("m")] == 1500.0
    with pytest.raises(InvalidInputError, match="unknown CommonRoad parameter 'mass'"):
        MultiBodyBatch(track, overrides={"mass": 1.0})
    with pytest.raises(InvalidInputError, match="finite"):
        MultiBodyBatch(track, overrides={"m": float("nan")})
    with pytest.raises(InvalidInputError, match="params_id"):
        MultiBodyBatch(track, params_id=9)
    with pytest.raises(InvalidInputError, match="max_steps"):
        MultiBodyBatch(track, max_steps=0)
    car = MultiBodyBatch(track)
    with pytest.raises(InvalidInputError, match="call initial_state first"):
        car.step(torch.zeros(1, 6), torch.zeros(1, 1))
    x = car.initial_state(torch.zeros(2, 6))
    with pytest.raises(InvalidInputError, match="one value per car"):
        car.step(x, torch.zeros(3, 1))
    with pytest.raises(InvalidInputError, match="batch, 6"):
        car.initial_state(torch.zeros(6))


def test_make_plant_names(track):
    assert isinstance(make_plant("commonroad", track), MultiBodyBatch)
    assert type(make_plant("commonroad-reference", track)).__name__ == "CommonRoadBatch"


def test_a_wheel_at_standstill_fails_the_car_not_the_batch(track):
    """A division by zero inside the forces (a wheel's speed along itself at zero) is a
    non-finite state of that car, not an exception."""
    car = MultiBodyBatch(track)
    x = car.initial_state(_windows(1)[0][0][None].repeat(2, 1))
    car._z[0, 3] = 1.0  # slow car
    car._z[0, 5] = 2.0 * 1.0 / (0.5 * 1.423416)  # yaw rate: the inner rear wheel stands still
    car.step(x, torch.zeros(2, 1))
    assert car.failed == [0] and 1 not in car.failed
