"""Roads from CommonRoad scenarios (the ``commonroad`` extra): scenarios that the tests write
with commonroad-io itself, from roads whose curvature and width are known, read back with
:meth:`Track.from_commonroad` and compared with the truth; ``lmpcil lap`` on one.

commonroad-io pins protobuf 3.20.2, which Ray (the ``sweep`` extra) cannot share, so these
tests run in an environment of their own (``.ci/run`` makes it: ``.[commonroad,test]``); in the
main environment they are skipped, and the missing extra's message is tested instead.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from _known_road import ROAD, curvature_error, widening

from lmpcil.errors import InvalidInputError, MissingDependencyError
from lmpcil.road import Segment, Track

HAVE_COMMONROAD = True
try:
    import commonroad  # noqa: F401
except ImportError:
    HAVE_COMMONROAD = False

needs_commonroad = pytest.mark.skipif(not HAVE_COMMONROAD, reason="needs the 'commonroad' extra")


def write_scenario(
    path: Path,
    track: Track,
    width,
    *,
    lanelet_length=50.0,
    spacing=1.0,
    branch=False,
    swap_bounds=(),
) -> list[int]:
    """Write ``track`` as a chain of lanelets (ids 1, 2, ...; closed laps loop back to 1),
    vertices every ``spacing`` m, bounds at ``+-width(s)/2``, coordinates rounded to 0.1 mm
    by the writer. ``branch`` adds lanelet 99 as a second successor of lanelet 1; the
    lanelets in ``swap_bounds`` have their left and right bounds swapped."""
    from commonroad.common.common_lanelet import LaneletType
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.common.util import FileFormat
    from commonroad.planning.planning_problem import PlanningProblemSet
    from commonroad.scenario.lanelet import Lanelet
    from commonroad.scenario.scenario import Scenario, ScenarioID

    urban = {LaneletType.URBAN}
    n_lanelets = max(1, int(round(track.length / lanelet_length)))
    edges = np.linspace(0.0, track.length, n_lanelets + 1)
    ids = list(range(1, n_lanelets + 1))
    lanelets = []
    for k, lid in enumerate(ids):
        m = max(2, int(round((edges[k + 1] - edges[k]) / spacing)) + 1)
        s = np.linspace(edges[k], edges[k + 1], m)
        x, y, psi = (v.numpy() for v in track.centerline(torch.as_tensor(s)))
        nrm = np.stack([-np.sin(psi), np.cos(psi)], 1)
        c = np.stack([x, y], 1)
        half = (0.5 * width(s))[:, None]
        succ = [ids[k + 1]] if k + 1 < len(ids) else ([ids[0]] if track.closed else [])
        pred = [ids[k - 1]] if k > 0 else ([ids[-1]] if track.closed else [])
        if branch and lid == 1:
            succ = [*succ, 99]
        left, right = c + half * nrm, c - half * nrm
        if lid in swap_bounds:
            left, right = right, left
        lanelets.append(Lanelet(left, c, right, lid, pred, succ, lanelet_type=urban))
    if branch:
        end = lanelets[0].center_vertices[-1]
        c = end + np.stack([np.linspace(0, 20, 11), np.linspace(0, -20, 11)], 1)
        lanelets.append(Lanelet(c + [1.75, 0], c, c - [1.75, 0], 99, [1], [], lanelet_type=urban))
    scenario = Scenario(0.1, ScenarioID(country_id="ZAM", map_name="Lmpcil", map_id=1))
    scenario.add_objects(lanelets)
    writer = CommonRoadFileWriter(
        scenario,
        PlanningProblemSet(),
        "lmpcil tests",
        "lmpcil",
        "written by tests/road/test_commonroad.py",
        set(),
        file_format=FileFormat.XML,
    )
    writer.write_to_file(str(path), OverwriteExistingFile.ALWAYS)
    return ids


@pytest.fixture(scope="module")
def open_scenario(tmp_path_factory):
    path = tmp_path_factory.mktemp("cr") / "ZAM_Lmpcil-1.xml"
    truth = Track(ROAD, closed=False)
    ids = write_scenario(path, truth, widening)
    return path, truth, ids


def report(name: str, **values) -> None:
    """With LMPCIL_COMMONROAD_REPORT=FILE, add the measured errors of ``name`` to FILE (JSON),
    for the figures quoted in notes and docs."""
    path = os.environ.get("LMPCIL_COMMONROAD_REPORT")
    if not path:
        return
    p = Path(path)
    data = json.loads(p.read_text()) if p.is_file() else {}
    data[name] = values
    p.write_text(json.dumps(data, indent=2) + "\n")


# --------------------------------------------------------------------------------------------
@needs_commonroad
def test_open_road_recovers_curvature_and_width(open_scenario):
    path, truth, ids = open_scenario
    road = Track.from_commonroad(path, lanelets=ids)
    assert not road.closed
    assert abs(road.length - truth.length) < 0.01
    k_max, k_rms = curvature_error(road, truth)
    # the peak curvature is 0.02 1/m: the fit is within 2.5 % of it everywhere, 0.5 % in RMS
    assert k_max < 5e-4, k_max
    assert k_rms < 1e-4, k_rms
    # the width is exact at the vertices (to the writer's 0.1 mm rounding of each bound) ...
    st, wv = road.lane_width_points
    w_vertex_err = np.abs(wv - widening(st))
    assert w_vertex_err.max() < 3e-4, w_vertex_err.max()
    # ... and linear between them, as the file's bounds are: the true width's kinks (s = 100
    # and 160 m) fall between vertices l = 1.007 m apart, where a line through the neighbouring
    # vertices is off by at most slope * l / 4 = (1/60) * 1.007 / 4 = 4.2 mm
    s = np.linspace(0.0, truth.length, 4000)
    w_err = np.abs(road.lane_width(s).numpy() - widening(s))
    assert w_err.max() < (1.0 / 60.0) * 1.007 / 4 + 3e-4, w_err.max()
    assert road.lane_width_varies
    fit = road.source
    report(
        "open_road",
        curvature_max_error_per_m=k_max,
        curvature_rms_error_per_m=k_rms,
        kappa_peak_per_m=truth.kappa_max,
        width_max_error_m=float(w_err.max()),
        width_vertex_max_error_m=float(w_vertex_err.max()),
        length_error_m=road.length - truth.length,
        max_position_error_m=fit.max_position_error_m,
        vertices=fit.vertices,
        lanelets=len(ids),
    )
    assert fit.lanelets == tuple(ids) and fit.max_position_error_m < 5e-3
    assert fit.lane_width_m[0] == pytest.approx(3.5, abs=2e-3)
    assert fit.lane_width_m[1] == pytest.approx(4.5, abs=2e-3)
    # the start pose is the first centre vertex, heading east
    assert (road.x0, road.y0) == pytest.approx((0.0, 0.0), abs=1e-4)
    assert road.psi0 == pytest.approx(0.0, abs=1e-4)


@needs_commonroad
def test_closed_loop_scenario_is_a_closed_lap(tmp_path):
    from lmpcil.road import load_track

    truth = load_track()
    path = tmp_path / "loop.xml"
    ids = write_scenario(path, truth, lambda s: np.full_like(s, 3.5), lanelet_length=100.0)
    road = Track.from_commonroad(path, route=(1, 1))
    assert road.closed and road.source.lanelets == tuple(ids)
    gap, dpsi = road.closure_error()
    assert gap < 1e-6 and abs(dpsi) < 1e-5  # the heading: near-zero knots snapped to 0
    k_max, k_rms = curvature_error(road, truth)
    report(
        "closed_loop",
        curvature_max_error_per_m=k_max,
        curvature_rms_error_per_m=k_rms,
        kappa_peak_per_m=truth.kappa_max,
        width_m=list(road.lane_width_range),
        closure_gap_m=gap,
        closure_heading_rad=dpsi,
        length_error_m=road.length - truth.length,
        max_position_error_m=road.source.max_position_error_m,
    )
    assert k_max < 5e-4 and k_rms < 1e-4, (k_max, k_rms)
    assert not road.lane_width_varies
    assert road.lane_width_range == pytest.approx((3.5, 3.5), abs=1e-3)
    # without lanelets or route: the single loop is found
    assert Track.from_commonroad(path).source.lanelets == tuple(ids)


@needs_commonroad
def test_route_and_lanelet_choices(open_scenario, tmp_path):
    path, truth, ids = open_scenario
    part = Track.from_commonroad(path, route=(2, 4))
    assert part.source.lanelets == (2, 3, 4)
    assert part.length == pytest.approx(truth.length / 2, abs=0.05)  # 3 of 6 lanelets
    whole = Track.from_commonroad(path)  # one chain: taken whole
    assert whole.source.lanelets == tuple(ids)
    with pytest.raises(InvalidInputError, match="lanelet 4 does not follow lanelet 2"):
        Track.from_commonroad(path, lanelets=[2, 4])
    with pytest.raises(InvalidInputError, match="lanelet 42 is not in the scenario"):
        Track.from_commonroad(path, lanelets=[1, 42])
    with pytest.raises(InvalidInputError, match="no route along lanelet successors from 4 to 2"):
        Track.from_commonroad(path, route=(4, 2))
    with pytest.raises(InvalidInputError, match="do not form a loop"):
        Track.from_commonroad(path, route=(1, 1))
    with pytest.raises(InvalidInputError, match="do not close: lanelet 6 ends"):
        Track.from_commonroad(path, closed=True)
    with pytest.raises(InvalidInputError, match="not both"):
        Track.from_commonroad(path, lanelets=[1], route=(1, 2))
    branched = tmp_path / "branch.xml"
    write_scenario(branched, Track(ROAD, closed=False), widening, branch=True)
    with pytest.raises(InvalidInputError, match="do not form one chain.*99"):
        Track.from_commonroad(branched)
    assert Track.from_commonroad(branched, route=(1, 99)).source.lanelets == (1, 99)


@needs_commonroad
def test_unreadable_scenarios(tmp_path):
    from lmpcil.errors import DataFormatError, MissingFileError

    with pytest.raises(MissingFileError, match="does not exist"):
        Track.from_commonroad(tmp_path / "none.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<commonRoad><lanelet id='1'>")
    with pytest.raises(DataFormatError, match="could not be read by commonroad-io"):
        Track.from_commonroad(bad)
    with pytest.raises(DataFormatError, match="expected '.xml' or '.pb'"):
        Track.from_commonroad(tmp_path / "road.json")


@needs_commonroad
def test_lap_command_drives_a_commonroad_road(open_scenario, tmp_path):
    path, truth, ids = open_scenario
    out = tmp_path / "lap"
    cmd = [sys.executable, "-m", "lmpcil.cli", "lap", "--track", str(path), "--lanelets"]
    cmd += [str(i) for i in ids] + ["--out", str(out), "--no-progress"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "fitted to" in res.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["lane_width_source"] == "track" and metrics["lane_width_m"] is None
    assert metrics["lane_width_range_m"] == pytest.approx([3.5, 4.5], abs=2e-3)
    assert metrics["road_fit"]["lanelets"] == ids
    assert metrics["controllers"]["mpc"]["safety_violations"] == 0
    # the fitted road, read back without commonroad-io, is the road that was driven
    again = Track.load(out / "track.json")
    assert again.length == pytest.approx(metrics["track_length_m"])
    assert again.lane_width_varies


@needs_commonroad
def test_a_lanelet_whose_lane_does_not_contain_its_centreline_is_named(tmp_path):
    path = tmp_path / "swapped.xml"
    ids = write_scenario(path, Track(ROAD, closed=False), widening, swap_bounds=(3,))
    with pytest.raises(InvalidInputError, match=r"wrong way round") as err:
        Track.from_commonroad(path, lanelets=ids)
    assert "of lanelet 3)" in str(err.value) and "swap left and right" in str(err.value)


@needs_commonroad
def test_a_scenario_tighter_than_a_road_is_refused_not_saved_unreadable(tmp_path):
    # a U-turn of radius 0.5 m between two straights, a vertex every 0.1 m: the fit at knots
    # every 2 m cannot follow it (it did, 1 m off, told only in track.source)
    hairpin = Track(
        [
            Segment("straight", 20.0),
            Segment("clothoid", 1.0, 0.0, 2.0),
            Segment("arc", (np.pi - 2.0) / 2.0, 2.0, 2.0),
            Segment("clothoid", 1.0, 2.0, 0.0),
            Segment("straight", 20.0),
        ],
        closed=False,
    )
    path = tmp_path / "hairpin.xml"
    write_scenario(path, hairpin, lambda s: np.full_like(s, 0.8), lanelet_length=15.0, spacing=0.1)
    with pytest.raises(InvalidInputError, match="fit tolerance|fitted curvature") as err:
        Track.from_commonroad(path)
    assert "of lanelet" in str(err.value)
    # with knots every 0.25 m and no smoothing the fit follows it, and finds |kappa| = 2 1/m,
    # more than a track file holds
    with pytest.raises(InvalidInputError, match=r"fitted curvature reaches \+2\.\d+ 1/m"):
        Track.from_commonroad(path, knot_spacing=0.25, smoothing=0.0)


def test_commonroad_is_there_where_required():
    """``.ci/test_commonroad.sh`` (CI) sets LMPCIL_REQUIRE_COMMONROAD=1: there the tests
    above must run, not skip."""
    if os.environ.get("LMPCIL_REQUIRE_COMMONROAD") == "1" and not HAVE_COMMONROAD:
        pytest.fail("LMPCIL_REQUIRE_COMMONROAD=1 but commonroad-io is not importable")


def test_missing_extra_is_named(tmp_path):
    if HAVE_COMMONROAD:
        pytest.skip("commonroad-io is installed")
    with pytest.raises(MissingDependencyError, match=r"lmpcil\[commonroad\]"):
        Track.from_commonroad(tmp_path / "scenario.xml", lanelets=[1])
