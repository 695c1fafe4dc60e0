"""Bad demonstration data: ``meta.json`` against its declared schema
(``lmpcil/data/schemas/meta.schema.json``), the files' encodings, the lap entries, and the
physical cross-checks of a dataset (speed, ``s`` against time and speed and the track length,
the curvature against the track)."""

from __future__ import annotations

import dataclasses
import gzip
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from lmpcil._io import shipped
from lmpcil.errors import DataFormatError, InvalidInputError
from lmpcil.human import SHIPPED_DEMOS, check_dataset_track, load_dataset, load_lap
from lmpcil.human import demos as D
from lmpcil.paper import SPEED
from lmpcil.road import Segment, Track, load_track
from lmpcil.road import schema as S
from lmpcil.vehicle import VehicleParams

torch.set_num_threads(1)

#: (dataset directory, its track file; None: the shipped lap)
SHIPPED_DATASETS = [(SHIPPED_DEMOS / n, None) for n in ("D1", "D2")] + [
    (shipped("roads", road, n), shipped("roads", f"{road}.json"))
    for road in ("hairpin-road", "tight-lap")
    for n in ("D1", "D2")
]


@pytest.fixture
def ds_dir(tmp_path) -> Path:
    """A copy of the shipped D1 with two laps."""
    dst = tmp_path / "D1"
    dst.mkdir()
    for n in ("lap01.csv", "lap02.csv"):
        shutil.copy(SHIPPED_DEMOS / "D1" / n, dst / n)
    meta = json.loads((SHIPPED_DEMOS / "D1" / "meta.json").read_text())
    meta["laps"] = ["lap01.csv", "lap02.csv"]
    (dst / "meta.json").write_text(json.dumps(meta, indent=2))
    return dst


def _meta(ddir: Path, edit) -> None:
    p = ddir / "meta.json"
    meta = json.loads(p.read_text())
    edit(meta)
    p.write_text(json.dumps(meta))


def _meta_error(ddir: Path, edit) -> str:
    _meta(ddir, edit)
    with pytest.raises(DataFormatError) as info:
        load_dataset(ddir)
    msg = str(info.value)
    assert "demo file" in msg and "meta.json" in msg
    return msg


