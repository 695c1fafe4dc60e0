"""The declared road interface (:mod:`lmpcil.interfaces`): the built-in track is a
:class:`Road`, a bare curvature profile becomes one through :func:`as_road` (explicit
defaults, the same numbers), and no code probes a road with ``getattr``/``hasattr``."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

from lmpcil.errors import InvalidInputError
from lmpcil.interfaces import MissingRoadMemberError, ProfileRoad, Road, as_road
from lmpcil.road import Segment, Track, load_track
from lmpcil.vehicle import FrenetBicycle, NonlinearPlant, VehicleParams

SRC = Path(__file__).resolve().parents[2] / "src" / "lmpcil"
TRACK = load_track()


class Minimal:
    """A road of the user's own: the curvature and its derivative only."""

    def __init__(self, track: Track) -> None:
        self.track = track

    def curvature(self, s):
        return self.track.curvature(s)

    def curvature_derivative(self, s):
        return self.track.curvature_derivative(s)


class WithFrenet(Minimal):
    """A profile that also projects (no ``track_frenet`` of its own) and is an open road."""

    closed = False
    name = "own"

    @property
    def length(self) -> float:
        return self.track.length

    def to_frenet(self, x, y, psi=None, s_guess=None):
        return self.track.to_frenet(x, y, psi, s_guess=s_guess)


def _roads() -> list[Track]:
    return [
        TRACK,
        Track([Segment("straight", 50.0), Segment("clothoid", 20.0, 0.0, 0.01)], closed=False),
        Track(TRACK.segments, lane_width=([0.0, 100.0, TRACK.length], [3.5, 4.0, 3.5])),
    ]


@pytest.mark.parametrize("track", _roads(), ids=["lap", "open", "width"])
def test_the_built_in_track_is_a_road_and_passes_unchanged(track):
    assert isinstance(track, Road)
    assert as_road(track) is track  # so every fast path it has is the one taken
    for member in ("curvature_table", "curvature_and_slope_numpy", "track_frenet"):
        assert getattr(track, member) is not None


def test_the_fast_paths_taken_for_a_track_and_for_profiles():
    params = VehicleParams()
    assert FrenetBicycle(params, TRACK)._compiled_ok()  # the compiled table kernels
    assert NonlinearPlant(params, TRACK).track.curvature_table is TRACK.curvature_table
    bare = FrenetBicycle(params, Minimal(TRACK))
    assert not bare._compiled_ok() and bare.track.curvature_and_slope_numpy is None


def test_a_minimal_profile_is_completed_with_explicit_defaults():
    road = as_road(Minimal(TRACK))
    assert isinstance(road, ProfileRoad) and as_road(road) is road
    assert (road.name, road.closed, road.kappa_max) == ("road", True, None)
    assert road.curvature_table is None and road.curvature_and_slope_numpy is None
    assert not road.has_lane_width and road.lane_width_range is None
    assert not road.lane_width_varies and road.lane_width_table is None
    s = torch.linspace(-10.0, 1300.0, 301, dtype=torch.float64)
    assert torch.equal(road.curvature_unchecked(s), TRACK.curvature(s))
    k, dk = road.curvature_and_slope_unchecked(s)
    assert torch.equal(k, TRACK.curvature(s)) and torch.equal(dk, TRACK.curvature_derivative(s))
    assert not hasattr(road, "length")
    for read in (
        lambda: road.length,
        lambda: road.centerline(s),
        lambda: road.to_frenet(s, s),
        lambda: road.lookahead(s),
    ):
        with pytest.raises(MissingRoadMemberError, match="the road Minimal has no"):
            read()
    with pytest.raises(InvalidInputError, match="has no curvature_derivative"):
        as_road(type("OnlyKappa", (), {"curvature": lambda self, s: s})()).curvature_derivative(s)


def test_a_minimal_profile_drives_the_model_and_the_plant_as_the_track_does():
    params = VehicleParams()
    x = torch.tensor([[0.1, 0.02, 5.0, 0.4, 0.02, 0.01], [0.0, -0.01, 90.0, -0.5, -0.01, -0.02]])
    x = x.double()
    u = torch.tensor([[0.05], [-0.03]], dtype=torch.float64)
    own, ref = FrenetBicycle(params, Minimal(TRACK)), FrenetBicycle(params, TRACK)
    torch.testing.assert_close(own.step(x, u), ref.step(x, u), rtol=0, atol=1e-12)
    torch.testing.assert_close(own.f(x, u), ref.f(x, u), rtol=0, atol=1e-12)
    own_p, ref_p = NonlinearPlant(params, Minimal(TRACK)), NonlinearPlant(params, TRACK)
    xp = ref_p.initial_state(x)
    torch.testing.assert_close(own_p.step(xp, u), ref_p.step(xp, u), rtol=0, atol=1e-12)


def test_a_profile_keeps_what_it_has_and_projects_with_its_to_frenet():
    road = as_road(WithFrenet(TRACK))
    assert (road.name, road.closed, road.length) == ("own", False, TRACK.length)
    s = np.array([3.0, 120.0, 640.0])
    x, y, psi = (v.numpy() for v in TRACK.to_cartesian(s, np.array([0.3, -0.2, 1.0])))
    got = road.track_frenet(x, y, psi, s + 0.5)
    want = TRACK.to_frenet(x, y, psi, s_guess=s + 0.5)
    for a, b in zip(got, want, strict=True):
        assert a.dtype == np.float64 and np.array_equal(a, b.numpy())


def test_no_code_probes_a_road():
    probe = re.compile(r"\b(getattr|hasattr)\(\s*(self\.)?_?(road|track)\b")
    found = [
        f"{p.relative_to(SRC)}:{text[: m.start()].count(chr(10)) + 1}"
        for p in sorted(SRC.rglob("*.py"))
        for text in [p.read_text(encoding="utf-8")]
        for m in probe.finditer(text)
    ]
    assert not found, "getattr/hasattr probes of a road (read a Road's attribute):\n" + "\n".join(
        found
    )


@pytest.mark.parametrize("not_a_road", [42, None, "track", object()])
def test_what_gives_not_even_a_curvature_is_refused_where_it_is_given(not_a_road):
    with pytest.raises(InvalidInputError, match="a road must give at least curvature"):
        as_road(not_a_road)


def test_parameters_are_plain_numbers_not_arrays_that_would_be_stored_as_given():
    from lmpcil.human.driver import DriverParams

    for bad in (np.array([0.15]), torch.tensor(0.15, dtype=torch.float64)):
        with pytest.raises(InvalidInputError, match="VehicleParams.m must be a plain number"):
            VehicleParams(m=bad)
        with pytest.raises(InvalidInputError, match="DriverParams.far_time must be a plain"):
            DriverParams(far_time=bad)
