"""Physical sanity checks: the lane against the car's width, the horizon, the road's curvature
against the car's speed, tyres and steering, and the number of laps -- all refused before any
problem is solved or any car driven, with the numbers in the message (as ``run_lap`` applies
them: tests/studies/test_lap_checks.py)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from conftest import F64

from lmpcil.errors import InvalidInputError
from lmpcil.paper import LANE_WIDTH, D, S
from lmpcil.problems import CAR_WIDTH, FRICTION_MARGIN, check_lane_width, check_track_feasible
from lmpcil.problems.lane_keeping import (
    QPMPC,
    LaneKeepingConfig,
    lane_keeping_problem,
)
from lmpcil.road import SHIPPED_TRACK, Segment, Track, load_track
from lmpcil.vehicle import VehicleParams

THETA = {"W_d": 1.0, "dbar": 0.0, "W_th": 1.0, "W_dd": 1.0}


def circle(radius: float, name: str = "circle") -> Track:
    """A closed circular lap of ``radius`` (a left turn all the way)."""
    k = 1.0 / radius
    return Track([Segment("arc", 2 * math.pi * radius, k, k)], name=name)


# ---------------------------------------------------------------------------- car width
def test_car_width_is_commonroad_vehicle_1s():
    vm = pytest.importorskip("vehiclemodels.parameters_vehicle1")
    params = vm.parameters_vehicle1()
    assert CAR_WIDTH == pytest.approx(params.w)
    # the parameter set VehicleParams is built from (same mass and axle distances)
    veh = VehicleParams()
    assert (veh.m, veh.lf, veh.lr) == pytest.approx((params.m, params.a, params.b))


def test_lane_narrower_than_the_car_is_refused_for_the_mpc(track):
    with pytest.raises(InvalidInputError, match=r"lane_width 0.1 m is narrower than the car "):
        LaneKeepingConfig(lane_width=0.1)
    with pytest.raises(InvalidInputError, match=r"1.674 m wide"):
        LaneKeepingConfig(lane_width=1.6)
    with pytest.raises(InvalidInputError, match="narrower than the car"):
        lane_keeping_problem(track, lane_width=0.1)
    LaneKeepingConfig(lane_width=CAR_WIDTH)  # the car's width exactly: its centre at d = 0


def test_hold_whole_car_needs_a_lane_wider_than_the_car():
    with pytest.raises(InvalidInputError, match=r"lane_width 1.674 m is not wider than the car"):
        LaneKeepingConfig(lane_width=CAR_WIDTH, hold_whole_car=True)
    with pytest.raises(InvalidInputError, match="hold_whole_car must be True or False"):
        LaneKeepingConfig(hold_whole_car="yes")
    cfg = LaneKeepingConfig(lane_width=4.5, hold_whole_car=True)
    assert cfg.lane_half_width == pytest.approx((4.5 - CAR_WIDTH) / 2)
    assert cfg.lane_rows_hold == "whole car"
    assert LaneKeepingConfig(lane_width=4.5).lane_half_width == pytest.approx(2.25)
    assert LaneKeepingConfig(lane_width=4.5).lane_rows_hold == "centre of gravity"


def test_check_lane_width_returns_the_rows_half_width():
    assert check_lane_width(4.5) == pytest.approx(2.25)
    assert check_lane_width(4.5, hold_whole_car=True) == pytest.approx(1.413)
    assert check_lane_width(3.0, car_width=2.0, hold_whole_car=True) == pytest.approx(0.5)
    for bad in (0.0, -1.0, math.nan, math.inf, True, "4.5"):
        with pytest.raises(InvalidInputError, match="lane_width"):
            check_lane_width(bad)


def test_hold_whole_car_tightens_the_lane_rows_the_qp_uses(track):
    """The declared rows and the solved plan: with the offset target 2 m (beyond the whole-car
    bound 1.413 m of a 4.5 m lane) the plan rides at 1.413 m, not at 2 m."""
    theta = {**THETA, "dbar": 2.0}
    x0 = torch.zeros(1, 6, dtype=F64)
    x0[0, S], x0[0, D] = 10.0, 1.3
    half = (4.5 - CAR_WIDTH) / 2
    plans = {}
    for hold in (False, True):
        mpc = QPMPC(track, config=LaneKeepingConfig(lane_width=4.5, hold_whole_car=hold))
        lane = next(c for c in mpc.problem.constraints if c.name == "lane")
        bound = half if hold else 2.25
        assert lane.upper({"lane_margin": 0.0}) == pytest.approx(bound)
        assert lane.lower({"lane_margin": 0.0}) == pytest.approx(-bound)
        plans[hold] = mpc(x0, theta).x[0, 1:, D]
    assert plans[True].abs().max() <= half + 1e-6
    assert plans[True].max() == pytest.approx(half, abs=1e-6)  # rides the tightened row
    assert plans[False].max() > half + 0.3  # the centre-of-gravity rows let it go on to 2 m


# ---------------------------------------------------------------------------- horizon
@pytest.mark.parametrize("horizon", [2.5, 2.0, 1, 0, True, "20"])
def test_horizon_must_be_an_integer_of_at_least_2(horizon):
    with pytest.raises(InvalidInputError, match=r"horizon must be an integer >= 2") as info:
        LaneKeepingConfig(horizon=horizon)
    assert repr(horizon) in str(info.value)


def test_horizon_2_and_numpy_integers_are_accepted(track):
    import numpy as np

    assert LaneKeepingConfig(horizon=2).horizon == 2
    cfg = LaneKeepingConfig(horizon=np.int64(5))
    assert type(cfg.horizon) is int and cfg.horizon == 5
    with pytest.raises(InvalidInputError, match="horizon must be an integer >= 2"):
        lane_keeping_problem(track, horizon=1)


# ---------------------------------------------------------------------------- curvature
def test_circle_tighter_than_half_the_lane_is_refused_before_simulation():
    """(and by ``run_lap``: tests/studies/test_lap_checks.py)"""
    tight = circle(2.0, "tight-circle")  # radius 2 m < half of a 4.5 m lane
    with pytest.raises(InvalidInputError, match="Frenet frame is singular") as info:
        check_track_feasible(tight, VehicleParams(), 4.5)
    msg = str(info.value)
    assert "'tight-circle'" in msg and "radius 2 m" in msg and "2.25 m" in msg
    with pytest.raises(InvalidInputError, match="Frenet frame is singular"):
        QPMPC(tight)


def test_track_too_curvy_for_the_speed_is_refused():
    """(and by ``run_lap``: tests/studies/test_lap_checks.py)"""
    vehicle = VehicleParams()
    radius = 20.0  # 13.89^2 / 20 = 9.6 m/s^2 > 0.8 * 9.81
    with pytest.raises(InvalidInputError, match="too curvy for the car's speed") as info:
        check_track_feasible(circle(radius), vehicle, 4.5)
    msg = str(info.value)
    assert "9.65 m/s^2" in msg and "7.85 m/s^2" in msg and "mu = 1" in msg
    assert "radius of at least 24.58 m" in msg
    with pytest.raises(InvalidInputError, match="too curvy"):
        QPMPC(circle(radius), vehicle)
    # the limit is margin * mu * g: a slower car, or a grippier one, follows the same circle
    check_track_feasible(circle(radius), VehicleParams(vx=10.0), 4.5)
    limit = vehicle.vx**2 / radius / (FRICTION_MARGIN * 9.81)
    check_track_feasible(circle(radius), VehicleParams(mu=1.01 * limit), 4.5)


def test_curve_beyond_the_steering_limit_is_refused():
    slow = VehicleParams(vx=1.0)  # 0.5 m/s^2 on a 2 m circle: the tyres are not the limit
    with pytest.raises(InvalidInputError, match="steering limit delta_max = 0.91 rad") as info:
        check_track_feasible(circle(2.0), slow, 3.5)
    assert "1.2 rad" in str(info.value)
    check_track_feasible(circle(3.0), slow, 3.5)  # 0.8 rad: within the limit


def test_a_bare_curvature_profile_cannot_be_checked():
    class Profile:
        def curvature(self, s):
            return s * 0

    with pytest.raises(InvalidInputError, match="no kappa_max"):
        check_track_feasible(Profile())


def _shipped_tracks() -> list[Path]:
    example = Path(__file__).resolve().parents[2] / "examples" / "open-road.json"
    roads = sorted((SHIPPED_TRACK.parent / "roads").glob("*.json"))
    return [SHIPPED_TRACK, *roads, *([example] if example.is_file() else [])]


@pytest.mark.parametrize("path", _shipped_tracks(), ids=lambda p: p.stem)
@pytest.mark.parametrize("lane_width", sorted(set(LANE_WIDTH.values())))
def test_shipped_tracks_pass(path, lane_width):
    track = load_track(path)
    res = check_track_feasible(track, VehicleParams(), lane_width)
    assert res.lateral_acceleration < res.lateral_acceleration_limit
    assert res.frenet_ratio < 1 and res.steady_steering < res.steering_limit
    for hold in (False, True):
        cfg = LaneKeepingConfig(lane_width=lane_width, hold_whole_car=hold)
        cfg.problem(track)


# ---------------------------------------------------------------------------- messages
# (the number of laps and what a lap records: tests/studies/test_lap_checks.py)
def test_infeasible_hint_names_the_python_option_not_a_flag(track):
    hint = QPMPC(track)._soft_hint()
    assert "LaneKeepingConfig(soft=True)" in hint and "in Python" in hint
    assert "command line has no flag" in hint
