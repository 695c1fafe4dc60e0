"""``run_lap``'s own checks and records (moved here from the problems' tests, which check the
same on the problem: tests/problems/test_physical_checks.py, test_track_width_rows.py): the
physical sanity checks refused before any car is driven, with the numbers in the message and
nothing written; a lap on a road with its own lane width."""

from __future__ import annotations

import json
import math

import pytest

from lmpcil.errors import InvalidInputError
from lmpcil.problems import CAR_WIDTH
from lmpcil.road import Segment, Track
from lmpcil.studies import lap as lap_module
from lmpcil.studies.lap import MAX_LAPS, run_lap


def circle(radius: float, name: str = "circle") -> Track:
    """A closed circular lap of ``radius`` (a left turn all the way)."""
    k = 1.0 / radius
    return Track([Segment("arc", 2 * math.pi * radius, k, k)], name=name)


@pytest.fixture
def no_simulation(monkeypatch):
    """run_lap may not drive a single step: its closed loop raises if called."""

    def refuse(*args, **kwargs):  # pragma: no cover - called only on a failure
        raise AssertionError("run_lap started a simulation")

    monkeypatch.setattr(lap_module, "closed_loop", refuse)


def test_lane_narrower_than_the_car_is_refused_by_run_lap_baseline_only(tmp_path, no_simulation):
    out = tmp_path / "lap"
    with pytest.raises(InvalidInputError, match=r"--lane-width 0.1 m is narrower than the car"):
        run_lap(out, lane_width=0.1, controllers=("baseline",), progress=False)
    with pytest.raises(InvalidInputError, match="not wider than the car"):
        run_lap(
            out, lane_width=1.674, controllers=("baseline",), progress=False, hold_whole_car=True
        )
    assert not out.exists()


def test_run_lap_refuses_a_circle_tighter_than_half_the_lane(tmp_path, no_simulation):
    path = circle(2.0, "tight-circle").save(tmp_path / "tight.json")
    out = tmp_path / "lap"
    for controllers in (("baseline",), ("baseline", "mpc")):
        with pytest.raises(InvalidInputError, match="Frenet frame is singular"):
            run_lap(out, str(path), 4.5, controllers, laps=0.5, progress=False)
    assert not out.exists()


def test_run_lap_refuses_a_track_too_curvy_for_the_speed(tmp_path, no_simulation):
    path = circle(20.0).save(tmp_path / "c20.json")
    with pytest.raises(InvalidInputError, match="too curvy"):
        run_lap(tmp_path / "lap", str(path), controllers=("baseline",), laps=0.5, progress=False)


@pytest.mark.parametrize("laps", [0, 0.0, -1, math.nan, math.inf, 1e9, MAX_LAPS + 1, True, "1"])
def test_laps_must_be_a_positive_finite_number_up_to_the_cap(tmp_path, laps, no_simulation):
    out = tmp_path / "lap"
    with pytest.raises(InvalidInputError, match="--laps must be") as info:
        run_lap(out, laps=laps, progress=False)
    assert repr(laps) in str(info.value)
    assert "steps" not in str(info.value)
    assert not out.exists()


def test_run_lap_records_what_the_lane_rows_held(tmp_path):
    out = tmp_path / "lap"
    res = run_lap(out, laps=0.02, progress=False, hold_whole_car=True)
    data = json.loads((out / "metrics.json").read_text())
    assert data["lane_rows_hold"] == res["lane_rows_hold"] == "whole car"
    assert data["car_width_m"] == pytest.approx(CAR_WIDTH)
    assert data["track_checks"]["lateral_acceleration_mps2"] < 3.0
    for m in data["controllers"].values():
        assert m["whole_car_violations"] == 0
    plain = run_lap(tmp_path / "plain", laps=0.02, controllers=("baseline",), progress=False)
    assert plain["lane_rows_hold"] == "centre of gravity"


#: a road of 140 m whose lane narrows from 4.5 m to 3.0 m between s = 10 and 30 m
NARROWING = ([0.0, 10.0, 30.0, 140.0], [4.5, 4.5, 3.0, 3.0])


def test_lap_on_a_road_with_its_own_width(tmp_path):
    road = Track(
        (
            Segment("straight", 60.0),
            Segment("clothoid", 20.0, 0.0, 0.01),
            Segment("arc", 60.0, 0.01, 0.01),
        ),
        name="narrowing",
        closed=False,
        lane_width=NARROWING,
    )
    path = road.save(tmp_path / "narrowing.json")
    res = run_lap(tmp_path / "lap", str(path), progress=False, controllers=("mpc",))
    assert res["lane_width_source"] == "track" and res["lane_width_m"] is None
    assert res["lane_width_range_m"] == [3.0, 4.5]
    assert res["controllers"]["mpc"]["safety_violations"] == 0
    again = Track.load(tmp_path / "lap" / "track.json")
    assert again.lane_width_points[1].tolist() == NARROWING[1]
    # a number overrides the road's width, and the output says so
    res = run_lap(tmp_path / "lap2", str(path), 3.5, progress=False, controllers=("mpc",))
    assert res["lane_width_source"] == "setting" and res["lane_width_m"] == 3.5
    saved = json.loads((tmp_path / "lap2" / "metrics.json").read_text())
    assert saved["lane_width_range_m"] == [3.5, 3.5]
    with pytest.raises(InvalidInputError, match="not one"):
        run_lap(tmp_path / "lap3", None, lanelets=[1, 2], progress=False)
