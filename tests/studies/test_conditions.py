"""The named conditions of the generalization study and the human-likeness discriminator: each
condition changes what it says, at a small size; the discriminator cannot tell the human from
himself and always tells a wrong policy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lmpcil.errors import InvalidInputError
from lmpcil.human import check_dataset_track, load_dataset
from lmpcil.human.demos import SHIPPED_DEMOS
from lmpcil.paper import TH, D
from lmpcil.studies import conditions as C
from lmpcil.studies.evaluation import closed_loop_eval
from lmpcil.studies.likeness import (
    discriminator_accuracy,
    human_likeness,
    human_vs_human,
    human_windows,
    window_features,
)
from lmpcil.studies.settings import ExperimentSettings
from lmpcil.studies.training import make_policy
from lmpcil.vehicle import MultiBodyBatch, NonlinearPlant, VehicleParams
from lmpcil.vehicle.multibody import PARAMETER_NAMES


@pytest.fixture(scope="module")
def d1():
    return load_dataset(SHIPPED_DEMOS / "D1")


def _start(track, n=1, d=0.0):
    x = torch.zeros(n, 6, dtype=torch.float64)
    x[:, 2] = 5.0 + 10.0 * torch.arange(n)  # from the first straight
    x[:, D] = d
    return x


def _drive(car, x0, steps, u=0.0):
    xp = car.initial_state(x0)
    for _ in range(steps):
        xp = car.step(xp, torch.full((x0.shape[0], 1), u, dtype=torch.float64))
    return car.observe(xp), car.lateral_acceleration(xp)


def test_every_condition_is_documented_and_unknown_names_are_refused():
    assert list(C.CONDITIONS)[0] == "nominal" and len(C.CONDITIONS) == 9
    for name, c in C.CONDITIONS.items():
        assert c.name == name and c.what and c.why
        assert f"``{name}``" in C.__doc__
    with pytest.raises(InvalidInputError, match="unknown condition 'icy'.*nominal"):
        C.get_condition("icy")


def test_displaced_moves_each_start_in_turn(track):
    x0 = _start(track, 5)
    moved = C.displaced_starts(C.CONDITIONS["displaced"], x0)
    deg = math.pi / 180
    np.testing.assert_allclose(moved[:, D].numpy(), [1, -1, 1, -1, 1])
    np.testing.assert_allclose(moved[:, TH].numpy(), np.array([3, -3, -3, 3, 3]) * deg)
    assert torch.equal(C.displaced_starts(C.CONDITIONS["nominal"], x0), x0)
    assert torch.equal(x0[:, D], torch.zeros(5, dtype=torch.float64))  # not changed in place
    # the demonstrator's car starts where it is put
    car = MultiBodyBatch(track)
    np.testing.assert_allclose(car.initial_state(moved)[:, [D, TH]], moved[:, [D, TH]], atol=1e-9)


def test_narrow_lane_moves_the_mpc_rows_and_the_safety_metric(track, d1):
    cond = C.CONDITIONS["narrow-lane"]
    assert cond.lane_width(4.5) == 3.5 and cond.lane_width(8.0) == 7.0
    policy = make_policy("d1-static", track, 4.5, VehicleParams())
    before = policy.head.values()["dbar"]
    C.adapt_policy(policy, "d1-static", track, 3.5)
    assert policy.mpc.config.lane_width == 3.5 and not policy.mpc.config.soft
    C.adapt_policy(policy, "d1-static", track, 3.5, soft=True)
    assert policy.mpc.config.soft and policy.mpc.config.lane_width == 3.5
    C.adapt_policy(policy, "d1-static", track, 3.5)
    assert policy.head.values()["dbar"] == before  # the learned reference stays in metres
    settings = ExperimentSettings.quick()
    mpc = policy.mpc
    pol, human = C.evaluate_condition(policy, "d1-static", cond, d1, track, settings, windows=2)
    assert policy.mpc is mpc and policy.track is track  # adapted for the evaluation only
    _, human_nom = C.evaluate_condition(
        make_policy("d1-static", track, 4.5, VehicleParams()),
        "d1-static",
        "nominal",
        d1,
        track,
        settings,
        windows=2,
    )
    assert pol["safety_violations"] == 0
    # the human's own path is measured against the narrower lane
    assert human["max_excursion_m"] >= human_nom["max_excursion_m"]


def test_low_friction_lowers_the_cars_grip(track):
    cond = C.CONDITIONS["low-friction"]
    car = C.condition_plant(cond, track)
    nominal = MultiBodyBatch(track)
    i = PARAMETER_NAMES.index("p_dy1")
    assert car.q[i] == pytest.approx(0.6 * nominal.q[i])
    # a steering ramp to the rate limit for 2 s: the slippery car turns less
    _, ay_low = _drive(car, _start(track), 20, u=0.4)
    _, ay_dry = _drive(nominal, _start(track), 20, u=0.4)
    assert abs(float(ay_low[0])) < 0.9 * abs(float(ay_dry[0]))


def test_heavy_load_adds_mass_and_starts_at_rest(track):
    cond = C.CONDITIONS["heavy-load"]
    over = cond.car_overrides()
    car = C.condition_plant(cond, track)
    nominal = MultiBodyBatch(track)
    m = PARAMETER_NAMES.index("m")
    assert car.q[m] == pytest.approx(nominal.q[m] + 250.0)
    assert over["I_z"] > nominal.q[PARAMETER_NAMES.index("I_z")]
    # the initial state (CommonRoad's init_mb: the tires' static deflection) is the heavier
    # car's: its tires start more compressed
    car.initial_state(_start(track))
    nominal.initial_state(_start(track))
    for k in (16, 21):  # front and rear unsprung heave
        assert car._z[0, k] > 1.1 * nominal._z[0, k] > 0
    # the heavier car rolls more slowly into a curve
    _, ay_heavy = _drive(car, _start(track), 5, u=0.4)
    _, ay_light = _drive(MultiBodyBatch(track), _start(track), 5, u=0.4)
    assert float(ay_heavy[0]) != pytest.approx(float(ay_light[0]), rel=1e-3)


def test_cross_slope_pushes_the_car_to_its_right(track):
    cond = C.CONDITIONS["cross-slope"]
    assert cond.lateral_accel == pytest.approx(-0.4899, abs=1e-3)
    sloped, _ = _drive(C.condition_plant(cond, track), _start(track), 30)
    flat, _ = _drive(MultiBodyBatch(track), _start(track), 30)
    # with the wheel held straight the sloped car ends further right (the tires take most of
    # the slope's pull by a small sideslip; 0.18 m after 3 s)
    assert float(sloped[0, D]) < float(flat[0, D]) - 0.1


def test_the_road_departure_cut_off_is_the_trained_lanes(track, d1):
    """A narrower lane moves the safety metric, not the 3 w cut-off where a car is frozen."""
    policy = make_policy("bco", track, 4.5, VehicleParams())  # an untrained network leaves
    settings = ExperimentSettings.quick()
    nominal, _ = C.evaluate_condition(policy, "bco", "nominal", d1, track, settings, windows=2)
    narrow, _ = C.evaluate_condition(policy, "bco", "narrow-lane", d1, track, settings, windows=2)
    assert nominal["max_deviation_m"] == narrow["max_deviation_m"] > 10  # the same drive
    assert narrow["max_excursion_m"] == pytest.approx(nominal["max_excursion_m"] + 0.5)


def test_an_unseen_road_needs_a_d1_or_d2_dataset(track, d1):
    with pytest.raises(InvalidInputError, match="named 'mine'"):
        C.condition_data(C.CONDITIONS["unseen-road"], "mine", track, d1)


def test_a_car_condition_needs_the_demonstrators_car(track):
    with pytest.raises(InvalidInputError, match="'commonroad', not 'nonlinear'"):
        C.condition_plant(C.CONDITIONS["low-friction"], track, "nonlinear")
    assert isinstance(
        C.condition_plant(C.CONDITIONS["sensor-noise"], track, "nonlinear"), NonlinearPlant
    )


class _Recorder(torch.nn.Module):
    """Steers straight and records what it sees."""

    def __init__(self):
        super().__init__()
        self.seen = []

    def reset(self):
        self.seen = []

    def forward(self, x):
        self.seen.append(x.clone())
        return torch.zeros(x.shape[0], 1, dtype=x.dtype)


def test_sensor_noise_is_on_what_the_policy_sees_only(track):
    cond = C.CONDITIONS["sensor-noise"]
    plant = NonlinearPlant(VehicleParams(), track)
    x0 = _start(track, 50)
    rec = _Recorder()
    clean, _ = closed_loop_eval(rec, plant, x0, 5, 4.5)
    seen_clean = torch.stack(rec.seen, 1)
    noisy, _ = closed_loop_eval(rec, plant, x0, 5, 4.5, observation_noise=cond.noise)
    seen = torch.stack(rec.seen, 1)
    assert torch.equal(clean, noisy)  # the car drives the same (zero input either way)
    np.testing.assert_allclose(seen_clean, clean[:, :5])
    err = (seen - noisy[:, :5]).numpy()
    assert err[..., D].std() == pytest.approx(0.1, rel=0.15)
    assert err[..., TH].std() == pytest.approx(math.radians(1.0), rel=0.15)
    others = [i for i in range(6) if i not in (D, TH)]
    assert np.all(err[..., others] == 0.0)
    again, _ = closed_loop_eval(rec, plant, x0, 5, 4.5, observation_noise=cond.noise)
    assert torch.equal(torch.stack(rec.seen, 1), seen)  # seeded


@pytest.mark.parametrize(
    "name, road", [("unseen-lap", "tight-lap"), ("unseen-road", "hairpin-road")]
)
def test_unseen_roads_are_other_roads_with_their_own_demonstrations(track, d1, name, road):
    cond = C.CONDITIONS[name]
    road_track, data = C.condition_data(cond, "D1", track, d1)
    assert road_track.name == road and data.lane_width == 4.5
    assert abs(road_track.length - track.length) > 100
    assert road_track.kappa_max > 1.2 * track.kappa_max  # tighter than the training lap
    check_dataset_track(data, road_track)
    _, d2 = C.condition_data(cond, "D2", track, d1)
    assert d2.lane_width == 8.0
    # the human drove it inside D1's lane
    assert max(np.abs(lap.d).max() for lap in data.laps) < 2.25
    assert (C.ROADS / f"{road}.json").is_file()


def test_window_features_and_bad_input():
    rng = np.random.default_rng(0)
    sig = [rng.normal(size=(3, 101)) for _ in range(3)] + [rng.normal(size=(3, 100))]
    f = window_features(*sig)
    assert f.shape == (3, 16)
    np.testing.assert_allclose(f[:, 1], sig[0].std(axis=1))
    with pytest.raises(InvalidInputError, match="same k"):
        discriminator_accuracy(np.zeros((10, 3)), np.zeros((10, 4)))
    with pytest.raises(InvalidInputError, match="as many"):
        discriminator_accuracy(np.zeros((10, 3)), np.zeros((9, 3)))
    with pytest.raises(InvalidInputError, match="finite"):
        discriminator_accuracy(np.full((10, 3), np.nan), np.zeros((10, 3)))


def test_discriminator_cannot_tell_the_human_from_himself(track, d1):
    res = human_vs_human(d1, track, [3, 5, 7, 9], [4, 6, 8, 10])
    assert res["windows"] >= 60
    assert abs(res["accuracy"] - 0.5) < 0.15
    with pytest.raises(InvalidInputError, match="disjoint"):
        human_vs_human(d1, track, [3, 4], [4, 5])


class _Weaver(torch.nn.Module):
    """A deliberately wrong policy: lane keeping with a 0.3 Hz weave on the steering rate."""

    def __init__(self):
        super().__init__()
        self.k = 0

    def reset(self):
        self.k = 0

    def forward(self, x):
        self.k += 1
        weave = 0.12 * math.sin(2 * math.pi * 0.3 * 0.1 * self.k)
        u = -0.3 * x[:, D] - 1.5 * x[:, TH] - 2.0 * x[:, 5] + weave
        return u.unsqueeze(-1)


def test_discriminator_tells_a_wrong_policy_apart(track, d1):
    res = human_likeness(_Weaver(), "weaver", d1, track, [3, 4, 5, 6], plant="nonlinear")
    assert res["accuracy"] > 0.9
    x0, feats = human_windows(d1.laps[2:6], track)
    assert x0.shape[0] == feats.shape[0] == res["windows"] // 2
