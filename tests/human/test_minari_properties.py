"""Random perturbations of a Minari export (hypothesis, derandomized like the layer's suite):
``load_minari`` either refuses the damaged dataset with a clear error
(:class:`~lmpcil.errors.DataFormatError`) or returns a dataset identical to the original (the
perturbation was a no-op: a factor 1, the same value written back).

The export (two laps of D1) is made once per module; each example damages a fresh copy:

* **columns** of an episode (every column of the lap file): scaled by a unit factor (km/h,
  feet, degrees, km, 2, 1/2, 0, 1), negated, a NaN or an infinity written into one sample,
  truncated; the copies Minari users read (observations, actions, rewards) either left (then
  they disagree with the columns) or changed the same way (then only the physical
  cross-checks can see it: the units, the speed, the kinematics of
  :data:`lmpcil.human.demos.KINEMATICS`);
* **metadata**: the lane width (negative, NaN, a string, 8 m, the same), the lane width or
  the speed or the sample period inside ``lmpcil_meta_json``, the lap numbers (short,
  repeated, negative, reordered, not JSON, the same), the dataset's name and id, a field
  deleted.

The steering columns (``steering_angle``, ``steering_rate``) are scaled only by factors that
take them out of their range: no cross-check ties them to the other columns independently of
the car (the car's actuator may lag or saturate), so a steering angle scaled by 2 within its
range cannot be told from a car that steers twice as much.

``N_EXAMPLES`` examples in the default run.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("minari")
hypothesis = pytest.importorskip("hypothesis", reason="the 'dev' extra provides hypothesis")
h5py = pytest.importorskip("h5py")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from lmpcil.errors import DataFormatError, InvalidInputError  # noqa: E402
from lmpcil.human import SHIPPED_DEMOS  # noqa: E402
from lmpcil.human.demos import COLUMNS  # noqa: E402
from lmpcil.human.minari_io import export_minari, load_minari  # noqa: E402

N_EXAMPLES = 250

_STATE = ("vy", "yaw_rate", "s", "d", "heading_error", "steering_angle")
_NAMES = tuple(c.name for c in COLUMNS)
_STEERING = ("steering_angle", "steering_rate")
_FACTORS = (1.0, -1.0, 0.0, 2.0, 0.5, 3.6, 1 / 3.6, 0.3048, 1 / 0.3048, 1e-3, 1e3)
_DEG = 180.0 / math.pi
WIDTH = 4.5


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    """A Minari export of laps 1 and 2 of D1, and what load_minari reads from it."""
    base = tmp_path_factory.mktemp("export")
    data = base / "data" / "D1"
    data.mkdir(parents=True)
    for n in ("lap01.csv", "lap02.csv"):
        shutil.copy(SHIPPED_DEMOS / "D1" / n, data / n)
    meta = json.loads((SHIPPED_DEMOS / "D1" / "meta.json").read_text())
    meta["laps"] = ["lap01.csv", "lap02.csv"]
    (data / "meta.json").write_text(json.dumps(meta))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (path,) = export_minari(data, base / "out")
    return path, load_minari(path)


# ============================================================================ perturbations
def _edit_metadata(ds: Path, edit) -> None:
    p = ds / "data" / "metadata.json"
    md = json.loads(p.read_text())
    edit(md)
    p.write_text(json.dumps(md))


def _replace(group, name: str, data) -> None:
    del group[name]
    group.create_dataset(name, data=data)


def _column_edit(column: str, op: tuple, consistent: bool, episode: int):
    """Change ``column`` of ``episode`` by ``op``: ``("scale", f)``, ``("bad", i, value)``,
    ``("truncate", k)``; with ``consistent`` also the copies (observations, actions,
    rewards) that hold it."""

    def apply(a: np.ndarray) -> np.ndarray:
        if op[0] == "scale":
            return a * op[1]
        if op[0] == "bad":
            b = a.copy()
            b[op[1] % a.size] = op[2]
            return b
        return a[: max(a.size - op[1], 0)]

    def edit(ds: Path) -> None:
        with h5py.File(ds / "data" / "main_data.hdf5", "r+") as f:
            ep = f[f"episode_{episode}"]
            new = apply(np.array(ep["infos"][column]))
            _replace(ep["infos"], column, new)
            if not consistent or op[0] == "truncate":
                return
            if column in _STATE:
                obs = np.array(ep["observations"])
                obs[:, _STATE.index(column)] = new
                _replace(ep, "observations", obs)
            if column == "d":
                _replace(ep, "rewards", 1.0 - (2.0 * new[1:] / WIDTH) ** 2)
            if column == "steering_rate":
                _replace(ep, "actions", new[:-1].reshape(-1, 1))

    return edit


def _meta_json_edit(key: str, value):
    def edit(md: dict) -> None:
        if "lmpcil_meta_json" not in md:  # deleted by an earlier perturbation: nothing to edit
            return
        meta = json.loads(md["lmpcil_meta_json"])
        meta[key] = value
        md["lmpcil_meta_json"] = json.dumps(meta, sort_keys=True)

    return lambda ds: _edit_metadata(ds, edit)


def _field_edit(key: str, value, delete: bool = False):
    def edit(md: dict) -> None:
        if delete:
            md.pop(key, None)
        else:
            md[key] = value

    return lambda ds: _edit_metadata(ds, edit)


def _ops(column: str):
    if column in _STEERING:  # only what takes them out of their range (module docstring)
        scales = st.sampled_from([1.0, 1e3, 1e3 * _DEG]).map(lambda f: ("scale", f))
    else:
        scales = st.sampled_from(_FACTORS + (_DEG,)).map(lambda f: ("scale", f))
    bad = st.tuples(
        st.just("bad"), st.integers(0, 10_000), st.sampled_from([math.nan, math.inf, -math.inf])
    )
    truncate = st.tuples(st.just("truncate"), st.integers(1, 900))
    return st.one_of(scales, bad, truncate)


_columns = st.sampled_from(_NAMES).flatmap(
    lambda c: st.builds(
        lambda op, consistent, ep: (
            f"{c} {op} {'with copies' if consistent else ''} ep{ep}",
            _column_edit(c, op, consistent, ep),
        ),
        _ops(c),
        st.booleans(),
        st.integers(0, 1),
    )
)

_WIDTHS = [WIDTH, -WIDTH, 0.0, math.nan, math.inf, 8.0, "4.5", None, WIDTH + 1e-9]
_NUMBERS = [
    "[1, 2]",
    "[1]",
    "[1, 1]",
    "[-1, 2]",
    "[2, 1]",
    "[1, 2, 3]",
    "[1, 2",
    "[1.0, 2]",
    "[true, 2]",
    "[]",
    "{}",
]
_metadata = st.one_of(
    st.sampled_from(_WIDTHS).map(
        lambda w: (f"lmpcil_lane_width_m={w!r}", _field_edit("lmpcil_lane_width_m", w))
    ),
    st.sampled_from([WIDTH, 8.0, 0.5, 3.0]).map(
        lambda w: (f"meta lane_width_m={w!r}", _meta_json_edit("lane_width_m", w))
    ),
    st.sampled_from([1.0, 3.6, 1 / 3.6, 1.1, 0.9]).map(
        lambda f: (f"meta speed x{f}", _meta_json_edit("speed_mps", 13.888888888888889 * f))
    ),
    st.sampled_from([0.1, 0.2, 0.05, 1.0]).map(
        lambda dt: (f"meta dt_s={dt}", _meta_json_edit("dt_s", dt))
    ),
    st.sampled_from(_NUMBERS).map(
        lambda n: (f"lmpcil_lap_numbers={n}", _field_edit("lmpcil_lap_numbers", n))
    ),
    st.sampled_from(["D1", "D2", "../x", "", "d1"]).map(
        lambda n: (f"lmpcil_dataset={n!r}", _field_edit("lmpcil_dataset", n))
    ),
    st.sampled_from(["lmpcil/D1-v0", "lmpcil/D2-v0", "other/D1-v0"]).map(
        lambda n: (f"dataset_id={n!r}", _field_edit("dataset_id", n))
    ),
    st.sampled_from(
        [
            "lmpcil_dataset",
            "lmpcil_lane_width_m",
            "lmpcil_meta_json",
            "lmpcil_lap_numbers",
            "lmpcil_driver",
            "lmpcil_car",
            "lmpcil_road",
            "lmpcil_format",
        ]
    ).map(lambda k: (f"delete {k}", _field_edit(k, None, delete=True))),
)

_perturbations = st.lists(st.one_of(_columns, _metadata), min_size=1, max_size=2)


def _identical(a, b) -> bool:
    return (
        a.name == b.name
        and a.lane_width == b.lane_width
        and a.meta == b.meta
        and [lap.number for lap in a.laps] == [lap.number for lap in b.laps]
        and all(
            set(x.data) == set(y.data) and all(np.array_equal(x[c], y[c]) for c in y.data)
            for x, y in zip(a.laps, b.laps, strict=True)
        )
    )


@settings(
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
    max_examples=N_EXAMPLES,
)
@given(_perturbations)
def test_a_damaged_export_is_refused_or_identical(export, perturbations):
    path, original = export
    with tempfile.TemporaryDirectory() as tmp:
        ds = Path(tmp) / "D1-v0"
        shutil.copytree(path, ds)
        for _, edit in perturbations:
            edit(ds)
        try:
            back = load_minari(ds)
        except (DataFormatError, InvalidInputError) as exc:
            msg = str(exc)
            assert str(ds) in msg, msg  # names the dataset
            return
    what = [w for w, _ in perturbations]
    assert _identical(back, original), f"accepted and changed: {what}"


_NO_OPS = [
    _column_edit("d", ("scale", 1.0), True, 0),
    _column_edit("curvature", ("scale", 1.0), False, 1),
    _field_edit("lmpcil_lane_width_m", WIDTH),
    _field_edit("lmpcil_lap_numbers", "[1, 2]"),
    _field_edit("lmpcil_dataset", "D1"),
    _field_edit("dataset_id", "lmpcil/D1-v0"),
    _meta_json_edit("lane_width_m", WIDTH),
    _meta_json_edit("dt_s", 0.1),
]


@pytest.mark.parametrize("k", range(len(_NO_OPS)))
def test_no_op_perturbations_give_the_original(export, tmp_path, k):
    """The other side of the property: what changes nothing is accepted, bit for bit."""
    path, original = export
    ds = tmp_path / "D1-v0"
    shutil.copytree(path, ds)
    _NO_OPS[k](ds)
    assert _identical(load_minari(ds), original)
