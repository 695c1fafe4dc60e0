"""Tests of lmpcil.metrics on small cases worked by hand."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from lmpcil.errors import InvalidInputError
from lmpcil.metrics import (
    DEFAULT_VX,
    comfort,
    imitation_error,
    lateral_acceleration_frenet,
    lateral_jerk,
    min_time_to_lane_crossing,
    rms_steering_rate,
    safety,
    time_to_lane_crossing,
    trajectory_metrics,
)

# --------------------------------------------------------------------------------------------
# imitation error
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("d", "d_ref", "sq", "rms", "total", "mean"),
    [
        # e = d - d* = [0, 1, 1] -> sq = 0+1+1 = 2, rms = sqrt(2/3), sum = 2, mean = 2/3
        ([0.0, 1.0, 2.0], [0.0, 0.0, 1.0], 2.0, math.sqrt(2.0 / 3.0), 2.0, 2.0 / 3.0),
        # e = [1, -1] -> sq = 1+1 = 2, rms = sqrt(2/2) = 1, sum = 0 (bias cancels), mean = 0
        ([1.0, -1.0], [0.0, 0.0], 2.0, 1.0, 0.0, 0.0),
        # e = [-0.5, -0.5, -0.5, -0.5] -> sq = 4*0.25 = 1, rms = 0.5, sum = -2, mean = -0.5
        ([0.0] * 4, [0.5] * 4, 1.0, 0.5, -2.0, -0.5),
    ],
)
def test_imitation_error_hand(d, d_ref, sq, rms, total, mean):
    res = imitation_error(d, d_ref)
    assert res.sq == pytest.approx(sq)
    assert res.rms_m == pytest.approx(rms)
    assert res.sum_m == pytest.approx(total, abs=1e-15)
    assert res.mean_m == pytest.approx(mean, abs=1e-15)
    assert isinstance(res.sq, float)
    assert set(res.to_dict()) == {"sum_m", "rms_m", "sq", "mean_m"}


def test_imitation_error_torch_input_with_grad():
    d = torch.tensor([0.0, 1.0, 2.0], dtype=torch.float32, requires_grad=True)
    res = imitation_error(d, torch.tensor([0.0, 0.0, 1.0]))
    assert res.sq == pytest.approx(2.0)


def test_imitation_error_batch_per_row():
    # row 0 is the first hand case (sq 2), row 1: e = [1, 1, 1] -> sq 3, rms 1, sum 3, mean 1
    d = np.array([[0.0, 1.0, 2.0], [1.0, 1.0, 1.0]])
    ref = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    res = imitation_error(d, ref)
    assert res.sq.shape == (2,)
    np.testing.assert_allclose(res.sq, [2.0, 3.0])
    np.testing.assert_allclose(res.rms_m, [math.sqrt(2.0 / 3.0), 1.0])
    np.testing.assert_allclose(res.sum_m, [2.0, 3.0])
    np.testing.assert_allclose(res.mean_m, [2.0 / 3.0, 1.0])


# --------------------------------------------------------------------------------------------
# safety
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("d", "w", "tol", "violations", "excursion"),
    [
        # w = 4 -> edge at |d| = 2; 2.0 is exactly on the edge (inside), 2.5 is over by 0.5
        ([0.0, 2.0, 2.5], 4.0, 0.0, 1, 0.5),
        # right side: -2.0 on the edge, -3.0 over by 1.0, 2.25 over by 0.25 -> 2 violations
        ([-2.0, -3.0, 2.25], 4.0, 0.0, 2, 1.0),
        # tol = 0.3 -> only |d| > 2.3 counts: 2.25 no, -3.0 yes; excursion ignores tol
        ([-2.0, -3.0, 2.25], 4.0, 0.3, 1, 1.0),
        # all inside -> no violations, no excursion
        ([0.5, -1.0, 1.9], 4.0, 0.0, 0, 0.0),
    ],
)
def test_safety_hand(d, w, tol, violations, excursion):
    res = safety(d, w, tol=tol)
    assert res.violations == violations
    assert isinstance(res.violations, int)
    assert res.max_excursion_m == pytest.approx(excursion)


def test_safety_batch_per_row():
    d = np.array([[0.0, 2.0, 2.5], [0.5, -1.0, 1.9]])
    res = safety(d, 4.0)
    np.testing.assert_array_equal(res.violations, [1, 0])
    np.testing.assert_allclose(res.max_excursion_m, [0.5, 0.0])


# --------------------------------------------------------------------------------------------
# comfort
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("a_y", "dt", "integral", "max_abs"),
    [
        # constant a_y = 2 over 4 samples (3 intervals of 0.1 s): a^2 = 4 -> 4 * 0.3 = 1.2
        ([2.0, 2.0, 2.0, 2.0], 0.1, 1.2, 2.0),
        # linear a_y = [0, 1, 2], dt = 1: a^2 = [0, 1, 4];
        # trapezoid = (0+1)/2 + (1+4)/2 = 0.5 + 2.5 = 3 (exact integral of t^2 would be 8/3)
        ([0.0, 1.0, 2.0], 1.0, 3.0, 2.0),
        # negative linear a_y = [0, -1, -2, -3], dt = 0.5: a^2 = [0, 1, 4, 9];
        # 0.5 * ((0+1)/2 + (1+4)/2 + (4+9)/2) = 0.5 * (0.5 + 2.5 + 6.5) = 4.75; max |a| = 3
        ([0.0, -1.0, -2.0, -3.0], 0.5, 4.75, 3.0),
        # a single sample integrates to 0
        ([3.0], 0.1, 0.0, 3.0),
    ],
)
def test_comfort_trapezoid(a_y, dt, integral, max_abs):
    res = comfort(a_y, dt)
    assert res.integral_ay2 == pytest.approx(integral)
    assert res.max_abs_ay == pytest.approx(max_abs)


def test_comfort_batch_per_row():
    a = np.array([[2.0, 2.0, 2.0], [0.0, 1.0, 2.0]])
    # row 0: 4 * 2 intervals * 1 s = 8; row 1: 3 (see above)
    res = comfort(a, 1.0)
    np.testing.assert_allclose(res.integral_ay2, [8.0, 3.0])
    np.testing.assert_allclose(res.max_abs_ay, [2.0, 2.0])


# --------------------------------------------------------------------------------------------
# lateral acceleration, steering rate, jerk
# --------------------------------------------------------------------------------------------


def test_lateral_acceleration_steady_circle():
    # steady circular motion: vy constant -> dvy/dt = 0, a_y = vx * r = 13.8889 * 0.2
    vy = np.full(10, 0.3)
    r = np.full(10, 0.2)
    a = lateral_acceleration_frenet(vy, r, DEFAULT_VX, 0.1)
    np.testing.assert_allclose(a, DEFAULT_VX * 0.2)
    assert a.shape == (10,)


def test_lateral_acceleration_with_vy_ramp():
    # vy = [0, 0.1, 0.2, 0.3] with dt = 0.1 -> dvy/dt = 1 everywhere (gradient is exact on a line);
    # r = 0.1, vx = 10 -> a_y = 1 + 10 * 0.1 = 2
    a = lateral_acceleration_frenet([0.0, 0.1, 0.2, 0.3], [0.1] * 4, 10.0, 0.1)
    np.testing.assert_allclose(a, 2.0)


def test_lateral_acceleration_per_sample_vx_and_batch():
    vy = np.zeros((2, 3))
    r = np.array([[0.1, 0.1, 0.1], [0.2, 0.2, 0.2]])
    vx = np.array([[10.0, 20.0, 30.0], [1.0, 1.0, 1.0]])
    np.testing.assert_allclose(
        lateral_acceleration_frenet(vy, r, vx, 0.1), [[1.0, 2.0, 3.0], [0.2, 0.2, 0.2]]
    )


@pytest.mark.parametrize(
    ("delta_dot", "expected"),
    [
        ([0.3, -0.3, 0.3], 0.3),  # constant magnitude -> RMS = 0.3
        ([0.0, 0.0, 0.0, 2.0], 1.0),  # sqrt(4 / 4) = 1
        ([3.0, 4.0], math.sqrt(12.5)),  # sqrt((9 + 16) / 2)
    ],
)
def test_rms_steering_rate(delta_dot, expected):
    assert rms_steering_rate(delta_dot) == pytest.approx(expected)


def test_rms_steering_rate_batch():
    np.testing.assert_allclose(rms_steering_rate([[0.3, -0.3], [3.0, 4.0]]), [0.3, math.sqrt(12.5)])


@pytest.mark.parametrize(
    ("a_y", "dt", "rms", "peak"),
    [
        # linear a_y = 0.5 t sampled at dt = 0.1: [0, 0.05, 0.1, 0.15] -> jerk 0.5 everywhere
        ([0.0, 0.05, 0.1, 0.15], 0.1, 0.5, 0.5),
        # a_y = [0, 1, 2], dt = 1 -> jerk = 1 everywhere
        ([0.0, 1.0, 2.0], 1.0, 1.0, 1.0),
        # constant a_y -> zero jerk
        ([2.0, 2.0, 2.0], 0.1, 0.0, 0.0),
        # a_y = [0, 0, 1], dt = 1: gradient = [0, (1-0)/2, (1-0)/1] = [0, 0.5, 1];
        # rms = sqrt((0 + 0.25 + 1) / 3) = sqrt(1.25 / 3), max = 1
        ([0.0, 0.0, 1.0], 1.0, math.sqrt(1.25 / 3.0), 1.0),
    ],
)
def test_lateral_jerk(a_y, dt, rms, peak):
    res = lateral_jerk(a_y, dt)
    assert res.rms == pytest.approx(rms, abs=1e-12)
    assert res.max == pytest.approx(peak, abs=1e-12)


def test_lateral_jerk_batch():
    res = lateral_jerk([[0.0, 1.0, 2.0], [0.0, -2.0, -4.0]], 1.0)
    np.testing.assert_allclose(res.rms, [1.0, 2.0])
    np.testing.assert_allclose(res.max, [1.0, 2.0])


# --------------------------------------------------------------------------------------------
# time to lane crossing
# --------------------------------------------------------------------------------------------


def test_tlc_hand_case_toward_right_edge():
    # vx sin(th) = -1 m/s (moving right); d = 0, w = 4 -> (w/2 + d) / 1 = 2 s
    th = -math.asin(1.0 / DEFAULT_VX)
    tlc = time_to_lane_crossing([0.0], [th], DEFAULT_VX, 4.0)
    assert tlc.shape == (1,)
    assert tlc[0] == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("d", "d_dot", "expected"),
    [
        (0.0, 1.0, 2.0),  # toward the left edge: (2 - 0) / 1
        (1.0, 0.5, 2.0),  # (2 - 1) / 0.5
        (1.0, -0.5, 6.0),  # toward the right edge: (2 + 1) / 0.5
        (-1.5, -2.0, 0.25),  # (2 - 1.5) / 2
        (0.7, 0.0, math.inf),  # no lateral motion
        (2.5, 1.0, 0.0),  # already beyond the left edge and moving further out -> 0
    ],
)
def test_tlc_table(d, d_dot, expected):
    # choose th so that vx sin(th) = d_dot exactly with vx = 10 m/s, w = 4 m
    th = math.asin(d_dot / 10.0)
    tlc = time_to_lane_crossing([d], [th], 10.0, 4.0)
    assert tlc[0] == pytest.approx(expected)


def test_tlc_with_lateral_velocity():
    # th = 0 -> d_dot = vy cos(0) = vy = 0.5; d = 1, w = 4 -> (2 - 1) / 0.5 = 2 s
    tlc = time_to_lane_crossing([1.0], [0.0], 13.0, 4.0, vy=[0.5])
    assert tlc[0] == pytest.approx(2.0)


def test_min_tlc_and_batch():
    th = math.asin(0.1)  # vx = 10 -> d_dot = 1 m/s
    d = np.array([[0.0, 1.0, 1.5], [0.0, 0.0, 0.0]])
    ths = np.array([[th, th, th], [0.0, 0.0, 0.0]])
    # row 0: TLC = [2, 1, 0.5] -> min 0.5; row 1: no lateral motion -> inf
    tlc = time_to_lane_crossing(d, ths, 10.0, 4.0)
    np.testing.assert_allclose(tlc[0], [2.0, 1.0, 0.5])
    assert np.all(np.isinf(tlc[1]))
    mins = min_time_to_lane_crossing(d, ths, 10.0, 4.0)
    assert mins[0] == pytest.approx(0.5)
    assert math.isinf(mins[1])
    assert min_time_to_lane_crossing(d[0], ths[0], 10.0, 4.0) == pytest.approx(0.5)


# --------------------------------------------------------------------------------------------
# trajectory_metrics
# --------------------------------------------------------------------------------------------


def test_trajectory_metrics_all_keys():
    d = [0.0, 1.0, 2.0]
    d_ref = [0.0, 0.0, 1.0]
    th = [math.asin(0.1)] * 3  # with vx = 10: d_dot = 1 -> TLC = [2, 1, 0] -> min 0 at edge
    m = trajectory_metrics(
        d,
        d_ref,
        lane_width=4.0,
        dt=1.0,
        vx=10.0,
        a_y=[0.0, 1.0, 2.0],
        th=th,
        delta_dot=[3.0, 4.0, 0.0],
    )
    assert set(m) == {
        "imitation_sq",
        "imitation_rms_m",
        "imitation_sum_m",
        "imitation_mean_m",
        "safety_violations",
        "max_excursion_m",
        "comfort",
        "max_abs_ay",
        "lateral_jerk_rms",
        "lateral_jerk_max",
        "rms_steering_rate",
        "min_tlc_s",
    }
    assert m["imitation_sq"] == pytest.approx(2.0)
    assert m["imitation_sum_m"] == pytest.approx(2.0)
    assert m["safety_violations"] == 0  # d = 2 is on the edge of a 4 m lane
    assert isinstance(m["safety_violations"], int)
    assert m["max_excursion_m"] == 0.0
    assert m["comfort"] == pytest.approx(3.0)
    assert m["max_abs_ay"] == pytest.approx(2.0)
    assert m["lateral_jerk_rms"] == pytest.approx(1.0)
    assert m["rms_steering_rate"] == pytest.approx(5.0 / math.sqrt(3.0))  # sqrt(25/3)
    assert m["min_tlc_s"] == pytest.approx(0.0, abs=1e-12)
    assert all(type(v) in (float, int) for v in m.values())
    json.loads(json.dumps(m))


def test_trajectory_metrics_minimal_keys():
    m = trajectory_metrics(np.array([0.0, 2.5]), lane_width=4.0)
    assert m == {"safety_violations": 1, "max_excursion_m": pytest.approx(0.5)}


def test_trajectory_metrics_ay_from_states():
    # vy constant, yaw rate 0.2, default vx -> a_y = vx * 0.2 constant, zero jerk
    n = 5
    m = trajectory_metrics(
        np.zeros(n), lane_width=3.5, dt=0.1, vy=np.full(n, 0.1), yaw_rate=np.full(n, 0.2)
    )
    ay = DEFAULT_VX * 0.2
    assert m["max_abs_ay"] == pytest.approx(ay)
    assert m["comfort"] == pytest.approx(ay**2 * 0.1 * (n - 1))
    assert m["lateral_jerk_rms"] == pytest.approx(0.0, abs=1e-12)
    assert "min_tlc_s" not in m


def test_trajectory_metrics_infinite_tlc_serializes():
    m = trajectory_metrics([0.0, 0.0], lane_width=3.5, th=[0.0, 0.0])
    assert math.isinf(m["min_tlc_s"])
    assert json.loads(json.dumps(m))["min_tlc_s"] == math.inf


# --------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: imitation_error([0.0, np.nan], [0.0, 0.0]), "d contains a non-finite"),
        (lambda: imitation_error([0.0, 0.0], [0.0, np.inf]), "d_ref contains a non-finite"),
        (lambda: safety([np.inf], 3.5), "d contains a non-finite"),
        (lambda: comfort([np.nan], 0.1), "a_y contains a non-finite"),
        (lambda: rms_steering_rate([np.nan]), "delta_dot contains a non-finite"),
        (lambda: lateral_jerk([0.0, -np.inf], 0.1), "a_y contains a non-finite"),
        (lambda: lateral_acceleration_frenet([0, 0], [0, np.nan], 10, 0.1), "yaw_rate"),
        (lambda: lateral_acceleration_frenet([0, 0], [0, 0], np.nan, 0.1), "vx"),
        (lambda: time_to_lane_crossing([0.0], [np.nan], 10.0, 4.0), "th contains"),
        (lambda: time_to_lane_crossing([0.0], [0.0], 10.0, 4.0, vy=[np.inf]), "vy contains"),
        (lambda: trajectory_metrics([0.0, np.nan], lane_width=3.5), "d contains"),
        (lambda: trajectory_metrics([0.0], lane_width=3.5, th=[np.nan]), "th contains"),
    ],
)
def test_non_finite_names_argument(call, match):
    with pytest.raises(InvalidInputError, match=match):
        call()


@pytest.mark.parametrize(
    "call",
    [
        lambda: imitation_error([0.0, 1.0, 2.0], [0.0, 1.0]),
        lambda: lateral_acceleration_frenet([0.0, 1.0, 2.0], [0.0, 1.0], 10.0, 0.1),
        lambda: time_to_lane_crossing([0.0, 1.0, 2.0], [0.0, 1.0], 10.0, 4.0),
        lambda: trajectory_metrics([0.0, 1.0, 2.0], [0.0, 1.0], lane_width=3.5),
        lambda: trajectory_metrics([0.0, 1.0, 2.0], lane_width=3.5, a_y=[0.0, 1.0]),
    ],
)
def test_mismatched_lengths_state_both_shapes(call):
    with pytest.raises(InvalidInputError, match=r"\(3,\) and \(2,\)"):
        call()


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: safety([0.0], 0.0), "lane_width must be > 0"),
        (lambda: safety([0.0], -3.5), "lane_width must be > 0"),
        (lambda: safety([0.0], 3.5, tol=-0.1), "tol must be >= 0"),
        (lambda: comfort([1.0, 2.0], 0.0), "dt must be > 0"),
        (lambda: lateral_jerk([1.0, 2.0], -0.1), "dt must be > 0"),
        (lambda: lateral_acceleration_frenet([0, 0], [0, 0], 10.0, 0.0), "dt must be > 0"),
        (lambda: time_to_lane_crossing([0.0], [0.0], 10.0, 0.0), "lane_width must be > 0"),
        (lambda: trajectory_metrics([0.0], lane_width=0.0), "lane_width must be > 0"),
        (lambda: trajectory_metrics([0.0], lane_width=3.5, dt=0.0), "dt must be > 0"),
        (lambda: safety([0.0], math.nan), "lane_width must be finite"),
    ],
)
def test_bad_scalars(call, match):
    with pytest.raises(InvalidInputError, match=match):
        call()


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: imitation_error([], []), "d must not be empty"),
        (lambda: safety(np.zeros((2, 0)), 3.5), "d must not be empty"),
        (lambda: comfort([], 0.1), "a_y must not be empty"),
        (lambda: rms_steering_rate([]), "delta_dot must not be empty"),
        (lambda: trajectory_metrics([], lane_width=3.5), "d must not be empty"),
        (lambda: lateral_jerk([1.0], 0.1), "at least 2 samples"),
        (lambda: lateral_acceleration_frenet([0.0], [0.0], 10.0, 0.1), "at least 2 samples"),
        (lambda: safety(1.0, 3.5), r"shape \(T,\) or \(n_traj, T\)"),
        (lambda: safety(np.zeros((2, 2, 2)), 3.5), r"got \(2, 2, 2\)"),
        (lambda: trajectory_metrics(np.zeros((2, 3)), lane_width=3.5), r"shape \(T,\)"),
        (lambda: safety(["a", "b"], 3.5), "cannot convert"),
        (lambda: trajectory_metrics([0.0, 0.0], lane_width=3.5, yaw_rate=[0, 0]), "yaw_rate"),
    ],
)
def test_empty_and_bad_shapes(call, match):
    with pytest.raises(InvalidInputError, match=match):
        call()


def test_errors_are_value_errors():
    with pytest.raises(ValueError):
        imitation_error([0.0], [0.0, 1.0])
