"""Stress ladders (``lmpcil.studies.ladders``), the conditions they add (a wind gust, another
speed, batches of starts and noise), the soft fallback's counts and the study's lane margin."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lmpcil import VehicleParams
from lmpcil.errors import InvalidInputError
from lmpcil.human import SHIPPED_DEMOS, load_dataset
from lmpcil.studies import conditions as C
from lmpcil.studies import ladders as L
from lmpcil.studies.experiments import D1_PARAMS, D2_PARAMS
from lmpcil.studies.margin import LANE_MARGIN, one_step_mismatch
from lmpcil.studies.settings import ExperimentSettings
from lmpcil.studies.training import make_policy


@pytest.fixture(scope="module")
def d1():
    return load_dataset(SHIPPED_DEMOS / "D1")


def test_every_ladder_has_four_sizes_and_the_generalization_sizes_are_its_own():
    assert list(L.LADDERS) == [
        "displaced",
        "narrow-lane",
        "low-friction",
        "cross-slope",
        "sensor-noise",
        "wind-gust",
        "speed",
    ]
    for lad in L.LADDERS.values():
        assert len(lad.sizes) >= 4 and lad.labels() == [f"{v:g}" for v in lad.sizes]
        assert lad.why and lad.unit
    # the generalization table's stressed conditions are ladder sizes, the same change
    for name, (stress, size) in L.GEN_FROM_LADDER.items():
        cond = C.CONDITIONS[name]
        rung = L.LADDERS[stress].conditions[L.LADDERS[stress].labels().index(size)]
        for field in ("start_offsets", "lane_narrowing", "friction_scale", "noise"):
            got, want = np.ravel(getattr(rung, field)), np.ravel(getattr(cond, field))
            assert got == pytest.approx(want), (name, field)
        assert rung.lateral_accel == pytest.approx(cond.lateral_accel)
    # sizes grow in severity along each ladder (speed: away from the data's 50 km/h upwards)
    fr = L.LADDERS["low-friction"].sizes
    assert list(fr) == sorted(fr, reverse=True) and min(fr) == 0.3
    assert max(L.LADDERS["cross-slope"].sizes) == 15.0
    assert L.LADDERS["sensor-noise"].conditions[-1].noise == pytest.approx((0.4, 4 * math.pi / 180))
    assert [c.speed_kmh for c in L.LADDERS["speed"].conditions] == [40.0, 60.0, 70.0, 80.0]
    with pytest.raises(InvalidInputError, match="unknown stress ladder 'icy'"):
        L.get_ladder("icy")


def test_starts_and_noise_run_as_one_batch_the_others_one_by_one():
    assert L.groups(L.LADDERS["displaced"]) == [[0, 1, 2, 3]]
    assert L.groups(L.LADDERS["sensor-noise"]) == [[0, 1, 2, 3]]
    for stress in ("narrow-lane", "low-friction", "cross-slope", "wind-gust", "speed"):
        assert L.groups(L.LADDERS[stress]) == [[0], [1], [2], [3]]


def _m(viol=0, inf=0, imit=1.0, fb=0):
    return {
        "safety_violations": viol,
        "infeasible": inf,
        "imitation_sq": imit,
        "fallback_steps": fb,
    }


def test_breaking_points_are_the_first_failing_size_or_holds():
    lad = {
        "x": {
            "1": {"human": _m(), "a": _m(), "b": _m(), "c": _m(inf=1)},
            "2": {"human": _m(), "a": _m(viol={"mean": 0.3, "sd": 0.5}), "b": _m(), "c": _m()},
            "3": {"human": _m(), "a": _m(viol=4), "b": _m(viol=2), "c": _m()},
        }
    }
    assert L.breaking_points(lad) == {"x": {"a": "2", "b": "3", "c": "1"}}
    # the claim "the MPC policy holds wherever BC holds", checked case by case
    assert L.mpc_fails_where_bc_holds(lad, ("b",), ("a",)) == []
    assert L.mpc_fails_where_bc_holds(lad, ("c",), ("b",)) == [
        {"stress": "x", "size": "1", "policy": "c", "bc": "b"}
    ]
    assert L.fails({"safety_violations": 0, "infeasible": 0}) is False
    # the report names the breaking points, the fallback steps and the figure
    res = {
        "ladders": {"x": {"1": {"mpc_bco": _m(fb=3), "bc": _m(viol=2)}}},
        "breaking_points": {"x": {"mpc_bco": "holds", "bc": "1"}},
        "ladder_sizes": {"x": {"unit": "m", "sizes": ["1"], "why": "because"}},
        "ladder_mpc_fails_where_bc_holds": [],
    }
    from lmpcil.studies.report import _GEN_NAMES

    text = "\n".join(L.ladder_lines(res, _GEN_NAMES))
    assert "### Breaking points" in text and "| MPC-BCO | holds |" in text
    assert "3 fb" in text and "ladder_x.png" in text
    assert "BC breaks before MPC-BCO" in text and "x (BC at 1, MPC-BCO holds)" in text
    assert L.ladder_lines({"ladders_skipped": "quick"}) == ["", "Stress ladders: not run (quick)."]


def test_a_wind_gust_pushes_only_in_its_second(track):
    from lmpcil.vehicle import MultiBodyBatch
    from lmpcil.vehicle.multibody import _IDX

    car = MultiBodyBatch(track, overrides={"a_y_ext": -0.5})  # a slope under the gust
    gust = C.WindGust(-2.0, start_s=0.2, duration_s=0.2)
    seen = []
    for step in range(6):
        gust(car, step)
        seen.append(float(car.q[_IDX["a_y_ext"]]))
    assert seen == pytest.approx([-0.5, -0.5, -2.5, -2.5, -0.5, -0.5])
    with pytest.raises(InvalidInputError, match="multi-body car"):
        C.WindGust(1.0)(object(), 0)
    assert C.Condition("g", "", "", gust_accel=1.0).changes_car


def test_a_batch_of_starts_equals_each_start_alone(track, d1):
    """The displaced ladder as one batch gives each size's metrics as if it ran alone (a
    network policy: no QP shares the batch)."""
    policy = make_policy("bc", track, d1.lane_width, VehicleParams(), seed=1)
    settings = ExperimentSettings.quick()
    rungs = L.LADDERS["displaced"].conditions[:2]
    both = C.evaluate_conditions(policy, "bc", rungs, d1, track, settings, windows=2)
    for rung, (got, human) in zip(rungs, both, strict=True):
        alone, human_alone = C.evaluate_condition(
            policy, "bc", rung, d1, track, settings, windows=2
        )
        for k in ("imitation_sq", "safety_violations", "comfort", "max_deviation_m"):
            assert got[k] == pytest.approx(alone[k], rel=1e-9, abs=1e-12), k
        assert human == human_alone
    assert both[0][0]["max_deviation_m"] < both[1][0]["max_deviation_m"]  # 0.5 m < 1 m
    with pytest.raises(InvalidInputError, match="differ only in their starts"):
        C.evaluate_conditions(
            policy, "bc", [rungs[0], L.LADDERS["speed"].conditions[0]], d1, track, settings
        )


def test_another_speed_drives_the_car_and_the_model_at_it(track, d1):
    policy = make_policy("d1-static", track, d1.lane_width, VehicleParams())
    mpc = policy.mpc
    settings = ExperimentSettings.quick()
    fast = L.LADDERS["speed"].conditions[-1]  # 80 km/h
    seen = {}
    real = C.adapt_policy

    def spy(p, kind, road, width, soft=False, vehicle=None, margin_scale=1.0):
        seen["vx"], seen["scale"] = vehicle.vx, margin_scale
        out = real(p, kind, road, width, soft=soft, vehicle=vehicle, margin_scale=margin_scale)
        seen["margin"] = float(p.mpc.parametrization.fixed["lane_margin"])
        return out

    import lmpcil.studies.conditions as mod

    mod.adapt_policy = spy
    try:
        res, _ = C.evaluate_condition(policy, "d1-static", fast, d1, track, settings, windows=2)
    finally:
        mod.adapt_policy = real
    assert seen["vx"] == pytest.approx(80 / 3.6)
    # the lane margin scaled by the speed ratio squared: (80 / 50)^2 = 2.56
    assert seen["scale"] == pytest.approx((80 / 50) ** 2)
    assert seen["margin"] == pytest.approx(LANE_MARGIN * (80 / 50) ** 2)
    assert policy.mpc is mpc and mpc.vehicle.vx == pytest.approx(VehicleParams().vx)  # restored
    car = C.condition_plant(fast, track)
    assert car.vx == pytest.approx(80 / 3.6)
    assert res["infeasible"] == 0 and np.isfinite(res["imitation_sq"])


def test_the_lane_margin_is_the_models_measured_one_step_mismatch(track):
    """LANE_MARGIN is the largest one-step error of the MPC's model on the demonstrator's car
    over training laps 1-2 of D1 and D2, rounded up to the millimetre (not tuned)."""
    laps = [lap for n in ("D1", "D2") for lap in load_dataset(SHIPPED_DEMOS / n).laps[:2]]
    got = one_step_mismatch(laps, track)
    assert got["margin_m"] == LANE_MARGIN
    assert got["p99_m"] <= got["max_m"] <= LANE_MARGIN and got["samples"] > 3000
    assert D1_PARAMS.fixed["lane_margin"] == D2_PARAMS.fixed["lane_margin"] == LANE_MARGIN


def test_path_features_leave_the_steering_rate_out():
    from lmpcil.studies.likeness import PATH_SIGNALS, _with_signals

    rng = np.random.default_rng(0)
    human = rng.normal(size=(20, 16))
    other = human + rng.normal(size=(20, 16)) * 0.01
    other[:, 12:] += 5.0  # only the steering rate differs
    res = _with_signals(human, other, seed=0)
    assert PATH_SIGNALS == ("d", "heading_error", "a_y")
    assert res["accuracy"] > 0.9 and res["by_signal"]["steering_rate"] > 0.9
    assert res["path"] < 0.75 and res["path_sd"] >= 0.0


def test_the_fallback_counts_reach_the_conditions_metrics(track, d1):
    """A start outside the lane: the hard QP is infeasible, the soft rows drive that step, the
    window is not frozen; the counts are in the metrics."""
    policy = make_policy("d1-static", track, d1.lane_width, VehicleParams())
    far = L.LADDERS["displaced"].conditions[-1]  # 3 m: outside D1's 2.25 m half-width
    res, _ = C.evaluate_condition(
        policy, "d1-static", far, d1, track, ExperimentSettings.quick(), windows=2
    )
    assert res["start_outside_lane"] >= 1 and res["infeasible"] == 0
    assert res["fallback_steps"] >= 2 and res["fallback_windows"] == 2
