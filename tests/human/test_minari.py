"""The demonstrations as Minari datasets: an exact round trip (the ``minari`` extra)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("minari")

from lmpcil import _io  # noqa: E402
from lmpcil.cli import main  # noqa: E402
from lmpcil.errors import DataFormatError, InvalidInputError, OutputExistsError  # noqa: E402
from lmpcil.human import SHIPPED_DEMOS, load_dataset  # noqa: E402
from lmpcil.human.minari_io import dataset_id, export_minari, load_minari  # noqa: E402


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("minari") / "root"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Minari's notes on scores it does not compute
        paths = export_minari(SHIPPED_DEMOS, out)
    return out, paths


@pytest.mark.parametrize("name", ["D1", "D2"])
def test_round_trip_is_exact(exported, name):
    out, paths = exported
    back = load_minari(out / "lmpcil" / f"{name}-v0")
    orig = load_dataset(name=name)
    assert back.name == name and back.lane_width == orig.lane_width and back.meta == orig.meta
    assert [lap.number for lap in back.laps] == [lap.number for lap in orig.laps]
    for a, b in zip(back.laps, orig.laps, strict=True):
        assert set(a.data) == set(b.data)
        for col in b.data:
            assert np.array_equal(a.data[col], b.data[col]), col  # bit for bit


def md_of(mds):
    return mds.storage.metadata


def test_episodes_and_metadata_are_what_minari_users_read(exported):
    import minari

    out, _ = exported
    mds = minari.MinariDataset(str(out / "lmpcil" / "D1-v0" / "data"))
    orig = load_dataset(name="D1")
    assert mds.total_episodes == len(orig.laps)
    ep = next(mds.iterate_episodes())
    lap = orig.laps[0]
    # the environment's layout: the state, then the curvature at 7 distances ahead
    assert ep.observations.shape == (lap.n, 13) and ep.actions.shape == (lap.n - 1, 1)
    assert np.array_equal(ep.observations[:, :6], lap.states)
    assert mds.observation_space.shape == (13,) and mds.action_space.shape == (1,)
    assert np.array_equal(ep.actions[:, 0], lap["steering_rate"][:-1])  # within the limit
    assert json.loads(md_of(mds)["lmpcil_observation"])[:7] == [
        "vy",
        "r",
        "s",
        "d",
        "th",
        "delta",
        "kappa(s + 0 m)",
    ]
    assert bool(ep.truncations[-1]) and not np.any(ep.terminations)
    md = mds.storage.metadata
    assert md["lmpcil_lane_width_m"] == 4.5
    assert "HumanDriver" in json.loads(md["lmpcil_driver"])["model"]
    assert json.loads(md["lmpcil_road"])["name"] == orig.meta["track"]["name"]
    assert json.loads(md["lmpcil_car"]) == orig.meta["plant"]


def test_cli_export_refuses_an_existing_out_and_names_foreign_data(tmp_path, capsys, exported):
    out, _ = exported
    rc = main(["demos", "export", "--format", "minari", "--out", str(out)])
    assert rc == 2 and "already exists" in capsys.readouterr().err
    new = tmp_path / "m"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(["demos", "export", "--format", "minari", "--datasets", "D2", "--out", str(new)])
    assert rc == 0 and (new / "lmpcil" / "D2-v0").is_dir()
    assert not (new / "lmpcil" / "D1-v0").exists()
    _io.verify_manifest(new, kind="demos export")
    with pytest.raises(OutputExistsError):
        export_minari(SHIPPED_DEMOS, new)
    with pytest.raises(DataFormatError, match="not a Minari dataset"):
        load_minari(tmp_path)


def test_without_minari_the_extra_is_named():
    code = (
        "import sys; sys.modules['minari'] = None\n"
        "from lmpcil.human.minari_io import load_minari\n"
        "try:\n    load_minari('x')\nexcept ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert "pip install 'lmpcil[minari]'" in out.stdout, out.stderr[-2000:]


# ============================================================================ bad input
def _small(dst: Path, name: str = "D1", laps=("lap01.csv", "lap02.csv"), edit=None) -> Path:
    """A copy of the shipped dataset ``name`` with the given laps, its meta.json edited."""
    dst.mkdir(parents=True)
    for n in laps:
        shutil.copy(SHIPPED_DEMOS / name / n, dst / n)
    meta = json.loads((SHIPPED_DEMOS / name / "meta.json").read_text())
    meta["laps"] = list(laps)
    if edit is not None:
        edit(meta)
    (dst / "meta.json").write_text(json.dumps(meta))
    return dst


def _export(data, out, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return export_minari(data, out, **kw)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A Minari export of two laps of D1 (made once), and the dataset it was made from."""
    base = tmp_path_factory.mktemp("small")
    src = _small(base / "data" / "D1")
    (path,) = _export(src, base / "out")
    return path, load_dataset(src)


