"""The fair comparison: BC, BC + BCO, the demonstrator's car, seeds, the reproduction's tables.

* BC fits the demonstrated steering rates: on the held-out lap 9 its MSE is below 0.6 of the
  rates' variance (measured: 3.8e-5 against a variance of 7.6e-5 (rad/s)^2; the rest is the
  driver model's steering noise) and far below always answering zero.
* The CommonRoad evaluation plant gives the human's trajectory back when the demonstrated inputs
  are replayed open loop: exactly (1e-8 m over 3 s, measured) from the start of lap 1, where the
  demonstration itself started, and within 5 cm over 2 s (measured 1.8 cm) from a state in the
  middle of a later lap (the multi-body car's suspension and wheel states are not in the MPC
  state and restart at rest).
* Seeds: the same seed repeats a training run bit for bit; another seed changes it.
* The reproduction (tiny sizes, 2 seeds, the shipped laps cut to their first 30 s, 20 s for the
  comparison of executors: ``tests/_short_demos.py``): ``table2`` and ``d2`` are ``{plant:
  {policy: metrics}}`` with every policy, metrics ``{"mean", "sd"}``; the REPORT names the
  training plant, each plant's car and the significance rule.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from _short_demos import short_demos
from conftest import F64

from lmpcil._io import load_torch
from lmpcil.errors import InvalidInputError
from lmpcil.human import SHIPPED_DEMOS, load_dataset
from lmpcil.learning import MLPPolicy, fit_bc
from lmpcil.mpc import WarmStart
from lmpcil.studies.reproduction import _aggregate, significant_differences, verdicts
from lmpcil.studies.settings import (
    D1_POLICIES,
    D2_POLICIES,
    METRIC_KEYS,
    ExperimentSettings,
    select_laps,
)
from lmpcil.studies.training import _samples, make_policy, train_experiment
from lmpcil.vehicle import CommonRoadBatch, make_plant


@pytest.fixture(scope="module")
def d1():
    return load_dataset(SHIPPED_DEMOS / "D1")


def test_bc_fits_the_demonstrations(track, d1):
    policy = MLPPolicy(track, seed=0)
    x, u = _samples(select_laps(d1, [1, 2]))
    xh, uh = _samples(select_laps(d1, [9]))
    res = fit_bc(policy, x, u, xh, uh, epochs=1500, lr=3e-3)
    assert res.best_held_out < 0.6 * float(uh.var())
    assert res.best_held_out < 0.6 * float(uh.pow(2).mean())
    with torch.no_grad():  # the kept parameters are the ones reported
        mse = float((policy(xh).squeeze(-1) - uh).pow(2).mean())
    assert abs(mse - res.best_held_out) < 1e-12
    with pytest.raises(InvalidInputError, match="epochs"):
        fit_bc(policy, x, u, xh, uh, epochs=0)


def _replay(track, lap, start, steps):
    plant = CommonRoadBatch(track)
    xs = [plant.initial_state(torch.as_tensor(lap.states[start : start + 1]))]
    for k in range(steps):
        xs.append(plant.step(xs[-1], torch.tensor([[lap["steering_rate"][start + k]]])))
    return torch.cat(xs).numpy()


def test_commonroad_replay_gives_the_human_back(track, d1):
    lap1 = select_laps(d1, [1])[0]
    x = _replay(track, lap1, 0, 30)
    assert np.abs(x[:, 3] - lap1.states[:31, 3]).max() < 1e-6
    assert np.abs(x[:, 2] - lap1.states[:31, 2]).max() < 1e-6
    lap9 = select_laps(d1, [9])[0]
    x = _replay(track, lap9, 200, 20)
    assert np.abs(x[:, 3] - lap9.states[200:221, 3]).max() < 0.05


def test_commonroad_batch_interface(track):
    plant = make_plant("commonroad", track)
    x0 = torch.zeros(2, 6, dtype=F64)
    x0[:, 2] = torch.tensor([10.0, track.length - 1.0])  # the second car crosses the line
    xp = plant.initial_state(x0)
    for _ in range(3):
        xp = plant.step(xp, torch.zeros(2, 1, dtype=F64))
    assert xp.shape == (2, 6) and plant.failed == []
    assert float(xp[1, 2]) > track.length  # s unwrapped, as on the Pacejka plant
    assert plant.lateral_acceleration(xp).shape == (2,)
    with pytest.raises(InvalidInputError, match="one value per car"):
        plant.step(xp, torch.zeros(3, 1, dtype=F64))
    with pytest.raises(InvalidInputError, match="unknown plant"):
        make_plant("carla", track)
    with pytest.raises(InvalidInputError, match="gradient='model'"):
        ExperimentSettings(train_plant="commonroad", gradient="plant")


def _tiny():
    return replace(
        ExperimentSettings.quick(),
        epochs=1,
        max_batches_per_epoch=1,
        bc_epochs=20,
        sl_epochs=5,
        val_windows=2,
    )


def test_seeds_repeat_bit_for_bit_and_differ(track, d1):
    runs = [
        train_experiment("bc-bco", d1, [1, 2], [9], replace(_tiny(), seed=s), track, progress=False)
        for s in (0, 0, 1)
    ]
    a, b, c = (r["history"].val_loss + [r["bc"]["held_out_loss"]] for r in runs)
    assert a == b
    assert a != c
    sa = runs[0]["policy"].state_dict()
    sb = runs[1]["policy"].state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_aggregate_and_significance():
    agg = _aggregate([{"x": 1.0, "n": 2, "s": "a"}, {"x": 3.0, "n": 4, "s": "a"}])
    assert agg == {
        "x": {"mean": 2.0, "sd": pytest.approx(2**0.5)},
        "n": {"mean": 3.0, "sd": pytest.approx(2**0.5)},
        "s": "a",
    }
    assert _aggregate([{"x": 1.5}]) == {"x": 1.5}
    row = {k: {"mean": 1.0, "sd": 0.1} for k in METRIC_KEYS}
    far = {k: {"mean": 2.0, "sd": 0.1} for k in METRIC_KEYS}
    near = {k: {"mean": 1.2, "sd": 0.1} for k in METRIC_KEYS}
    res = {
        "table2": {
            "nonlinear": {"mpc_bco": row, "bc": far, "bc_bco": near, "bco": near, "human": near}
        },
        "d2": {"nonlinear": {"mpc_bco": row, "sl": near, "human": near}},
    }
    sig = significant_differences(res)
    assert {r["other"] for r in sig} == {"bc"} and len(sig) == len(METRIC_KEYS)
    assert {r["policy"] for r in sig} == {"mpc_bco"}


def test_verdicts_by_the_two_sd_rule():
    """Win where lower beyond 2 sd of the difference, lose where higher, tie within; '-' with
    one seed (no spread)."""
    one = {k: {"mean": 1.0, "sd": 0.1} for k in METRIC_KEYS}
    worse = {k: {"mean": 2.0, "sd": 0.1} for k in METRIC_KEYS}
    near = {k: {"mean": 1.1, "sd": 0.1} for k in METRIC_KEYS}
    res = {
        "table2": {
            "commonroad": {"mpc_bco": worse, "mpc_bco_context": one, "bc": near, "bc_bco": worse}
        }
    }
    got = {(v["policy"], v["other"], v["metric"]): v["verdict"] for v in verdicts(res)}
    assert got[("mpc_bco", "bc", "imitation_sq")] == "lose"
    assert got[("mpc_bco_context", "bc", "imitation_sq")] == "tie"
    assert got[("mpc_bco_context", "bc_bco", "comfort")] == "win"
    assert got[("mpc_bco", "bc_bco", "safety_violations")] == "tie"
    assert len(got) == 2 * 2 * 3
    single = {
        "table2": {
            "nonlinear": {
                "mpc_bco": {k: 1.0 for k in METRIC_KEYS},
                "bc": {k: 2.0 for k in METRIC_KEYS},
            }
        }
    }
    assert {v["verdict"] for v in verdicts(single)} == {"-"}
    exact = {k: {"mean": 0.0, "sd": 0.0} for k in METRIC_KEYS}  # several seeds, no spread
    off = {k: {"mean": 3.0, "sd": 0.0} for k in METRIC_KEYS}
    sure = verdicts({"table2": {"commonroad": {"mpc_bco": exact, "bc": off, "bc_bco": exact}}})
    assert {(v["other"], v["verdict"]) for v in sure} == {("bc", "win"), ("bc_bco", "tie")}


@pytest.mark.integration
def test_reproduce_tables_on_both_plants_over_seeds(tmp_path, monkeypatch):
    import lmpcil.studies.reproduction as ex

    tiny = _tiny()
    monkeypatch.setattr(ex.ExperimentSettings, "quick", classmethod(lambda cls: tiny))
    # 2 windows per condition and ladder size (8 in the reproduction): the plumbing is under
    # test here, the conditions' own tests drive the windows
    monkeypatch.setattr(ex, "GEN_WINDOWS", 2)
    demos = short_demos(tmp_path / "demos", 30.0)  # the shipped laps' first 30 s
    tmp_path = tmp_path / "reproduce"  # a new directory: an existing --out is refused
    res = ex.reproduce(
        tmp_path,
        demos,
        quick=True,
        progress=False,
        seeds=2,
        lr_factors=(1.0,),
        conditions=("displaced", "unseen-road"),
        ladders=("displaced",),
        offline=False,  # the d3rlpy rows: tests/learning/test_offline.py
    )
    saved = json.loads((tmp_path / "results.json").read_text())
    assert "not asked for" in saved["offline"]["note"]
    for r in (res, saved):
        assert set(r["table2"]) == {"commonroad", "nonlinear"} == set(r["d2"])
        for plant in ("commonroad", "nonlinear"):
            assert set(r["table2"][plant]) == set(D1_POLICIES)
            assert set(r["d2"][plant]) == set(D2_POLICIES)
            for pol in D1_POLICIES:
                for k in METRIC_KEYS:
                    v = r["table2"][plant][pol][k]
                    assert set(v) == {"mean", "sd"} and np.isfinite(v["sd"])
        assert r["seeds"] == [0, 1] and r["train_plant"] == "commonroad"
        # which car each table's plant is: its describe(), name and parameters
        assert r["plants"]["commonroad"]["params"]["params_id"] == 1
        assert r["plants"]["nonlinear"]["params"]["cf"] == 90_000.0
        assert r["train_plant_record"] == r["plants"]["commonroad"]
    report = (tmp_path / "REPORT.md").read_text()
    assert "Pacejka plant" in report and "two standard deviations" in report
    assert "CommonRoad vehicle 1 (Ford Escort)" in report  # the plants' list
    assert "CommonRoad multi-body car" in report and "BC + BCO" in report
    assert "context MPC-BCO" in report and "Win, tie or lose" in report
    assert {v["verdict"] for v in saved["verdicts"]} <= {"win", "tie", "lose"}
    # plants x (D1's two MPC-BCO + D2's) x baselines x metrics
    assert len(saved["verdicts"]) == 2 * 3 * 2 * 3
    assert {v["table"] for v in saved["verdicts"]} == {"table2", "d2"}
    # the stress ladder: every size x policy, its breaking points; the generalization row of
    # "displaced" is the ladder's 1 m size (one run)
    lad = saved["ladders"]["displaced"]
    assert list(lad) == ["0.5", "1", "2", "3"]
    for rows in lad.values():
        assert set(rows) == {"human", "d2_human", *ex.GEN_POLICIES, *ex.GEN_SOFT}
        assert all(rows[k]["infeasible"]["mean"] == 0 for k in ex.GEN_POLICIES)  # no freeze
    assert set(saved["breaking_points"]["displaced"]) == {*ex.GEN_POLICIES, *ex.GEN_SOFT}
    assert saved["ladder_figures"] == ["ladder_displaced.png"]
    assert (tmp_path / "ladder_displaced.png").is_file() and "### Breaking points" in report
    for plant in ("commonroad", "nonlinear"):  # D2's networks in the D2 tables
        assert {"bc", "bc_bco"} <= set(saved["d2"][plant])
    for name in ("loss.png", "d1_lap.png", "d2_lap.png"):
        assert (tmp_path / name).is_file()
    # the generalization table: every condition x policy, mean and sd over the seeds
    gen = saved["generalization"]
    assert list(gen) == ["displaced", "unseen-road"]
    for rows in gen.values():
        assert set(rows) == {"human", "d2_human", *ex.GEN_POLICIES, *ex.GEN_SOFT}
        assert all(rows[k]["infeasible"]["mean"] == 0 for k in ex.GEN_SOFT)  # soft: feasible
        for k in ("safety_violations", "max_excursion_m", "imitation_sq", "comfort"):
            assert set(rows["mpc_bco"][k]) == {"mean", "sd"}
    assert gen["displaced"]["bc"] == saved["ladders"]["displaced"]["1"]["bc"]  # one run
    # the unseen road's human is another drive than the training lap's
    assert gen["unseen-road"]["human"]["comfort"] != gen["displaced"]["human"]["comfort"]
    like = saved["human_likeness"]
    assert set(like) == {"human", "d2_human", *ex.GEN_POLICIES}
    for v in like.values():
        assert 0.0 <= v["accuracy"]["mean"] <= 1.0
    assert saved["road_figures"] == ["road_hairpin-road_D1.png", "road_hairpin-road_D2.png"]
    for name in saved["road_figures"]:
        assert (tmp_path / name).is_file()
    assert "## Generalization" in report and "## Human-likeness" in report
    assert "road_hairpin-road_D1.png" in report and "soft lane rows" in report
    saved_policies = load_torch(tmp_path / "policies.pt", "policies")  # weights_only=True
    assert saved_policies["kinds"]["d2_mpc_bco"] == "d2-indirect"
    assert set(saved_policies["states"]) >= set(ex.REPRO_RUNS)
    with pytest.raises(InvalidInputError, match="seeds"):
        ex.reproduce(tmp_path / "x", quick=True, seeds=0)
    with pytest.raises(InvalidInputError, match="unknown condition 'icy'"):
        ex.reproduce(tmp_path / "y", quick=True, conditions=("icy",))
    assert not (tmp_path / "y").exists()  # nothing written


def test_policy_kinds(track):
    for kind in ("bc", "bc-bco", "bco"):
        assert isinstance(make_policy(kind, track, 4.5, None), MLPPolicy)


@pytest.mark.integration
@pytest.mark.ray
def test_reproduce_on_ray_equals_in_process(tmp_path, monkeypatch):
    """The same tasks on a local Ray instance (2 workers) give the same tables."""
    pytest.importorskip("ray")
    import lmpcil.studies.reproduction as ex

    tiny = _tiny()
    monkeypatch.setattr(ex.ExperimentSettings, "quick", classmethod(lambda cls: tiny))
    # the executor is under test, not the plant: the Pacejka plant keeps this test short (the
    # tables test runs the default, the demonstrator's car)
    kw = {
        "quick": True,
        "progress": False,
        "lr_factors": (1.0, 2.0),
        "train_plant": "nonlinear",
        "conditions": ("sensor-noise",),  # seeded noise: the same on every executor
        "likeness": False,
        "offline": False,  # the d3rlpy rows, where installed: tests/learning/test_offline.py
    }
    demos = short_demos(tmp_path / "demos", 20.0)  # the shipped laps' first 20 s
    here = ex.reproduce(tmp_path / "a", demos, **kw)
    ray = ex.reproduce(tmp_path / "b", demos, workers=2, **kw)
    assert here["backend"] == "in-process" and ray["backend"].startswith("ray")
    for key in ("table1", "table2", "d2", "lr", "transient", "generalization"):
        if key == "table1":
            strip = [{k: v for k, v in r.items() if k != "seconds_per_step"} for r in here[key]]
            assert strip == [
                {k: v for k, v in r.items() if k != "seconds_per_step"} for r in ray[key]
            ]
        else:
            assert here[key] == ray[key], key


def test_initial_guess_moves_the_first_linearization_once(track):
    """A warm start from inputs (``WarmStart.from_inputs``, given to the policy's ``reset``)
    changes the first call's linearization point only, and is checked."""
    policy = make_policy("d1-static", track, 4.5, None)
    x = torch.zeros(2, 6, dtype=F64)
    x[:, 2] = 100.0
    x[:, 3] = 0.5
    guess = torch.full((2, 20, 1), 0.02, dtype=F64)
    with torch.no_grad():
        policy.reset()
        policy(x)
        cold = policy.last_info.linearization[1].clone()
        policy.reset(WarmStart.from_inputs(guess))
        policy(x)
        assert torch.equal(policy.last_info.linearization[1], guess)
        assert not torch.equal(cold, policy.last_info.linearization[1])
        policy(x)  # the next call warm-starts from its own solution, not from the guess
        assert not torch.equal(policy.last_info.linearization[1], guess)
    with pytest.raises(InvalidInputError, match="warm-start inputs"):
        WarmStart.from_inputs(torch.zeros(2, 19))
    policy.reset(WarmStart.from_inputs(torch.zeros(3, 20, 1, dtype=F64)))
    with pytest.raises(InvalidInputError, match=r"\(2, 20, 1\)"):
        policy(x)
    with torch.no_grad():
        policy(x)  # the refused start is not kept


def test_a_bare_call_depends_on_its_arguments_only(track):
    """The same (x0, theta) twice gives the same answer (the layer keeps no warm start); a
    warm start is an explicit argument and changes only the linearization point."""
    mpc = make_policy("d1-static", track, 4.5, None).mpc
    x = torch.zeros(3, 6, dtype=F64)
    x[:, 2] = torch.tensor([100.0, 400.0, 700.0], dtype=F64)
    x[:, 3] = torch.tensor([0.5, -1.9, 1.5], dtype=F64)
    theta = torch.tensor([[1.0, 1.0, 1.0, -2.0]] * 3, dtype=F64)
    first, second = mpc(x, theta), mpc(x, theta)
    assert torch.equal(first.u, second.u) and torch.equal(first.x, second.x)
    assert first.info.status == second.info.status
    with torch.no_grad():
        warm = mpc(first.x[:, 1].detach(), theta, warm=first)
        cold = mpc(first.x[:, 1].detach(), theta)
    assert not torch.equal(warm.info.linearization[1], cold.info.linearization[1])
    with pytest.raises(InvalidInputError, match="warm must be"):
        mpc(x, theta, warm="previous")
