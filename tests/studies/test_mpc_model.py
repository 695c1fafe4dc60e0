"""The MPC's model for the car (issue 34, point 4): ``resolve_mpc_model`` names the parameters
of the MPC's model (the paper's car, the known car of the data, a car file, an object), a
dataset that names no known car is refused with what to pass, ``train_experiment`` builds and
records it, ``lmpcil train --mpc-model`` writes it into the run, and ``load_run`` builds the
policy back with it."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from lmpcil.cli import main
from lmpcil.errors import InvalidInputError
from lmpcil.human import SHIPPED_DEMOS, load_dataset
from lmpcil.road import paper_track
from lmpcil.studies.runs import load_run, run_model
from lmpcil.vehicle import (
    MPCModelNotNamedError,
    VehicleParams,
    car_of_commonroad,
    resolve_mpc_model,
)
from lmpcil.vehicle.carfile import Car, save_car


@pytest.fixture(scope="module")
def d2():
    return load_dataset(SHIPPED_DEMOS / "D2")


def test_paper_is_the_default_and_vehicle_params(d2):
    for spec in (None, "paper", VehicleParams()):
        params, rec = resolve_mpc_model(spec, meta=d2)
        assert params == VehicleParams()
        assert rec["name"] == "paper"
        assert rec["params"]["cf"] == 90_000.0


def test_auto_is_the_known_car_the_data_names(d2):
    params, rec = resolve_mpc_model("auto", meta=d2)
    assert params == car_of_commonroad(1).params
    assert params != VehicleParams()  # the multi-body car's small-slip stiffnesses
    assert rec["name"] == "known: CommonRoad vehicle 1 (Ford Escort)"
    assert rec["from"] == "dataset 'D2'"


def test_auto_of_another_vehicle_is_its_known_car():
    meta = {"dataset": "D2", "plant": {"name": "commonroad", "params_id": 3}}
    params, rec = resolve_mpc_model("auto", meta=meta)
    assert params == car_of_commonroad(3).params
    assert "VW Vanagon" in rec["name"]


@pytest.mark.parametrize(
    "meta, match",
    [
        ({"dataset": "MINE"}, "names no car.*--mpc-model car.json"),
        ({"dataset": "MINE", "plant": {"name": "my-own-car"}}, "car 'my-own-car'"),
        (
            {"dataset": "X", "plant": {"name": "commonroad", "overrides": {"m": 2000.0}}},
            "changed parameters",
        ),
        (None, "needs the dataset's meta.json"),
    ],
)
def test_auto_without_a_known_car_is_refused_with_what_to_pass(meta, match):
    with pytest.raises(MPCModelNotNamedError, match=match):
        resolve_mpc_model("auto", meta=meta)


@pytest.mark.parametrize(
    "plant, match",
    [
        ({"name": "commonroad", "params": [1]}, "'params' must be a dict"),
        ({"name": "commonroad", "speed_set_point_mps": "fast"}, "'speed_set_point_mps' must be"),
        ({"name": "commonroad", "speed_set_point_mps": -1.0}, "'speed_set_point_mps' must be"),
    ],
)
def test_auto_on_a_malformed_car_record_says_which_field(plant, match):
    with pytest.raises(InvalidInputError, match=match):
        resolve_mpc_model("auto", meta={"dataset": "D2", "plant": plant})


def test_a_car_file_and_a_car_give_their_parameters(tmp_path):
    car = Car("mine", "linear-bicycle", replace(VehicleParams(), cf=120_000.0, cr=95_000.0))
    path = save_car(car, tmp_path / "car.json")
    for spec in (car, path, str(path)):
        params, rec = resolve_mpc_model(spec)
        assert params.cf == 120_000.0 and params.cr == 95_000.0
        assert rec["name"] == "mine"


def test_an_unknown_model_is_refused():
    with pytest.raises(InvalidInputError, match="unknown MPC model 'knwon'.*paper, auto"):
        resolve_mpc_model("knwon")
    with pytest.raises(InvalidInputError, match="unknown MPC model 3"):
        resolve_mpc_model(3)


def test_a_run_config_model_is_checked():
    assert run_model({}, "run") == VehicleParams()  # a run of before 0.9
    params = run_model({"mpc_model": {"params": {"cf": 1.2e5}}}, "run")
    assert params.cf == 1.2e5 and params.cr == VehicleParams().cr
    with pytest.raises(InvalidInputError, match="'mpc_model' must be a dict with 'params'"):
        run_model({"mpc_model": [1]}, "run")
    with pytest.raises(InvalidInputError, match="unknown vehicle parameters wheels"):
        run_model({"mpc_model": {"params": {"wheels": 4}}}, "run")
    with pytest.raises(InvalidInputError, match="not valid"):
        run_model({"mpc_model": {"params": {"m": "heavy"}}}, "run")


def test_train_experiment_refuses_a_policy_of_another_model(d2):
    from lmpcil.studies.settings import ExperimentSettings
    from lmpcil.studies.training import make_policy, train_experiment

    track = paper_track()
    policy = make_policy("d2-indirect", track, d2.lane_width, VehicleParams())
    with pytest.raises(InvalidInputError, match="the policy's MPC model is not mpc_model"):
        train_experiment(
            "d2-indirect", d2, [1], [9], ExperimentSettings.quick(), track,
            policy=policy, mpc_model="auto", progress=False,
        )  # fmt: skip


def test_train_writes_the_model_and_load_run_builds_it(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(
        [
            "train", "--experiment", "d1-static", "--quick", "--epochs", "1", "--laps", "1",
            "--val-laps", "9", "--data", str(SHIPPED_DEMOS / "D1"), "--out", str(out),
            "--mpc-model", "auto", "--no-progress",
        ]
    )  # fmt: skip
    assert rc == 0
    err = capsys.readouterr().err
    assert "MPC model: known: CommonRoad vehicle 1 (Ford Escort) (cf 162.5" in err
    cfg = json.loads((out / "config.json").read_text())
    metrics = json.loads((out / "metrics.json").read_text())
    known = car_of_commonroad(1).params
    assert cfg["mpc_model"]["params"]["cf"] == known.cf
    assert metrics["mpc_model"] == cfg["mpc_model"]
    policy, _ = load_run(out, paper_track())
    assert policy.mpc.vehicle == known


def test_train_refuses_auto_on_data_that_names_no_car_before_training(tmp_path, capsys):
    import shutil

    data = tmp_path / "D1"
    shutil.copytree(SHIPPED_DEMOS / "D1", data)
    meta = json.loads((data / "meta.json").read_text())
    del meta["plant"]
    (data / "meta.json").write_text(json.dumps(meta))
    out = tmp_path / "run"
    rc = main(
        [
            "train", "--experiment", "d1-static", "--quick", "--laps", "1", "--val-laps", "9",
            "--data", str(data), "--out", str(out), "--plant", "nonlinear",
            "--mpc-model", "auto", "--no-progress",
        ]
    )  # fmt: skip
    assert rc != 0
    assert "names no car" in capsys.readouterr().err
    assert not out.exists()


def test_a_learned_stiffness_scale_is_the_models_term_with_its_gradient(d2):
    """The head's ``stiffness_scale = exp(z)`` reaches the MPC as its parameter: the policy's
    input and its gradient equal the layer's called with that scale (chain rule exp(z))."""
    import torch

    from lmpcil.studies.training import make_policy

    track = paper_track()
    d1 = load_dataset(SHIPPED_DEMOS / "D1")
    policy = make_policy("d1-static", track, d1.lane_width, VehicleParams(), 0, True)
    assert "stiffness_scale" in policy.mpc.parametrization.learnable
    with torch.no_grad():
        policy.head.z_scale.fill_(0.2)
    x0 = torch.as_tensor(d1.laps[0].states[40:43], dtype=torch.float64)
    policy.reset()
    u = policy(x0)
    (g,) = torch.autograd.grad(u.sum(), policy.head.z_scale)
    chi = track.lookahead(x0[:, 0])
    theta = {k: v.detach() for k, v in policy.head.inner(chi).items()}
    scale = torch.full((3,), float(torch.exp(torch.tensor(0.2))), dtype=torch.float64)
    scale.requires_grad_(True)
    policy.mpc.reset()
    res = policy.mpc(x0, {**theta, "stiffness_scale": scale})
    (g_scale,) = torch.autograd.grad(res.u0.sum(), scale)
    assert torch.allclose(u, res.u0, atol=1e-12)
    assert float(g.detach()) == pytest.approx(float((g_scale * scale).sum()), rel=1e-7)
    assert float(g) != 0.0
    assert policy.head.values()["stiffness_scale"] == pytest.approx(float(scale[0]))


