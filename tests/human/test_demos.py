"""Tests of lmpcil.demos: the shipped demonstrations D1/D2, generation, loading, windows."""

from __future__ import annotations

import itertools
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from lmpcil.errors import (
    DataFormatError,
    InvalidInputError,
    OutputExistsError,
    UnknownOptionError,
)
from lmpcil.human import (
    SHIPPED_DEMOS,
    Dataset,
    WindowDataset,
    dataset_summary,
    generate_demos,
    load_dataset,
    load_lap,
    plot_dataset,
    split_laps,
)
from lmpcil.human.demos import COLUMNS

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def d1() -> Dataset:
    return load_dataset(SHIPPED_DEMOS / "D1")


@pytest.fixture(scope="module")
def d2() -> Dataset:
    return load_dataset(SHIPPED_DEMOS / "D2")


# ============================================================================ shipped data
def test_shipped_datasets_layout(d1, d2, track):
    for ds, width in ((d1, 4.5), (d2, 8.0)):
        assert ds.lane_width == width
        assert len(ds.laps) == 10
        assert [lap.number for lap in ds.laps] == list(range(1, 11))
        assert ds.meta["plant"]["name"] == "commonroad"
        assert ds.meta["dt_s"] == 0.1 and ds.meta["seed"] == 2022
        assert [c["name"] for c in ds.meta["columns"]] == [c.name for c in COLUMNS]
        for lap in ds.laps:
            assert 820 <= lap.n <= 900  # 1200 m at 50 km/h and 10 Hz ~ 864 samples
            assert lap.s[0] < 1.5 and lap.s[-1] > track.length - 1.5
            np.testing.assert_allclose(lap["vx"], 50 / 3.6, atol=0.1)
    assert (SHIPPED_DEMOS / "D1.png").is_file() and (SHIPPED_DEMOS / "D2.png").is_file()


@pytest.mark.parametrize("name", ["D1", "D2"])
def test_no_lane_violation_and_plausible_acceleration(name, d1, d2):
    ds = d1 if name == "D1" else d2
    summ = dataset_summary(ds)
    assert summ["overall"]["violations"] == 0
    half = 0.5 * ds.lane_width
    for lap in ds.laps:
        # the car's centre stays at least 0.5 m inside the edges (its body inside the lane)
        assert np.max(np.abs(lap.d)) < half - 0.5
        assert np.max(np.abs(lap["lateral_acceleration"])) < 4.0
        assert np.max(np.abs(lap["steering_rate"])) <= 0.4 + 1e-9
    assert summ["overall"]["min_tlc_s"] > 1.0


def test_d1_keeps_right_of_center_every_lap(d1):
    means = [float(np.mean(lap.d)) for lap in d1.laps]
    assert all(m < -0.05 for m in means), means
    # and cuts the curves: more left in left curves than on the straights
    for lap in d1.laps:
        left = lap["curvature"] > 0.01
        straight = lap["curvature"] == 0.0
        assert np.mean(lap.d[left]) > np.mean(lap.d[straight]) + 0.2


def test_d2_inner_side_correlates_with_curvature_ahead(d2, track):
    for lap in d2.laps:
        ahead = track.curvature(torch.as_tensor(lap.s + 15.0)).numpy()
        side = np.sign(ahead)
        r = np.corrcoef(lap.d, side)[0, 1]
        assert r > 0.5, (lap.number, r)


def test_d2_anticipates_curve_entry(d2, track):
    """At each clothoid start the driver is already moving toward the inner side.

    On the straight before curve ``c`` (from the previous curve's end to this curve's start)
    the most outer position is reached at least 5 m before the curve starts, and at the start
    the car is already at least 0.2 m further toward the inner side.
    """
    curves = track.curves()
    ends = [c.s_end for c in curves]
    for lap in d2.laps:
        for i, c in enumerate(curves):
            a = ends[i - 1] % track.length if i > 0 else 0.0
            sign = 1.0 if c.kappa_peak > 0 else -1.0
            on_straight = (lap.s >= a) & (lap.s <= c.s_start)
            if i == 0:
                on_straight &= lap.s >= 5.0
            s_st, d_st = lap.s[on_straight], sign * lap.d[on_straight]
            k = int(np.argmin(d_st))
            d_entry = sign * np.interp(c.s_start, lap.s, lap.d)
            assert s_st[k] < c.s_start - 5.0, (lap.number, c.number)
            assert d_entry - d_st[k] > 0.2, (lap.number, c.number, d_entry - d_st[k])


@pytest.mark.parametrize("name", ["D1", "D2"])
def test_laps_are_not_copies(name, d1, d2, track):
    ds = d1 if name == "D1" else d2
    grid = np.linspace(5.0, track.length - 5.0, 1000)
    ds_on_grid = [np.interp(grid, lap.s, lap.d) for lap in ds.laps]
    for a, b in itertools.combinations(ds_on_grid, 2):
        assert np.sqrt(np.mean((a - b) ** 2)) > 0.02
    means = [float(np.mean(lap.d)) for lap in ds.laps]
    assert np.std(means) > 0.01


