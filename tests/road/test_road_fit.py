"""The centreline fit behind :meth:`Track.from_commonroad` (:meth:`Track.from_polyline`, NumPy
and SciPy only, so it is tested here without commonroad-io) and a road's own lane width
(``Track(lane_width=...)``, the track file's ``lane_width``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from _known_road import ROAD, curvature_error, widening

from lmpcil.errors import DataFormatError, InvalidInputError
from lmpcil.road import Track, load_track
from lmpcil.road.centerline import CONSTANT_WIDTH_TOL_M


def sampled(track: Track, width, spacing=1.0, decimals=4):
    """Centre and bound vertices of ``track`` every ``spacing`` m, rounded like a scenario
    file (0.1 mm), bounds at ``+-width(s)/2``."""
    n = int(round(track.length / spacing))
    s = np.linspace(0.0, track.length, n + 1)
    if track.closed:
        s = s[:-1]
    x, y, psi = (v.numpy() for v in track.centerline(torch.as_tensor(s)))
    nrm = np.stack([-np.sin(psi), np.cos(psi)], 1)
    c = np.stack([x, y], 1)
    half = (0.5 * width(s))[:, None]
    left = np.round(c + half * nrm, decimals)
    right = np.round(c - half * nrm, decimals)
    return 0.5 * (left + right), left, right


def test_open_road_fit_recovers_the_curvature_and_width():
    truth = Track(ROAD, closed=False)
    c, left, right = sampled(truth, widening)
    road = Track.from_polyline(c, left, right, name="known")
    k_max, k_rms = curvature_error(road, truth)
    assert k_max < 5e-4 and k_rms < 1e-4, (k_max, k_rms)
    assert abs(road.length - truth.length) < 1e-3  # the chord-length correction
    s = np.linspace(0.0, truth.length, 4000)
    assert np.abs(road.lane_width(s).numpy() - widening(s)).max() < 2e-3
    fit = road.source
    assert fit.max_position_error_m < 5e-3 and fit.rms_position_error_m < 2e-3
    assert not fit.lane_width_constant and road.lane_width_varies
    assert fit.vertices == c.shape[0] and fit.knot_spacing_m == pytest.approx(2.0, rel=0.01)
    # the first straight is exact in the data up to rounding: a straight of the fitted road;
    # on the last one, the rounding's noise stays below a radius of 20 km
    assert road.segments[0].kind == "straight" and road.segments[0].length > 10.0
    s_end = np.linspace(truth.length - 55.0, truth.length, 100)
    assert np.abs(road.curvature(s_end).numpy()).max() < 5e-5


def test_finer_knots_and_less_smoothing_trade_noise_for_detail():
    truth = Track(ROAD, closed=False)
    c, left, right = sampled(truth, widening)
    rough = curvature_error(
        Track.from_polyline(c, left, right, knot_spacing=8.0, smoothing=1.0), truth
    )
    fine = curvature_error(Track.from_polyline(c, left, right), truth)
    assert fine[1] < rough[1]


def test_closed_loop_fit_closes():
    truth = load_track()
    c, _, _ = sampled(truth, lambda s: np.full_like(s, 3.5), spacing=2.0)
    road = Track.from_polyline(c, closed=True, lane_width=3.5)
    assert road.closed
    gap, dpsi = road.closure_error()
    assert gap < 1e-6 and abs(dpsi) < 1e-5  # the heading: near-zero knots snapped to 0
    k_max, k_rms = curvature_error(road, truth)
    assert k_max < 5e-4 and k_rms < 1e-4, (k_max, k_rms)
    assert road.lane_width_range == (3.5, 3.5)
    assert road.source.closure_gap_m < 1e-6


def test_closed_loop_with_a_varying_width_both_ways_round():
    truth = load_track()
    L = truth.length

    def width(s):
        return 3.5 + 0.5 * np.sin(2 * np.pi * np.asarray(s) / L) ** 2

    c, left, right = sampled(truth, width, spacing=2.0)
    back = np.r_[0, np.arange(c.shape[0] - 1, 0, -1)]  # from s = 0, the other way round
    for name, (cc, ll, rr) in {
        "counter-clockwise": (c, left, right),
        "clockwise": (c[back], right[back], left[back]),
    }.items():
        road = Track.from_polyline(cc, ll, rr, closed=True)
        assert road.closure_error()[0] < 1e-6, name
        assert (road.heading_change > 0) == (name == "counter-clockwise")
        s = np.linspace(0.0, road.length, 3000)
        s_true = s * L / road.length
        w_true = width(s_true if name == "counter-clockwise" else L - s_true)
        assert np.abs(road.lane_width(s).numpy() - w_true).max() < 2e-3, name
        # the periodic width: the same across the start line
        assert road.lane_width(road.length - 1e-9).item() == pytest.approx(
            road.lane_width(0.0).item(), abs=1e-6
        )


def test_sparse_vertices_give_no_width_beyond_the_widths_given():
    # a straight with a vertex every 10 m, the lane widening 3.5 -> 4.5 m between 100 and 110 m
    s = np.arange(0.0, 301.0, 10.0)
    c = np.stack([s, np.zeros_like(s)], 1)
    w = np.where(s <= 100.0, 3.5, 4.5)
    road = Track.from_polyline(c, c + [0, 1] * (w / 2)[:, None], c - [0, 1] * (w / 2)[:, None])
    grid = np.linspace(0.0, 300.0, 3001)
    fitted = road.lane_width(grid).numpy()
    assert fitted.min() >= 3.5 - 1e-9 and fitted.max() <= 4.5 + 1e-9
    assert np.abs(fitted - np.interp(grid, s, w)).max() < 1e-6  # linear between the vertices


def test_a_width_within_a_millimetre_is_constant():
    truth = Track(ROAD, closed=False)
    c, left, right = sampled(truth, lambda s: 3.5 + 0.4 * CONSTANT_WIDTH_TOL_M * np.sin(s))
    road = Track.from_polyline(c, left, right)
    assert not road.lane_width_varies
    assert road.lane_width_range[0] == pytest.approx(3.5, abs=CONSTANT_WIDTH_TOL_M)


def test_bad_polylines_are_refused():
    truth = Track(ROAD, closed=False)
    c, left, right = sampled(truth, widening)
    with pytest.raises(InvalidInputError, match="at least 3 distinct"):
        Track.from_polyline([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    with pytest.raises(InvalidInputError, match=r"\(n, 2\)"):
        Track.from_polyline(c[:, 0])
    with pytest.raises(InvalidInputError, match="non-finite"):
        Track.from_polyline(np.vstack([c, [[np.nan, 0.0]]]))
    with pytest.raises(InvalidInputError, match="both the left and the right"):
        Track.from_polyline(c, left)
    with pytest.raises(InvalidInputError, match="one vertex per centre vertex"):
        Track.from_polyline(c, left[:-1], right[:-1])
    with pytest.raises(InvalidInputError, match="bounds meet at vertex"):
        Track.from_polyline(c, c, c)
    with pytest.raises(InvalidInputError, match="knot_spacing must be > 0"):
        Track.from_polyline(c, knot_spacing=0.0)
    with pytest.raises(InvalidInputError, match="smoothing must be >= 0"):
        Track.from_polyline(c, smoothing=-1.0)
    with pytest.raises(InvalidInputError, match="closed must be True or False"):
        Track.from_polyline(c, closed="yes")
    # a loop whose data do not close (a 270 degree arc): the missing quarter is not invented
    a = np.linspace(0.0, 1.5 * np.pi, 236)
    arc = np.stack([50.0 * np.sin(a), 50.0 * (1 - np.cos(a))], 1)
    with pytest.raises(InvalidInputError, match="the data do not close"):
        Track.from_polyline(arc, closed=True)
    assert not Track.from_polyline(arc).closed  # as an open road it is fine
    # longer than a track file holds at this knot spacing
    far = np.stack([np.linspace(0.0, 25_000.0, 501), np.zeros(501)], 1)
    with pytest.raises(InvalidInputError, match="more than the 10000 a track holds"):
        Track.from_polyline(far)
    assert len(Track.from_polyline(far, knot_spacing=5.0).segments) == 1  # all straight
    with pytest.raises(InvalidInputError, match="lane_width must be a number > 0"):
        Track.from_polyline(c, lane_width=True)
    # a figure of eight turns left as much as right: not a lap
    t = np.linspace(0.0, 2 * np.pi, 400, endpoint=False)
    eight = np.stack([60.0 * np.sin(t), 30.0 * np.sin(2 * t)], 1)
    with pytest.raises(InvalidInputError, match="does not turn a whole turn"):
        Track.from_polyline(eight, closed=True)


# -------------------------------------------------------------------- a road's own lane width
def test_track_lane_width_profile():
    open_road = Track(ROAD, closed=False, lane_width=([0.0, 100.0, 160.0], [3.5, 3.5, 4.5]))
    s = torch.tensor([-10.0, 50.0, 130.0, 160.0, 400.0], dtype=torch.float64)
    assert open_road.lane_width(s).tolist() == pytest.approx([3.5, 3.5, 4.0, 4.5, 4.5])
    assert open_road.lane_width_range == (3.5, 4.5) and open_road.lane_width_varies
    const = Track(ROAD, closed=False, lane_width=4.0)
    assert const.lane_width(123.0).item() == 4.0 and not const.lane_width_varies
    for number in (np.int64(4), np.float32(4.0), np.array(4.0)):
        assert Track(ROAD, closed=False, lane_width=number).lane_width_range == (4.0, 4.0)
    lap = load_track()
    L = lap.length
    looped = Track(lap.segments, lane_width=([0.0, 0.5 * L, L], [3.5, 4.5, 3.5]))
    assert looped.lane_width([0.25 * L, 1.25 * L]).tolist() == pytest.approx([4.0, 4.0])
    assert not lap.has_lane_width and lap.lane_width_range is None


@pytest.mark.parametrize(
    ("spec", "closed", "match"),
    [
        (0.0, False, r"every width must be in \(0, 100\]"),
        (([0.0, 10.0], [3.5, -1.0]), False, r"every width must be in \(0, 100\]"),
        (([0.0, 10.0, 5.0], [3.5, 3.5, 3.5]), False, "strictly increasing"),
        (([0.0, 10.0], [3.5]), False, "one width per station"),
        (([0.0, np.nan], [3.5, 3.5]), False, "finite"),
        (True, False, "a number or"),
        ("wide", False, "a pair"),
        ([3.5, 4.0], False, "a list of two numbers is not a profile"),
        (([0.0, 100.0], [3.5, 3.5]), True, "from 0 to the lap length"),
        (([0.0, "L"], [3.5, 4.0]), True, "same|a pair"),
    ],
)
def test_bad_lane_width_profiles(spec, closed, match):
    segs = load_track().segments if closed else ROAD
    if closed and isinstance(spec, tuple) and spec[0][-1] == "L":
        spec = ([0.0, load_track().length], [3.5, 4.0])
        match = "must equal the width at the start"
    with pytest.raises(InvalidInputError, match=match):
        Track(segs, closed=closed, lane_width=spec)


def test_lane_width_of_a_track_without_one():
    with pytest.raises(InvalidInputError, match="has no lane width of its own"):
        load_track().lane_width(10.0)


def test_lane_width_is_kept_in_the_track_file(tmp_path):
    road = Track(ROAD, name="w", closed=False, lane_width=([0.0, 100.0, 160.0], [3.5, 3.5, 4.5]))
    path = road.save(tmp_path / "w.json")
    data = json.loads(path.read_text())
    assert data["lane_width"] == {"s": [0.0, 100.0, 160.0], "width": [3.5, 3.5, 4.5]}
    again = Track.load(path)
    s = np.linspace(-5.0, 300.0, 101)
    assert torch.equal(again.lane_width(s), road.lane_width(s))
    # a track without its own width writes no lane_width key (files stay as they were)
    assert "lane_width" not in load_track().to_dict()
    data["lane_width"]["width"][1] = -2.0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(DataFormatError, match=r"lane_width\.width\[1\]"):
        Track.load(bad)
    data["lane_width"] = {"s": [0.0, 10.0], "width": [3.5]}
    bad.write_text(json.dumps(data))
    with pytest.raises(DataFormatError, match="lane_width.*2 stations"):
        Track.load(bad)
    data["lane_width"] = {"s": [0.0, 10.0, 5.0], "width": [3.5, 3.5, 3.5]}
    bad.write_text(json.dumps(data))
    with pytest.raises(DataFormatError, match="lane_width.*strictly increasing"):
        Track.load(bad)