def test_train_learns_the_stiffness_scale_and_load_run_rebuilds_it(tmp_path):
    out = tmp_path / "run"
    rc = main(
        [
            "train", "--experiment", "d1-static", "--quick", "--epochs", "1", "--laps", "1",
            "--val-laps", "9", "--data", str(SHIPPED_DEMOS / "D1"), "--out", str(out),
            "--learn-stiffness", "--no-progress",
        ]
    )  # fmt: skip
    assert rc == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["learn_stiffness"] is True
    policy, _ = load_run(out, paper_track())
    assert policy.head.scale() != 1.0  # one epoch moved it
    assert "stiffness_scale" in policy.mpc.parametrization.learnable


def test_a_network_has_no_stiffness_to_learn(tmp_path, capsys):
    rc = main(
        [
            "train", "--experiment", "bc", "--quick", "--laps", "1", "--val-laps", "9",
            "--data", str(SHIPPED_DEMOS / "D1"), "--out", str(tmp_path / "run"),
            "--learn-stiffness", "--no-progress",
        ]
    )  # fmt: skip
    assert rc != 0
    assert "no model term to learn" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_policy_on_another_road_keeps_its_model_and_its_learned_term():
    from lmpcil.studies.conditions import adapt_policy
    from lmpcil.studies.training import make_policy

    track = paper_track()
    known = car_of_commonroad(2).params
    policy = make_policy("d2-indirect", track, 8.0, known, 0, True)
    adapt_policy(policy, "d2-indirect", track, 6.0)
    assert policy.mpc.vehicle == known  # not VehicleParams()
    assert "stiffness_scale" in policy.mpc.parametrization.learnable
    adapt_policy(policy, "d2-indirect", track, 6.0, vehicle=VehicleParams())
    assert policy.mpc.vehicle == VehicleParams()


def test_a_given_policy_with_a_learned_scale_is_recorded_as_such(d2):
    from lmpcil.studies.settings import ExperimentSettings
    from lmpcil.studies.training import make_policy, train_experiment

    track = paper_track()
    d1 = load_dataset(SHIPPED_DEMOS / "D1")
    st = replace(ExperimentSettings.quick(), epochs=1, max_batches_per_epoch=1, val_windows=1)
    policy = make_policy("d1-static", track, d1.lane_width, VehicleParams(), 0, True)
    res = train_experiment("d1-static", d1, [1], [9], st, track, progress=False, policy=policy)
    assert res["learn_stiffness"] is True  # save_run records it, load_run rebuilds the head
    plain = make_policy("d1-static", track, d1.lane_width, VehicleParams())
    with pytest.raises(InvalidInputError, match="has no learned stiffness scale"):
        train_experiment(
            "d1-static", d1, [1], [9], st, track, progress=False, policy=plain,
            learn_stiffness=True,
        )  # fmt: skip
