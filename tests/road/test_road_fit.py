"""The centreline fit behind :meth:`Track.from_commonroad` (:meth:`Track.from_polyline`, NumPy
and SciPy only, so it is tested here without commonroad-io) and a road's own lane width
(``Track(lane_width=...)``, the track file's ``lane_width``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from _known_road import ROAD, curvature_error, widening

from lmpcil.errors import DataFormatError, InvalidInputError
from lmpcil.road import Segment, Track, load_track, schema
from lmpcil.road.centerline import CONSTANT_WIDTH_TOL_M, FIT_TOL_NOMINAL_WIDTH_M, fit_tolerance

SHIPPED_ROADS = Path(schema.__file__).resolve().parents[1] / "data" / "roads"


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


# ------------------------------------------- a road that save() writes, load_track reads
def _straight_lane(left_offset, right_offset, n=40):
    """A straight east along y = 0, a vertex every metre, bounds at the given lateral offsets
    (+ left)."""
    s = np.arange(float(n))
    c = np.stack([s, np.zeros_like(s)], 1)
    up = np.array([0.0, 1.0])
    return c, c + left_offset * up, c + right_offset * up


def _u_turn(radius, arc_vertices=9, leg=10.0):
    """East along y = -radius (a vertex every 0.5 m), a half circle of ``radius`` round the
    origin, west back along y = +radius."""
    a = np.linspace(0.0, np.pi, arc_vertices)
    out = np.arange(-leg, 0.0, 0.5)
    back = np.arange(-0.5, -leg - 0.01, -0.5)
    return np.vstack(
        [
            np.stack([out, np.full(out.size, -radius)], 1),
            np.stack([radius * np.sin(a), -radius * np.cos(a)], 1),
            np.stack([back, np.full(back.size, radius)], 1),
        ]
    )


def test_a_staircase_or_a_polyline_turning_back_is_refused_for_its_curvature(tmp_path):
    # each fits with |kappa| > 1 1/m: save() wrote a file that load_track then refused
    stairs = np.array([[(i + 1) // 2, i // 2] for i in range(20)], dtype=float)
    with pytest.raises(InvalidInputError, match=r"fitted curvature reaches -1\.73 1/m") as err:
        Track.from_polyline(stairs)
    msg = str(err.value)
    assert "more than the 1 1/m (a radius of 1 m) a track file holds" in msg
    assert "MAX_ABS_KAPPA" in msg and "staircase" in msg and "denser vertices" in msg
    x = np.arange(0.0, 20.01, 0.5)  # out along y = 0, back along y = 0.3
    back = np.vstack([np.stack([x, 0 * x], 1), np.stack([x[::-1][1:], np.full(40, 0.3)], 1)])
    with pytest.raises(InvalidInputError, match=r"reaches \+1\.22 1/m .* near vertex 40"):
        Track.from_polyline(back)
    assert not list(tmp_path.iterdir())


def test_a_fit_that_misses_its_vertices_is_refused_with_the_tolerance():
    # the U-turn of radius 0.5 m: the fit's error was 1.24 m, told only in track.source
    with pytest.raises(InvalidInputError, match=r"misses vertex 32 by 1\.24 m") as err:
        Track.from_polyline(_u_turn(0.5))
    msg = str(err.value)
    assert "more than the 0.25 m the fit tolerance allows there" in msg
    assert "min(0.25 x the lane width, max(0.5 x the longer chord, 0.1 m))" in msg
    assert "smaller knot_spacing (now 1.96 m)" in msg and "larger radii" in msg
    # the same U-turn of radius 10 m is a road: followed to 2.5 cm, and kept
    road = Track.from_polyline(_u_turn(10.0, arc_vertices=64, leg=30.0), lane_width=3.5)
    assert road.source.max_position_error_m < 0.03
    # a lane given: a quarter of it bounds the tolerance (vertices 20 m apart on a 40 m radius)
    hairpin = load_track(SHIPPED_ROADS / "hairpin-road.json")
    s = np.arange(0.0, hairpin.length, 20.0)
    x, y, _ = (v.numpy() for v in hairpin.centerline(torch.as_tensor(s)))
    with pytest.raises(InvalidInputError, match=r"allows there: .* a lane 3\.5 m wide"):
        Track.from_polyline(np.stack([x, y], 1), lane_width=3.5)
    assert Track.from_polyline(np.stack([x, y], 1), lane_width=5.0).source.vertices == s.size


def test_the_fit_tolerance():
    # min(0.25 w, max(0.5 l, 0.1 m)): the spacing's half, the floor, a quarter lane
    assert fit_tolerance(3.5, 1.0) == pytest.approx(0.5)
    assert fit_tolerance(3.5, 10.0) == pytest.approx(0.875)
    assert fit_tolerance(3.5, 0.05) == pytest.approx(0.1)
    assert fit_tolerance(0.2, 1.0) == pytest.approx(0.05)
    assert fit_tolerance(FIT_TOL_NOMINAL_WIDTH_M, 50.0) == pytest.approx(1.0)  # no width


def test_a_noisy_dense_trace_is_refused_and_fits_thinned():
    # 5 cm of noise on vertices every 0.5 m: the turning angles are noise and the fit drifts
    # by metres (it was accepted before, the drift told only in track.source)
    hairpin = load_track(SHIPPED_ROADS / "hairpin-road.json")
    s = np.arange(0.0, hairpin.length, 0.5)
    x, y, _ = (v.numpy() for v in hairpin.centerline(torch.as_tensor(s)))
    trace = np.stack([x, y], 1) + np.random.default_rng(0).normal(0.0, 0.05, (s.size, 2))
    with pytest.raises(InvalidInputError, match="fit tolerance.*Noisy vertices.*thin them"):
        Track.from_polyline(trace, lane_width=3.5)
    thinned = Track.from_polyline(trace[::4], lane_width=3.5)  # one every 2 m
    assert thinned.source.max_position_error_m < 0.875
    assert abs(thinned.length - hairpin.length) < 0.01 * hairpin.length


def test_a_lane_must_contain_its_centreline():
    c, left, right = _straight_lane(1.0, 4.5)  # both bounds left of the centre
    with pytest.raises(InvalidInputError, match="does not contain its centreline") as err:
        Track.from_polyline(c, left, right)
    assert "at vertex 0 both bounds are on its left (the left bound +1 m, the right bound " in (
        str(err.value)
    )
    c, left, right = _straight_lane(-1.75, 1.75)
    with pytest.raises(InvalidInputError, match="wrong way round.*swap left and right"):
        Track.from_polyline(c, left, right)
    c, left, right = _straight_lane(0.5, -3.0)  # inside, but 1.25 m off the middle
    with pytest.raises(InvalidInputError, match=r"not in the middle of the lane.*1\.25 m"):
        Track.from_polyline(c, left, right)
    c, left, right = _straight_lane(1.75 + 0.8, -1.75 + 0.8)  # 0.8 m off: within 3.5 / 4
    assert Track.from_polyline(c, left, right).lane_width_range == pytest.approx((3.5, 3.5))
    # the vertex is named as the input numbers it (a repeated vertex is merged first)
    c, left, right = (np.insert(a, 1, a[0], axis=0) for a in _straight_lane(1.75, -1.75))
    left[7] = c[7] + [0.0, -0.5]
    with pytest.raises(InvalidInputError, match="at vertex 7 both bounds are on its right"):
        Track.from_polyline(c, left, right)


def test_a_fitted_road_that_a_track_file_cannot_hold_is_refused(tmp_path, monkeypatch):
    # the loader's own checks, run on the fitted road: its name (save() wrote it, load_track
    # refused it) and its coordinates
    c, left, right = _straight_lane(1.75, -1.75)
    with pytest.raises(InvalidInputError, match=r"field 'name'.*at most 200.*a shorter name"):
        Track.from_polyline(c, left, right, name="r" * 201)
    road = Track.from_polyline(c, left, right, name="r" * 200)
    assert load_track(road.save(tmp_path / "r.json")).name == "r" * 200
    with pytest.raises(InvalidInputError, match=r"field 'start\.x'.*<= 10000000.*an offset"):
        Track.from_polyline(c + [2.0e7, 0.0])
    # the closure tolerance is the loader's own (schema.check_closure): tightened there, the
    # fit follows
    truth = load_track()
    loop, _, _ = sampled(truth, lambda s: np.full_like(s, 3.5), spacing=4.0)
    monkeypatch.setattr(schema, "CLOSURE_GAP_M", -1.0)
    with pytest.raises(InvalidInputError, match="does not close as a track file's lap must"):
        Track.from_polyline(loop, closed=True)
    with pytest.raises(DataFormatError, match="does not close"):
        load_track(SHIPPED_ROADS / "tight-lap.json")


@pytest.mark.parametrize(
    ("road", "spacing"),
    [("tight-lap", 5.0), ("hairpin-road", 1.0), ("hairpin-road", 10.0)],
)
def test_shipped_roads_sampled_fit_and_round_trip(road, spacing, tmp_path):
    truth = load_track(SHIPPED_ROADS / f"{road}.json")
    c, left, right = sampled(truth, lambda s: np.full_like(s, 3.5), spacing=spacing)
    fitted = Track.from_polyline(c, left, right, closed=truth.closed, name=road)
    assert fitted.source.max_position_error_m < 0.3
    again = load_track(fitted.save(tmp_path / "f.json"))
    s = np.linspace(0.0, fitted.length, 997)
    assert torch.equal(again.curvature(s), fitted.curvature(s))
    assert again.length == fitted.length and again.lane_width_range == fitted.lane_width_range


def test_a_road_crossing_itself_is_measured_against_its_own_branch():
    # a loop-the-loop (radius 20 m), a vertex every metre: where the road crosses itself the
    # whole-road projection found the other branch (0.3 m reported); each vertex is now
    # projected near its own station
    k = 0.05
    truth = Track(
        [
            Segment("straight", 20.0),
            Segment("clothoid", 30.0, 0.0, k),
            Segment("arc", 2 * np.pi / k, k, k),
            Segment("clothoid", 30.0, k, 0.0),
            Segment("straight", 20.0),
        ],
        closed=False,
    )
    s = np.arange(0.0, truth.length, 1.0)
    x, y, _ = (v.numpy() for v in truth.centerline(torch.as_tensor(s)))
    road = Track.from_polyline(np.stack([x, y], 1))
    assert road.source.max_position_error_m < 0.01
