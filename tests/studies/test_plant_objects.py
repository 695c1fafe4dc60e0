"""A plant object is taken wherever a plant's name is: training records the plant it ran on,
evaluation on an object equals evaluation by name, a condition that changes the car or the road
refuses a user's object, and "auto" is the car of the dataset's meta.json."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lmpcil.errors import InvalidInputError
from lmpcil.human import load_dataset
from lmpcil.human.demos import SHIPPED_DEMOS
from lmpcil.studies import conditions as C
from lmpcil.studies.evaluation import evaluate
from lmpcil.studies.settings import ExperimentSettings
from lmpcil.studies.training import make_policy, train_experiment
from lmpcil.vehicle import (
    MultiBodyBatch,
    NonlinearPlant,
    PlantNotNamedError,
    VehicleParams,
    make_plant,
)

TINY = ExperimentSettings(
    epochs=1, max_batches_per_epoch=1, stride_s=30.0, sl_epochs=5, val_windows=2, eval_laps=False
)


@pytest.fixture(scope="module")
def d1():
    return load_dataset(SHIPPED_DEMOS / "D1")


class Recorded(NonlinearPlant):
    """The Pacejka plant under a name of its own (a user's class)."""

    def describe(self):
        return {"name": "my-car", "model": "a user's class", "params": {"m": self.params.m}}


def test_training_on_a_plant_object_records_its_describe(track, d1):
    car = Recorded(VehicleParams(m=1300.0), track)
    res = train_experiment("d1-static", d1, [1], [9], TINY, track, progress=False, plant=car)
    assert res["train_plant"] == "my-car"
    assert res["train_plant_record"] == car.describe()
    assert len(res["history"].val_loss) == 2


def test_training_by_default_and_on_auto_records_the_multibody_car(track, d1):
    settings = ExperimentSettings(bc_epochs=2, val_windows=2, eval_laps=False, stride_s=30.0)
    plain = train_experiment("bc", d1, [1], [9], settings, track, progress=False)
    assert plain["train_plant"] == "commonroad"  # settings.train_plant, as before
    assert plain["train_plant_record"] == make_plant("commonroad", track).describe()
    auto = train_experiment("bc", d1, [1], [9], settings, track, progress=False, plant="auto")
    assert auto["train_plant_record"] == plain["train_plant_record"]
    assert auto["val_loss"] == plain["val_loss"]  # the same car, the same numbers


def test_a_non_differentiable_plant_object_needs_the_models_gradient(track, d1):
    settings = ExperimentSettings(gradient="plant", train_plant="nonlinear", val_windows=2)
    with pytest.raises(InvalidInputError, match=r"gradient='model'"):
        train_experiment("d1-static", d1, [1], [9], settings, track, plant=MultiBodyBatch(track))


def test_a_dataset_naming_no_car_is_refused_by_auto(track, d1):
    class NoCar:
        def __init__(self, data):
            self.__dict__.update(vars(data))
            self.meta = {k: v for k, v in data.meta.items() if k != "plant"}

    with pytest.raises(PlantNotNamedError, match=r"--plant car.json"):
        train_experiment("d1-static", NoCar(d1), [1], [9], TINY, track, plant="auto")


def test_evaluation_on_an_object_equals_evaluation_by_name(track, d1):
    policy = make_policy("d1-static", track, d1.lane_width, VehicleParams())
    by_name = evaluate(policy, d1, [10], TINY, track, plant="nonlinear")
    by_object = evaluate(
        policy, d1, [10], TINY, track, plant=NonlinearPlant(VehicleParams(), track)
    )
    assert by_name == by_object
    with pytest.raises(InvalidInputError, match=r"lacks dt, initial_state"):
        evaluate(policy, d1, [10], TINY, track, plant=object())


def test_conditions_take_objects_where_they_leave_the_car_and_the_road(track, d1):
    car = NonlinearPlant(VehicleParams(), track)
    assert C.condition_plant(C.get_condition("displaced"), track, car) is car
    for name, why in (("low-friction", "changes the car"), ("unseen-lap", "unseen road")):
        with pytest.raises(InvalidInputError, match=why):
            C.condition_plant(C.get_condition(name), track, car)
    with pytest.raises(InvalidInputError, match=r"changes the car"):
        C.check_condition(C.get_condition("heavy-load"), "car.json")
    # "auto" under a car condition: the dataset's multi-body car, changed as by name
    for name in ("low-friction", "heavy-load", "cross-slope"):
        cond = C.get_condition(name)
        auto = C.condition_plant(cond, track, "auto", d1.meta)
        today = C.condition_plant(cond, track, "commonroad")
        assert isinstance(auto, MultiBodyBatch) and auto.overrides == today.overrides
        np.testing.assert_array_equal(auto.q, today.q)
    pacejka = {**d1.meta, "plant": {"name": "nonlinear"}}
    with pytest.raises(InvalidInputError, match=r"not CommonRoad's multi-body car"):
        C.check_condition(C.get_condition("low-friction"), "auto", pacejka)
    assert isinstance(
        C.condition_plant(C.get_condition("nominal"), track, "auto", d1.meta), MultiBodyBatch
    )


def test_the_environment_drives_a_plant_object_as_it_drives_the_name(track):
    pytest.importorskip("gymnasium")
    from lmpcil.envs import LaneKeepingEnv

    a = LaneKeepingEnv(track, plant="nonlinear", laps=0.02)
    b = LaneKeepingEnv(track, plant=Recorded(VehicleParams(), track), laps=0.02)
    assert b.plant_name == "my-car"
    oa, _ = a.reset(seed=0)
    ob, _ = b.reset(seed=0)
    np.testing.assert_array_equal(oa, ob)
    for k in range(5):
        ra = a.step(np.array([0.02 * (-1) ** k]))
        rb = b.step(np.array([0.02 * (-1) ** k]))
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1] == rb[1]
    with pytest.raises(InvalidInputError, match=r"plant must be one of.*lacks dt"):
        LaneKeepingEnv(track, plant=torch.zeros(1))