def test_summary_and_plot(d1, track):
    summ = dataset_summary(d1)
    assert len(summ["laps"]) == 10
    keys = {
        "lap",
        "samples",
        "mean_d",
        "std_d",
        "min_d",
        "max_d",
        "min_tlc_s",
        "max_abs_ay",
        "comfort",
        "violations",
    }
    assert keys <= set(summ["laps"][0])
    json.dumps(summ)
    fig = plot_dataset(d1, track)
    assert len(fig.axes) == 2
    assert len(fig.axes[0].lines) >= 10


# ============================================================================ generation
def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_generation_is_byte_identical_for_a_seed(tmp_path, track):
    kw = dict(
        datasets=("D1", "D2"),
        laps=2,
        plant="nonlinear",
        progress=False,
        max_steps=30,
        track=track,
        plots=False,
    )
    generate_demos(tmp_path / "a", seed=5, **kw)
    generate_demos(tmp_path / "b", seed=5, **kw)
    generate_demos(tmp_path / "c", seed=6, **kw)
    fa, fb, fc = _files(tmp_path / "a"), _files(tmp_path / "b"), _files(tmp_path / "c")
    assert set(fa) == {
        "D1/lap01.csv",
        "D1/meta.json",
        "D1/manifest.json",
        "D2/lap01.csv",
        "D2/meta.json",
        "D2/manifest.json",
    }
    assert fa == fb
    assert fa["D1/lap01.csv"] != fc["D1/lap01.csv"]
    assert fa["D2/lap01.csv"] != fc["D2/lap01.csv"]
    ds = load_dataset(tmp_path / "a" / "D2")
    assert ds.lane_width == 8.0 and ds.laps[0].n == 30


def test_generation_commonroad_is_deterministic(tmp_path, track):
    kw = dict(
        datasets=("D1",),
        laps=1,
        plant="commonroad",
        progress=False,
        max_steps=15,
        track=track,
        plots=False,
    )
    generate_demos(tmp_path / "a", seed=1, **kw)
    generate_demos(tmp_path / "b", seed=1, **kw)
    assert _files(tmp_path / "a") == _files(tmp_path / "b")


def test_generation_removes_stale_laps_and_temporaries(tmp_path, track):
    root = tmp_path / "demos"
    (root / "D1").mkdir(parents=True)
    (root / "D1" / "lap07.csv").write_text("stale")
    kw = dict(
        datasets=("D1",),
        laps=1,
        plant="nonlinear",
        progress=False,
        max_steps=12,
        track=track,
        plots=True,
    )
    with pytest.raises(OutputExistsError, match="already exists.*--overwrite"):
        generate_demos(root, **kw)  # refused before anything is driven
    # a directory that is not an lmpcil output is never replaced, even with --overwrite
    with pytest.raises(OutputExistsError, match="replaces only an lmpcil output"):
        generate_demos(root, overwrite=True, **kw)
    assert sorted(p.name for p in root.rglob("*")) == ["D1", "lap07.csv"]
    (root / "D1" / "lap07.csv").unlink()
    (root / "D1").rmdir()
    generate_demos(root, **kw)
    (root / "D1" / "lap07.csv").write_text("stale")  # a generated dataset, then a stray lap
    paths = generate_demos(root, overwrite=True, **kw)
    names = sorted(p.name for p in root.rglob("*"))
    assert names == ["D1", "D1.png", "lap01.csv", "manifest.json", "meta.json"]
    assert all(p.is_file() for p in paths)


def test_generation_rejects_bad_arguments(tmp_path):
    with pytest.raises(InvalidInputError):
        generate_demos(tmp_path, laps=0)
    with pytest.raises(InvalidInputError):
        generate_demos(tmp_path, seed=-1)
    with pytest.raises(UnknownOptionError):
        generate_demos(tmp_path, datasets=("D9",))


# ============================================================================ loader errors
@pytest.fixture()
def lap_copy(tmp_path) -> Path:
    src = SHIPPED_DEMOS / "D1"
    dst = tmp_path / "D1"
    shutil.copytree(src, dst)
    return dst


def _rewrite(path: Path, edit) -> None:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    rows = [r.split(",") for r in lines[1:]]
    header, rows = edit(header, rows)
    path.write_text("\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n")


def _set(col: str, row: int, value: str):
    def edit(header, rows):
        rows[row][header.index(col)] = value
        return header, rows

    return edit


def _scale(col: str, factor: float):
    def edit(header, rows):
        j = header.index(col)
        for r in rows:
            r[j] = repr(float(r[j]) * factor)
        return header, rows

    return edit


def _drop(col: str):
    def edit(header, rows):
        j = header.index(col)
        return header[:j] + header[j + 1 :], [r[:j] + r[j + 1 :] for r in rows]

    return edit