@pytest.fixture
def copy(small, tmp_path):
    """A fresh copy of the small export, to damage."""
    dst = tmp_path / "D1-v0"
    shutil.copytree(small[0], dst)
    return dst


def _metadata(ds: Path, edit) -> None:
    p = ds / "data" / "metadata.json"
    md = json.loads(p.read_text())
    edit(md)
    p.write_text(json.dumps(md))


def _column(ds: Path, episode: int, name: str, edit, group: str = "infos") -> None:
    import h5py

    with h5py.File(ds / "data" / "main_data.hdf5", "r+") as f:
        g = f[f"episode_{episode}"] if group == "" else f[f"episode_{episode}/{group}"]
        old = np.array(g[name])
        del g[name]
        new = edit(old)
        if new is not None:
            g.create_dataset(name, data=new)


def _refused(ds: Path, *says: str) -> str:
    with pytest.raises(DataFormatError) as info:
        load_minari(ds)
    msg = str(info.value)
    assert "Minari dataset" in msg and str(ds) in msg, msg
    for s in says:
        assert s in msg, msg
    return msg


def test_the_small_export_round_trips(small, copy):
    _, orig = small
    back = load_minari(copy)
    assert back.name == "D1" and back.meta == orig.meta and len(back.laps) == 2
    for a, b in zip(back.laps, orig.laps, strict=True):
        assert a.number == b.number and a.path.name == b.path.name
        assert all(np.array_equal(a[c], b[c]) for c in b.data)