def _columns(path: Path, edit) -> None:
    """Rewrite a lap file with ``edit(header, array)`` applied to its numbers."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    arr = np.array([[float(v) for v in r.split(",")] for r in lines[1:]])
    edit(header, arr)
    rows = [",".join(f"{v:.9g}" for v in r) for r in arr]
    path.write_text("\n".join([",".join(header), *rows]) + "\n")


def _scale(col: str, factor: float):
    def edit(header, arr):
        arr[:, header.index(col)] *= factor

    return edit


# ============================================================================ shipped data
@pytest.mark.parametrize("ddir", [d for d, _ in SHIPPED_DATASETS], ids=lambda p: str(p)[-20:])
def test_every_shipped_meta_json_validates(ddir: Path) -> None:
    from jsonschema import Draft202012Validator

    meta = json.loads((ddir / "meta.json").read_text(encoding="utf-8"))
    assert list(Draft202012Validator(S.load_schema("meta")).iter_errors(meta)) == []


@pytest.mark.parametrize(("ddir", "tfile"), SHIPPED_DATASETS, ids=lambda p: str(p)[-20:])
def test_every_shipped_dataset_passes_the_cross_checks_with_a_margin(ddir, tfile) -> None:
    ds, tr = load_dataset(ddir), load_track(tfile)
    check_dataset_track(ds, tr)
    check_dataset_track(ds, tr, speed=SPEED)
    for lap in ds.laps:
        k = tr.curvature(torch.as_tensor(lap.s, dtype=torch.float64)).numpy()
        assert np.abs(k - lap["curvature"]).max() < D.CURVATURE_TOL / 1000
        ratio = np.mean(np.diff(lap.s)) / (np.mean(lap["vx"]) * ds.meta["dt_s"])
        assert abs(ratio - 1.0) < 0.05  # the bound is a factor 1.5
        assert lap.s.min() >= 0.0 and lap.s.max() <= tr.length


def test_generated_meta_json_validates(tmp_path) -> None:
    from jsonschema import Draft202012Validator

    from lmpcil.human import generate_demos

    generate_demos(
        tmp_path / "g",
        datasets=("D1",),
        laps=1,
        plant="nonlinear",
        progress=False,
        plots=False,
        max_steps=20,
    )
    meta = json.loads((tmp_path / "g" / "D1" / "meta.json").read_text())
    assert list(Draft202012Validator(S.load_schema("meta")).iter_errors(meta)) == []
    check_dataset_track(load_dataset(tmp_path / "g" / "D1"), load_track())


# ============================================================================ meta.json fields
def test_track_length_not_a_number_names_the_field(ds_dir) -> None:
    msg = _meta_error(ds_dir, lambda m: m["track"].update(length_m="abc"))
    assert "field 'track.length_m'" in msg and "must be a finite number" in msg
    assert "got string 'abc'" in msg


def test_track_closed_as_a_string_is_refused(ds_dir) -> None:
    msg = _meta_error(ds_dir, lambda m: m["track"].update(closed="false"))
    assert "field 'track.closed'" in msg and "true or false" in msg and "'false'" in msg


@pytest.mark.parametrize(
    ("key", "value", "says"),
    [
        ("lane_width_m", 1e308, "must be <= 20"),
        ("lane_width_m", 0.5, "must be >= 1"),
        ("speed_mps", 100.0, "must be <= 70"),
        ("speed_mps", 0.0, "must be >= 0.5"),
        ("dt_s", 0.0, "must be > 0"),
        ("dt_s", 5.0, "must be <= 1"),
        ("dt_s", "0.1", "must be a finite number"),
    ],
)
def test_meta_numbers_out_of_range(ds_dir, key, value, says) -> None:
    msg = _meta_error(ds_dir, lambda m: m.update({key: value}))
    assert f"field {key!r}" in msg and says in msg


def test_unsupported_meta_version_is_refused(ds_dir) -> None:
    msg = _meta_error(ds_dir, lambda m: m.update(version=99))
    assert "field 'version'" in msg and "unsupported version 99, expected 1" in msg


def test_meta_without_version_is_version_1(ds_dir) -> None:
    _meta(ds_dir, lambda m: m.pop("version"))
    assert len(load_dataset(ds_dir).laps) == 2


def test_unknown_meta_key_is_refused(ds_dir) -> None:
    msg = _meta_error(ds_dir, lambda m: m.update(lane_widht_m=4.5))
    assert "field 'lane_widht_m'" in msg and "unknown key" in msg


# ============================================================================ lap entries
@pytest.mark.parametrize("name", ["../../D2/lap01.csv", "sub/lap01.csv", "lap1.csv", "run01.csv"])
def test_lap_entries_must_be_plain_lap_file_names(ds_dir, name) -> None:
    msg = _meta_error(ds_dir, lambda m: m.update(laps=[name]))
    assert "field 'laps[0]'" in msg and "must match the pattern" in msg and "lapNN.csv" in msg


def test_a_lap_linked_out_of_the_dataset_directory_is_refused(ds_dir, tmp_path) -> None:
    other = tmp_path / "D2"
    other.mkdir()
    shutil.copy(SHIPPED_DEMOS / "D2" / "lap01.csv", other / "lap01.csv")
    (ds_dir / "lap03.csv").symlink_to(other / "lap01.csv")
    msg = _meta_error(ds_dir, lambda m: m.update(laps=["lap01.csv", "lap03.csv"]))
    assert "field 'laps[1]'" in msg and "outside the dataset directory" in msg


def test_lap_names_and_numbers_are_unique(ds_dir) -> None:
    msg = _meta_error(ds_dir, lambda m: m.update(laps=["lap01.csv", "lap01.csv"]))
    assert "field 'laps'" in msg and "'lap01.csv' is listed more than once" in msg
    os.replace(ds_dir / "lap02.csv", ds_dir / "lap001.csv")
    msg = _meta_error(ds_dir, lambda m: m.update(laps=["lap01.csv", "lap001.csv"]))
    assert "field 'laps[1]'" in msg and "lap number 1" in msg and "unique" in msg


def test_a_lap_file_without_a_number_loads_alone_but_not_in_a_dataset(ds_dir) -> None:
    os.replace(ds_dir / "lap02.csv", ds_dir / "fast.csv")
    assert load_lap(ds_dir / "fast.csv").number == 0
    msg = _meta_error(ds_dir, lambda m: m.update(laps=["lap01.csv", "fast.csv"]))
    assert "field 'laps[1]'" in msg and "'fast.csv'" in msg


# ============================================================================ encodings
_ENCODINGS = [
    (lambda t: gzip.compress(t.encode("utf-8")), "gzip"),
    (lambda t: t.encode("latin-1"), "latin-1"),
    (lambda t: t.encode("utf-16"), "UTF-16"),
]
_IDS = ["gzip", "latin-1", "utf-16"]


@pytest.mark.parametrize(("encode", "found"), _ENCODINGS, ids=_IDS)
def test_meta_json_not_in_utf8_names_the_encoding_found(ds_dir, encode, found) -> None:
    p = ds_dir / "meta.json"
    meta = json.loads(p.read_text())
    meta["instruction"] = "keep the lane, señor"
    p.write_bytes(encode(json.dumps(meta, ensure_ascii=False)))
    with pytest.raises(DataFormatError) as info:
        load_dataset(ds_dir)
    msg = str(info.value)
    assert "demo file" in msg and "meta.json" in msg and "not UTF-8" in msg and found in msg


@pytest.mark.parametrize(("encode", "found"), _ENCODINGS, ids=_IDS)
def test_lap_csv_not_in_utf8_names_the_encoding_found(ds_dir, encode, found) -> None:
    p = ds_dir / "lap01.csv"
    p.write_bytes(encode(p.read_text() + "# ¿fin?\n"))
    with pytest.raises(DataFormatError) as info:
        load_lap(p)
    msg = str(info.value)
    assert "demo file" in msg and "lap01.csv" in msg and "not UTF-8" in msg and found in msg


def test_byte_order_marks_are_accepted_in_meta_json_and_lap_csv(ds_dir) -> None:
    for n in ("meta.json", "lap01.csv"):
        p = ds_dir / n
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    ds = load_dataset(ds_dir)  # "\ufefftime" is not an unknown column
    assert ds.laps[0].n > 100 and ds.laps[0].t[0] == 0.0


# ============================================================================ speed
def test_vx_in_kmh_is_refused_by_the_s_rate(ds_dir) -> None:
    _columns(ds_dir / "lap01.csv", _scale("vx", 3.6))
    _meta(ds_dir, lambda m: m.update(speed_mps=50.0))
    with pytest.raises(DataFormatError) as info:
        load_dataset(ds_dir)
    msg = str(info.value)
    assert "lap01.csv" in msg and "column 's'" in msg and "'vx'" in msg and "vx in km/h?" in msg


def test_demonstrations_at_another_speed_than_the_car_are_refused(ds_dir) -> None:
    ds = load_dataset(ds_dir)
    fast = dataclasses.replace(ds, meta={**ds.meta, "speed_mps": 50.0})
    with pytest.raises(InvalidInputError) as info:
        check_dataset_track(fast, load_track())
    msg = str(info.value)
    assert "drive at 50 m/s" in msg and "runs at 13.89 m/s" in msg
    assert "km/h written as m/s?" in msg
    assert VehicleParams().vx == pytest.approx(SPEED)
    with pytest.raises(InvalidInputError, match="runs at 27.78 m/s; more than 5% apart"):
        check_dataset_track(ds, load_track(), speed=2 * SPEED)
    check_dataset_track(fast, load_track(), speed=50.0)


def test_vx_differing_from_the_recorded_speed_is_refused(ds_dir) -> None:
    _columns(ds_dir / "lap02.csv", _scale("vx", 1.1))
    with pytest.raises(DataFormatError, match="lap02.csv.*column 'vx'.*recorded 13.89 m/s"):
        load_dataset(ds_dir)


# ============================================================================ s
def test_s_in_km_is_refused_naming_the_rates(ds_dir) -> None:
    _columns(ds_dir / "lap01.csv", _scale("s", 1e-3))
    with pytest.raises(DataFormatError) as info:
        load_dataset(ds_dir)
    msg = str(info.value)
    assert "lap01.csv" in msg and "column 's'" in msg
    assert "advances 0.00139" in msg and "vx * dt = 1.389 m" in msg
    assert "wrong units?" in msg and "s in km?" in msg


def test_s_beyond_the_recorded_track_length_is_refused(ds_dir) -> None:
    def shift(header, arr):
        arr[:, header.index("s")] += 100.0

    _columns(ds_dir / "lap02.csv", shift)
    with pytest.raises(DataFormatError) as info:
        load_dataset(ds_dir)
    msg = str(info.value)
    assert "lap02.csv" in msg and "column 's'" in msg and "outside the track [0, 1200]" in msg
    assert "track.length_m" in msg


def test_s_beyond_the_given_track_is_refused_without_a_record(ds_dir) -> None:
    _meta(ds_dir, lambda m: m.pop("track"))
    ds = load_dataset(ds_dir)
    tight = load_track(shipped("roads", "tight-lap.json"))
    with pytest.raises(InvalidInputError) as info:
        check_dataset_track(ds, tight)
    msg = str(info.value)
    assert "lap01.csv" in msg and "outside the track [0, 978.2" in msg and "'tight-lap'" in msg


# ============================================================================ curvature
def test_a_mirrored_track_is_refused(ds_dir, track) -> None:
    mirrored = Track(
        [Segment(g.kind, g.length, -g.kappa_start, -g.kappa_end) for g in track.segments],
        name="paper-mirrored",
    )
    assert mirrored.length == track.length and mirrored.closed
    ds = load_dataset(ds_dir)
    with pytest.raises(InvalidInputError) as info:
        check_dataset_track(ds, mirrored)
    msg = str(info.value)
    assert "recorded on track 'paper' (1200.000 m, closed lap)" in msg
    assert "'paper-mirrored' (1200.000 m, closed lap)" in msg
    assert "curvature differs" in msg and "mirrored or another road?" in msg and "--track" in msg


def test_another_road_of_the_same_length_is_refused(ds_dir, track) -> None:
    segs = track.segments
    other = Track(segs[2:] + segs[:2], name="paper-rotated")  # the same pieces, shifted
    assert other.length == pytest.approx(track.length, abs=1e-9)
    with pytest.raises(InvalidInputError, match="recorded on track 'paper'.*'paper-rotated'"):
        check_dataset_track(load_dataset(ds_dir), other)


# ============================================================================ names and paths
@pytest.mark.parametrize(
    "name", ["../../../../../tmp/x/ESCAPED", "/tmp/x/ESCAPED", "a/b", "..", "D1\n", "", "é"]
)
def test_a_dataset_name_that_is_not_a_plain_name_is_refused(ds_dir, name) -> None:
    msg = _meta_error(ds_dir, lambda m: m.update(dataset=name))
    # (a pattern in the schema would say "must match the pattern" first)
    assert "field 'dataset'" in msg
    assert "not a plain name" in msg or "must match the pattern" in msg


def test_plain_dataset_names_are_accepted(ds_dir) -> None:
    for name in ("D1", "my-demos_2.v3", "A" * 64):
        _meta(ds_dir, lambda m, n=name: m.update(dataset=n))
        assert load_dataset(ds_dir).name == name
    assert D.name_problem("A" * 65) is not None and D.name_problem(3) is not None


@pytest.mark.parametrize("name", ["../x.csv", "/tmp/lap01.csv", "lap01.csv\n", "lap01.csv/"])
def test_a_lap_entry_that_is_a_path_is_refused(ds_dir, name) -> None:
    (ds_dir.parent / "x.csv").write_text((ds_dir / "lap01.csv").read_text())
    msg = _meta_error(ds_dir, lambda m: m.update(laps=[name]))
    assert "field 'laps[0]'" in msg and "lapNN.csv" in msg
    assert "must match the pattern" in msg or "is not a plain file name" in msg


def test_a_trailing_newline_in_a_lap_entry_passes_the_schema_but_not_the_loader(ds_dir) -> None:
    from jsonschema import Draft202012Validator

    meta = json.loads((ds_dir / "meta.json").read_text())
    meta["laps"] = ["lap01.csv\n"]
    assert list(Draft202012Validator(S.load_schema("meta")).iter_errors(meta)) == []
    msg = _meta_error(ds_dir, lambda m: m.update(laps=["lap01.csv\n"]))
    assert "is not a plain file name lapNN.csv" in msg and "no absolute path" in msg


# ============================================================================ time and kinematics
def test_time_not_starting_at_0_is_refused(ds_dir) -> None:
    def shift(header, arr):
        arr[:, header.index("time")] += 12.3

    _columns(ds_dir / "lap02.csv", shift)
    with pytest.raises(DataFormatError) as info:
        load_lap(ds_dir / "lap02.csv")
    msg = str(info.value)
    assert "lap02.csv" in msg and "column 'time'" in msg and "line 2" in msg
    assert "starts at time 12.3 s" in msg and "restarts at 0" in msg
    with pytest.raises(DataFormatError, match="starts at time 12.3 s"):
        load_dataset(ds_dir)


def test_d_negated_while_x_and_y_are_left_is_refused(ds_dir, track) -> None:
    _columns(ds_dir / "lap02.csv", _scale("d", -1.0))
    with pytest.raises(DataFormatError) as info:
        load_dataset(ds_dir)
    msg = str(info.value)
    assert "lap02.csv" in msg and "column 'd'" in msg and "does not follow" in msg
    assert "d' = vx sin(heading_error) + vy cos(heading_error)" in msg
    assert "negated or scaled" in msg
    # load_lap checks one file alone: the kinematics are checked with the dataset's dt
    assert load_lap(ds_dir / "lap02.csv").n > 100


@pytest.mark.parametrize(
    ("col", "factor"),
    [
        ("heading_error", -1.0),
        ("heading_error", 2.0),
        ("x", -1.0),
        ("y", 0.3048),
        ("psi", -1.0),
        ("yaw_rate", 2.0),
        ("yaw_rate", -1.0),
        ("lateral_acceleration", -1.0),
        ("lateral_acceleration", 1 / 9.81),
        ("curvature", -1.0),
        ("vy", 3.6),
        ("vy", -1.0),
        ("d", 1 / 0.3048),
        ("s", 0.8),
    ],
)
def test_a_column_scaled_or_negated_alone_is_refused_by_the_kinematics(ds_dir, col, factor):
    _columns(ds_dir / "lap01.csv", _scale(col, factor))
    with pytest.raises(DataFormatError) as info:
        load_dataset(ds_dir)
    msg = str(info.value)
    assert "lap01.csv" in msg and "does not follow from the other columns" in msg, msg


def test_psi_wrapped_to_plus_minus_pi_is_refused_naming_the_wrap(ds_dir) -> None:
    def wrap(header, arr):
        j = header.index("psi")
        arr[:, j] = (arr[:, j] + np.pi) % (2 * np.pi) - np.pi

    _columns(ds_dir / "lap01.csv", wrap)
    with pytest.raises(DataFormatError, match="column 'psi'.*wraps by 2 pi.*unwrapped"):
        load_dataset(ds_dir)


def test_x_y_against_the_track_refuse_d_negated(ds_dir, track) -> None:
    ds = load_dataset(ds_dir)
    flipped = dataclasses.replace(
        ds,
        laps=tuple(dataclasses.replace(lap, data={**lap.data, "d": -lap.d}) for lap in ds.laps),
    )
    with pytest.raises(InvalidInputError) as info:
        check_dataset_track(flipped, track)
    msg = str(info.value)
    assert "lap01.csv" in msg and "(x, y) = (" in msg and "d of the wrong sign?" in msg
    assert f"tolerance {D.POSITION_TOL_M:g} m" in msg
    shifted = dataclasses.replace(
        ds,
        laps=tuple(
            dataclasses.replace(lap, data={**lap.data, "x": lap["x"] + 0.3 * np.sin(lap.s)})
            for lap in ds.laps
        ),
    )
    with pytest.raises(InvalidInputError, match="d, x or y changed"):
        check_dataset_track(shifted, track)


def test_the_same_road_placed_elsewhere_is_accepted(ds_dir, track) -> None:
    moved = Track(track.segments, name="paper-moved", x0=120.0, y0=-35.0, psi0=0.7)
    check_dataset_track(load_dataset(ds_dir), moved)