@pytest.mark.parametrize(
    "edit,column,message",
    [
        (_drop("vy"), "vy", "missing column"),
        (_set("time", 10, "0.5"), "time", "not strictly increasing"),
        (_set("time", 10, "1.05"), "time", "sample period"),
        (_set("d", 20, "nan"), "d", "non-finite"),
        (_set("d", 20, "abc"), "d", "not a number"),
        (_scale("d", 100.0), "d", "outside the plausible range"),
        (_scale("steering_angle", 57.29577951308232 * 20), "steering_angle", "wrong units"),
        (_scale("heading_error", 57.29577951308232 * 20), "heading_error", "outside"),
        (_set("s", 30, "1.0"), "s", "not increasing"),
        (_set("time", 0, "0.05"), "time", "starts at time 0.05 s"),
    ],
)
def test_loader_rejects_corrupted_lap(lap_copy, edit, column, message):
    path = lap_copy / "lap03.csv"
    _rewrite(path, edit)
    with pytest.raises(DataFormatError, match=message) as info:
        load_lap(path)
    assert str(path) in str(info.value)
    assert f"column {column!r}" in str(info.value)
    with pytest.raises(DataFormatError):
        load_dataset(lap_copy)


def test_loader_rejects_unknown_column_and_short_file(lap_copy):
    path = lap_copy / "lap01.csv"
    text = path.read_text().splitlines()
    path.write_text(text[0].replace("vx", "speed") + "\n" + "\n".join(text[1:]) + "\n")
    with pytest.raises(DataFormatError, match="'speed'.*unknown column"):
        load_lap(path)
    path.write_text(text[0] + "\n" + text[1] + "\n")
    with pytest.raises(DataFormatError, match="at least 2 samples"):
        load_lap(path)


def test_dataset_rejects_wrong_speed_and_bad_meta(lap_copy):
    path = lap_copy / "lap02.csv"
    _rewrite(path, _scale("vx", 3.6 / 1.2))  # ~41.7 m/s: within range but not the speed
    with pytest.raises(DataFormatError, match="'vx'.*recorded") as info:
        load_dataset(lap_copy)
    assert str(path) in str(info.value)
    meta = json.loads((lap_copy / "meta.json").read_text())
    meta["lane_width_m"] = -4.5
    (lap_copy / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DataFormatError, match="lane_width_m"):
        load_dataset(lap_copy)
    (lap_copy / "meta.json").unlink()
    with pytest.raises(DataFormatError, match="meta.json"):
        load_dataset(lap_copy)


def test_dataset_rejects_missing_lap(lap_copy):
    (lap_copy / "lap05.csv").unlink()
    with pytest.raises(DataFormatError, match="lap05.csv"):
        load_dataset(lap_copy)


# ============================================================================ windows, split
def test_window_dataset_shapes_and_counts(d1, track):
    laps = d1.laps[:3]
    wd = WindowDataset(laps, window_s=10.0, track=track)
    expected = sum(len(range(0, lap.n - 100, 100)) for lap in laps)
    assert len(wd) == expected
    item = wd[0]
    assert item["x"].shape == (101, 6) and item["x"].dtype == torch.float64
    assert item["d"].shape == (101,) and item["kappa_ahead"].shape == (101, 7)
    assert item["u"].shape == (100,) and item["t"].shape == (101,)
    np.testing.assert_allclose(item["d"].numpy(), laps[0].d[:101])
    np.testing.assert_allclose(
        item["kappa_ahead"][:, 0].numpy(), laps[0]["curvature"][:101], atol=1e-8
    )
    last = wd[len(wd) - 1]
    assert int(last["lap"]) == laps[-1].number
    assert int(last["start"]) + 100 <= laps[-1].n - 1
    short = WindowDataset(laps, window_s=2.0, stride_s=1.0, track=track)
    assert short[0]["x"].shape == (21, 6)
    assert len(short) == sum(len(range(0, lap.n - 20, 10)) for lap in laps)
    loader = torch.utils.data.DataLoader(wd, batch_size=4)
    batch = next(iter(loader))
    assert batch["x"].shape == (4, 101, 6)
    with pytest.raises(IndexError):
        wd[len(wd)]
    with pytest.raises(InvalidInputError):
        WindowDataset([], track=track)


def test_split_laps_is_seeded_and_disjoint(d1):
    tr, va = split_laps(d1.laps, val_fraction=0.2, seed=0)
    tr2, va2 = split_laps(d1.laps, val_fraction=0.2, seed=0)
    assert [lap.number for lap in va] == [lap.number for lap in va2]
    assert len(va) == 2 and len(tr) == 8
    nums_tr, nums_va = {lap.number for lap in tr}, {lap.number for lap in va}
    assert not nums_tr & nums_va and nums_tr | nums_va == set(range(1, 11))
    splits = {tuple(lap.number for lap in split_laps(d1.laps, seed=s)[1]) for s in range(6)}
    assert len(splits) > 1
    _, v3 = split_laps(d1.laps, val_laps=3, seed=1)
    assert len(v3) == 3
    with pytest.raises(InvalidInputError):
        split_laps(d1.laps[:1])
    with pytest.raises(InvalidInputError):
        split_laps(d1.laps, val_laps=10)