@pytest.mark.parametrize(
    "name", ["../../x/ESCAPED", "/abs/ESCAPED", "a/b", "..", "D1\n", "", " D1", "x" * 65]
)
def test_a_dataset_name_that_is_not_a_plain_name_is_refused_before_anything_is_written(
    tmp_path, capsys, name
):
    data = _small(tmp_path / "data" / "D1", edit=lambda m: m.update(dataset=name))
    out = tmp_path / "out"
    rc = main(["demos", "export", "--format", "minari", "--data", str(data), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "field 'dataset'" in err, err
    assert "not a plain name" in err or "must match the pattern" in err, err
    assert "Traceback" not in err
    with pytest.raises(DataFormatError, match="field 'dataset'"):
        export_minari(data, out)
    with pytest.raises(DataFormatError, match="field 'dataset'"):
        load_dataset(data)
    # nothing written: not out, not the place the name points to, no partial directory
    assert not out.exists() and not (tmp_path / "x").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]


def test_the_minari_id_is_checked_too(tmp_path):
    with pytest.raises(InvalidInputError, match="not a plain name"):
        dataset_id("../../../tmp/x/ESCAPED")
    assert dataset_id("D1") == "lmpcil/D1-v0"
    # a directory name that cannot be an id (meta.json without "dataset")
    data = _small(tmp_path / "my demos", edit=lambda m: m.pop("dataset"))
    assert load_dataset(data).name == "my demos"
    with pytest.raises(InvalidInputError, match="the directory's.*'my demos'.*not a plain name"):
        export_minari(data, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_cli_refuses_a_dataset_named_twice(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["demos", "export", "--format", "minari", "--datasets", "D1", "D1", "--out", str(out)]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and "names 'D1' twice" in err and "Traceback" not in err, err
    assert not out.exists()
    with pytest.raises(InvalidInputError, match="names 'D2' twice"):
        export_minari(SHIPPED_DEMOS, out, datasets=["D1", "D2", "D2"])


def test_datasets_the_data_does_not_hold_are_refused(tmp_path, capsys):
    d1 = _small(tmp_path / "root" / "D1")
    out = tmp_path / "out"
    rc = main(
        ["demos", "export", "--format", "minari", "--data", str(d1)]
        + ["--datasets", "D2", "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "is the single dataset 'D1', but --datasets names D2" in err, err
    with pytest.raises(InvalidInputError, match="single dataset 'D1'.*names D1 D2"):
        export_minari(d1, out, datasets=["D1", "D2"])
    with pytest.raises(InvalidInputError, match="holds no dataset 'D2'.*it holds D1"):
        export_minari(tmp_path / "root", out, datasets=["D1", "D2"])
    # a directory whose meta.json names another dataset
    _small(tmp_path / "root" / "D3", name="D2", laps=("lap01.csv",))
    with pytest.raises(DataFormatError, match="names the dataset 'D2', not 'D3'"):
        export_minari(tmp_path / "root", out)
    assert not out.exists()
    # what the data holds is exported: the single dataset, or every one under a root
    (path,) = _export(d1, out)
    assert path == out / "lmpcil" / "D1-v0" and load_minari(path).name == "D1"
    shutil.rmtree(tmp_path / "root" / "D3")
    _small(tmp_path / "root" / "D2", name="D2", laps=("lap01.csv",))
    paths = _export(tmp_path / "root", tmp_path / "out2")
    assert [p.name for p in paths] == ["D1-v0", "D2-v0"]


def test_a_minari_dataset_with_a_bad_name_is_refused(copy):
    _metadata(copy, lambda md: md.update(lmpcil_dataset="../../etc"))
    _refused(copy, "'lmpcil_dataset'", "not a plain name")


@pytest.mark.parametrize(
    ("edit", "says"),
    [
        (lambda md: md.update(lmpcil_lap_numbers="[1]"), "1 lap numbers for 2 episodes"),
        (lambda md: md.update(lmpcil_lap_numbers="[1, 2"), "not valid JSON"),
        (lambda md: md.update(lmpcil_lap_numbers="[1, 1]"), "lap number 1 is given twice"),
        (lambda md: md.update(lmpcil_lap_numbers="[-1, 2]"), "lap numbers >= 0"),
        (lambda md: md.update(lmpcil_lap_numbers="[2, 1]"), "are not the numbers of"),
        (lambda md: md.update(lmpcil_lap_numbers=[1, 2]), "expected a JSON text"),
        (lambda md: md.pop("lmpcil_lane_width_m"), "'lmpcil_lane_width_m': missing"),
        (lambda md: md.update(lmpcil_lane_width_m=-4.5), "positive lane width"),
        (lambda md: md.update(lmpcil_lane_width_m=float("nan")), "positive lane width"),
        (lambda md: md.update(lmpcil_lane_width_m="4.5"), "positive lane width"),
        (lambda md: md.update(lmpcil_lane_width_m=8.0), "copies of the lane width disagree"),
        (lambda md: md.update(lmpcil_meta_json="{"), "'lmpcil_meta_json': not valid JSON"),
        (lambda md: md.update(lmpcil_road='{"name": "paper"}'), "'lmpcil_road': differs"),
        (lambda md: md.update(dataset_id="lmpcil/D2-v0"), "'dataset_id'"),
    ],
    ids=[
        "numbers-short",
        "numbers-not-json",
        "numbers-repeated",
        "numbers-negative",
        "numbers-reordered",
        "numbers-not-text",
        "width-missing",
        "width-negative",
        "width-nan",
        "width-string",
        "width-8-vs-4.5",
        "meta-not-json",
        "road-copy",
        "id",
    ],
)
def test_bad_metadata_is_refused_naming_the_field(copy, edit, says):
    _metadata(copy, edit)
    _refused(copy, says)


def test_the_meta_json_copy_is_validated_like_meta_json(copy):
    def width(md):
        meta = json.loads(md["lmpcil_meta_json"])
        meta["lane_width_m"] = 8.0  # disagrees with lmpcil_lane_width_m (4.5)
        md["lmpcil_meta_json"] = json.dumps(meta)

    _metadata(copy, width)
    _refused(copy, "lmpcil_lane_width_m", "4.5 m, but lmpcil_meta_json's lane_width_m is 8 m")

    def laps(md):
        meta = json.loads(md["lmpcil_meta_json"])
        meta["laps"] = ["../lap01.csv", "lap02.csv"]
        md["lmpcil_meta_json"] = json.dumps(meta)

    _metadata(copy, laps)
    _refused(copy, "'lmpcil_meta_json'", "field 'laps[0]'", "must match the pattern")


@pytest.mark.parametrize(
    ("name", "edit", "says"),
    [
        ("curvature", lambda a: None, "column 'curvature': missing column"),
        ("s", lambda a: a[:10], "column 's': 10 samples, but column 'time' has"),
        ("d", lambda a: np.where(np.arange(a.size) == 40, np.nan, a), "sample 40: non-finite"),
        ("vx", lambda a: a * 3.6, "column 'vx'"),
        ("d", lambda a: -a, "column 'd': does not follow from the other columns"),
        ("time", lambda a: a + 5.0, "column 'time': sample 0: the lap starts at time 5 s"),
        ("psi", lambda a: a.astype(np.complex128), "not real numbers"),
        ("extra", lambda a: None, None),
    ],
    ids=["missing", "short", "nan", "kmh", "d-negated", "time-offset", "complex", "none"],
)
def test_bad_columns_are_refused_naming_the_episode_and_column(copy, small, name, edit, says):
    if says is None:  # removing a column that does not exist changes nothing
        assert load_minari(copy).laps[1].n == small[1].laps[1].n
        return
    _column(copy, 1, name, edit)
    msg = _refused(copy, "episode 1 (lap 2)", says)
    assert "Traceback" not in msg


def test_observations_that_differ_from_the_columns_are_refused(copy):
    flip = np.array([1, 1, 1, -1, 1, 1] + [1] * 7)
    _column(copy, 0, "observations", lambda a: a * flip, group="")
    _refused(copy, "episode 0 (lap 1)", "observations hold d =", "copies of the data disagree")


def test_a_curvature_ahead_that_is_not_the_roads_is_refused(copy):
    flip = np.array([1] * 6 + [-1] * 7)
    _column(copy, 0, "observations", lambda a: a * flip, group="")
    _refused(copy, "episode 0 (lap 1)", "hold the curvature", "road of env_spec")


def test_a_dataset_refused_as_csv_is_refused_as_minari(small, tmp_path):
    """The same checks on both paths: a lap edited in the CSV files and the same edit in
    the Minari episode give the same refusal."""
    data = tmp_path / "D1"
    shutil.copytree(small[1].path, data)
    lines = (data / "lap02.csv").read_text().splitlines()
    head = lines[0].split(",")
    j = head.index("d")
    rows = [r.split(",") for r in lines[1:]]
    for r in rows:
        r[j] = repr(-float(r[j]))
    (data / "lap02.csv").write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    with pytest.raises(DataFormatError) as csv_err:
        load_dataset(data)
    ds = tmp_path / "D1-v0"
    shutil.copytree(small[0], ds)
    _column(ds, 1, "d", lambda a: -a)
    _column(ds, 1, "observations", lambda a: a * np.array([1, 1, 1, -1, 1, 1] + [1] * 7), group="")
    _metadata(ds, lambda md: None)
    import h5py

    with h5py.File(ds / "data" / "main_data.hdf5", "r+") as f:  # rewards of the negated d
        w, d = 4.5, np.array(f["episode_1/infos/d"])
        del f["episode_1/rewards"]
        f["episode_1"].create_dataset("rewards", data=1.0 - (2.0 * d[1:] / w) ** 2)
    with pytest.raises(DataFormatError) as minari_err:
        load_minari(ds)
    tail = "column 'd': does not follow from the other columns"
    assert tail in str(csv_err.value) and tail in str(minari_err.value)


def test_vx_in_kmh_is_refused_as_the_csv_reader_refuses_it(copy):
    """As ``human/test_data_checks.py::test_vx_in_kmh_is_refused_by_the_s_rate``: vx in km/h
    and the recorded speed 50 (so that the speed agrees): the s rate gives it away."""
    _column(copy, 0, "vx", lambda a: a * 3.6)

    def speed(md):
        meta = json.loads(md["lmpcil_meta_json"])
        meta["speed_mps"] = 50.0
        md["lmpcil_meta_json"] = json.dumps(meta)

    _metadata(copy, speed)
    _refused(copy, "episode 0 (lap 1)", "column 's'", "'vx'", "vx in km/h?")


def test_cli_exports_the_one_dataset_data_is(tmp_path, capsys):
    d1 = _small(tmp_path / "D1")
    out = tmp_path / "out"
    rc = main(["demos", "export", "--format", "minari", "--data", str(d1), "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0 and "wrote Minari dataset" in text
    assert sorted(p.name for p in (out / "lmpcil").iterdir() if p.is_dir()) == ["D1-v0"]
    assert load_minari(out / "lmpcil" / "D1-v0").laps[0].n == load_dataset(d1).laps[0].n
