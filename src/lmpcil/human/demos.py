"""Demonstrations D1 and D2: the file format and its validated loading.

The files are made by :func:`lmpcil.human.generate.generate_demos` (the human steering model
driving CommonRoad's car); :mod:`lmpcil.human.windows` cuts them into training windows. The
data card is ``data/README.md``.

File format
-----------
``<root>/<dataset>/lapNN.csv`` (one lap per file, ``NN`` = 01, 02, ...) and
``<root>/<dataset>/meta.json``. Each CSV has one header line with the column names of
:data:`COLUMNS` (in that order) and one row per 0.1 s sample, numbers written with ``%.9g``.
``time`` restarts at 0 in each lap; ``s`` runs from about 0 to the track length. ``meta.json``
holds the lane width, seed, plant, driver and style parameters and the columns with their
units.

Loading
-------
Every file is read as UTF-8 (a byte-order mark accepted; anything else is refused naming the
encoding found). ``meta.json`` is validated against the declared JSON Schema (draft 2020-12)
shipped with the data, ``lmpcil/data/schemas/meta.schema.json`` (types and plausible ranges of
``lane_width_m``, ``speed_mps``, ``dt_s``, ``track``; the supported ``version``, 1 if absent;
lap entries that are plain file names ``lapNN.csv``); its ``dataset``, which becomes part of
paths and ids, must be a plain name (:data:`NAME_PATTERN`). :func:`load_lap` and
:func:`load_dataset` validate everything else (missing or unknown column, unparsable or
non-finite value, value out of the physical range of its unit, ``time`` not starting at 0,
non-monotonic time or wrong sample period, ``s`` not increasing; and per dataset: a lap
outside the dataset directory or repeating a lap number, speed different from the recorded
one, ``s`` not advancing by ``vx * dt``, ``s`` off the recorded track length, columns that
contradict the kinematics, :data:`KINEMATICS`) and raise
:class:`~lmpcil.errors.DataFormatError` naming the file and the column or field. The same
checks (:func:`check_columns`, :func:`check_meta`, :func:`check_laps`) validate a Minari
dataset (:func:`lmpcil.human.load_minari`): a dataset refused as CSV is refused as Minari.
:func:`check_dataset_track` cross-checks a dataset with the track and the car's speed it is
used with (:class:`~lmpcil.errors.InvalidInputError`).
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from .. import metrics
from .._io import read_text, shipped
from ..errors import DataFormatError, InvalidInputError, MissingFileError
from ..mpc.validate import DTYPE, check_option
from ..paper import DT, INSTRUCTION, LANE_WIDTH
from ..road import Track, load_track
from ..road.schema import read_json, validate

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure


FORMAT_NAME = "lmpcil-demos"


FORMAT_VERSION = 1


#: The shipped demonstrations (package data, ``lmpcil/data/demos``).
SHIPPED_DEMOS = shipped("demos")


#: Lane width [m] and the instruction of each dataset (paper, Sec. 4).
DATASETS: dict[str, tuple[float, str]] = {k: (LANE_WIDTH[k], INSTRUCTION[k]) for k in LANE_WIDTH}


_DT = DT


@dataclass(frozen=True)
class Column:
    """A data column: name, unit, meaning and the plausible range checked on loading.

    Attributes
    ----------
    name : str
        Header name.
    unit : str
        SI unit.
    description : str
        Meaning and sign convention.
    lo, hi : float
        Allowed closed range (values outside are a unit or format error).
    """

    name: str
    unit: str
    description: str
    lo: float
    hi: float


#: The columns of every lap file, in order.
COLUMNS: tuple[Column, ...] = (
    Column("time", "s", "time since the lap's first sample (10 Hz)", 0.0, 1.0e4),
    Column("s", "m", "arc length along the centerline", -10.0, 1.0e5),
    Column("d", "m", "lateral offset from the centerline, positive left", -50.0, 50.0),
    Column(
        "heading_error", "rad", "psi - psi_road(s), counter-clockwise positive", -math.pi, math.pi
    ),
    Column("vy", "m/s", "body-frame lateral velocity, positive left", -20.0, 20.0),
    Column("yaw_rate", "rad/s", "yaw rate, counter-clockwise positive", -5.0, 5.0),
    Column("steering_angle", "rad", "front-wheel steering angle, positive left", -1.0, 1.0),
    Column(
        "steering_rate", "rad/s", "front-wheel steering rate held until the next sample", -5.0, 5.0
    ),
    Column("curvature", "1/m", "centerline curvature at s, positive for a left turn", -1.0, 1.0),
    Column("x", "m", "global x of the centre of gravity (east)", -1.0e5, 1.0e5),
    Column("y", "m", "global y of the centre of gravity (north)", -1.0e5, 1.0e5),
    Column("psi", "rad", "global heading, counter-clockwise from x, unwrapped", -1.0e3, 1.0e3),
    Column(
        "lateral_acceleration", "m/s^2", "body-frame lateral acceleration vy' + vx r", -30.0, 30.0
    ),
    Column("vx", "m/s", "body-frame longitudinal speed", 0.5, 70.0),
)


_NAMES = tuple(c.name for c in COLUMNS)


_LAP_RE = re.compile(r"^lap([0-9]{2,})\.csv$")


#: How far a lap's mean advance of ``s`` per sample may differ from ``vx * dt`` (a factor,
#: either way). On the shipped data the lap means lie within 1 % of 1 (single samples within
#: 0.986 .. 1.087: ``s`` is measured on the centerline, the car drives off it); a length in
#: km, a speed in km/h or a length in feet is off by 3.3 to 1000.
S_RATE_FACTOR = 1.5


#: How far a lap's ``s`` may run before 0 or past the track's end [m] (the shipped laps stay
#: within [0, length]; one sample is 1.39 m at the car's speed).
S_MARGIN_M = 2.0


#: The largest difference between a lap's ``curvature`` column and the given track's
#: curvature at the lap's ``s`` [1/m]: 40 000 times what the shipped data shows (2.5e-9 1/m,
#: the column's 9 digits), 1/150 of the paper lap's largest curvature (0.0147 1/m), so a
#: mirrored or different road is refused.
CURVATURE_TOL = 1.0e-4


#: How far the demonstrations' speed may differ from the car's speed (relative).
SPEED_TOL = 0.05


#: What a name read from a data file must look like before it becomes part of a file path or
#: an id (a dataset's name in ``meta.json``, in a Minari dataset's metadata): 1 to 64
#: letters, digits, ``_``, ``.`` or ``-``, starting with a letter or digit, and no ``..``
#: (no folder, no way out of the output directory).
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


#: The kinematic cross-checks of a lap (:func:`check_laps`): each column that is the
#: integral of others (``s``, ``d``, ``heading_error``, ``psi``, ``x``, ``y``) must change
#: per sample as the trapezoidal rule on its rate says, and ``lateral_acceleration`` must be
#: ``vy' + vx * yaw_rate``: ``(name, law, unit, relative tolerance, absolute floor)``. The RMS
#: of the differences over a lap may be at most the relative tolerance times the RMS of the
#: predicted change plus the floor. On the shipped data the largest relative RMS is 0.019
#: (``heading_error``; ``lateral_acceleration`` 0.017, its rate taken by finite differences),
#: on a 5-sample lap 0.067; a column negated is off by 2, a column in other units
#: (km/h, degrees, feet, km) by 0.7 or more.
KINEMATICS: tuple[tuple[str, str, str, float, float], ...] = (
    (
        "s",
        "s' = (vx cos(heading_error) - vy sin(heading_error)) / (1 - curvature d)",
        "m",
        0.1,
        1e-3,
    ),
    ("d", "d' = vx sin(heading_error) + vy cos(heading_error)", "m", 0.1, 1e-3),
    ("heading_error", "heading_error' = yaw_rate - curvature s'", "rad", 0.1, 1e-4),
    ("psi", "psi' = yaw_rate", "rad", 0.1, 1e-4),
    ("x", "x' = vx cos(psi) - vy sin(psi)", "m", 0.1, 1e-3),
    ("y", "y' = vx sin(psi) + vy cos(psi)", "m", 0.1, 1e-3),
    ("lateral_acceleration", "lateral_acceleration = vy' + vx yaw_rate", "m/s^2", 0.25, 0.05),
)


#: The largest distance [m] between a lap's ``(x, y)`` and the point ``(s, d)`` of the track
#: it is checked with (:func:`check_dataset_track`), after the best rigid motion of the road
#: (a track placed elsewhere is the same road): 10 000 times what the shipped data shows
#: (5e-6 m), a thirtieth of the smallest offset D1 keeps; ``d`` negated is off by ``2 |d|``.
POSITION_TOL_M = 0.05


# ============================================================================================
# data containers
# ============================================================================================
@dataclass(frozen=True)
class Lap:
    """One validated lap (numpy float64 arrays of length ``n``; see :data:`COLUMNS`).

    Attributes
    ----------
    path : Path
        Source file.
    number : int
        Lap number (from the file name ``lapNN.csv``; 0 if it has none).
    data : dict of str to numpy.ndarray
        One array per column of :data:`COLUMNS`.
    """

    path: Path
    number: int
    data: dict[str, np.ndarray] = field(repr=False)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.data["time"].size)

    @property
    def t(self) -> np.ndarray:
        """Time [s]."""
        return self.data["time"]

    @property
    def s(self) -> np.ndarray:
        """Arc length [m]."""
        return self.data["s"]

    @property
    def d(self) -> np.ndarray:
        """Lateral offset [m], positive left."""
        return self.data["d"]

    @property
    def states(self) -> np.ndarray:
        """The MPC state ``(vy, r, s, d, th, delta)`` per sample, shape ``(n, 6)``."""
        keys = ("vy", "yaw_rate", "s", "d", "heading_error", "steering_angle")
        return np.stack([self.data[k] for k in keys], axis=1)


@dataclass(frozen=True)
class Dataset:
    """A demonstration dataset: its laps, lane width and metadata.

    Attributes
    ----------
    name : str
        ``"D1"``, ``"D2"`` (the directory name).
    laps : tuple of Lap
        In lap order.
    lane_width : float
        Lane width [m].
    meta : dict
        The contents of ``meta.json``.
    path : Path
        The dataset directory.
    """

    name: str
    laps: tuple[Lap, ...]
    lane_width: float
    meta: dict[str, Any] = field(repr=False)
    path: Path


# ============================================================================================
# loading and validation
# ============================================================================================
def name_problem(name: object) -> str | None:
    """Why ``name`` (read from a data file) cannot become part of a path or an id, or None if
    it can: it must be a string matching :data:`NAME_PATTERN` without ``..``."""
    if not isinstance(name, str):
        return f"must be a string, got {type(name).__name__} {name!r}"
    if NAME_PATTERN.fullmatch(name) is None or ".." in name:
        return (
            f"{name!r} is not a plain name: it becomes part of a file path or an id, so it "
            "must be 1 to 64 letters, digits, '_', '.' or '-', starting with a letter or "
            "digit, with no '..', no '/' and no spaces"
        )
    return None


@dataclass(frozen=True)
class Source:
    """Where a lap's columns come from, for the messages of :func:`check_columns` and
    :func:`check_laps`: a lap file (rows are its lines) or an episode of a Minari dataset
    (rows are sample indices).

    Attributes
    ----------
    label : str
        ``demo file '.../lap03.csv'`` or ``Minari dataset '...', episode 2 (lap 3)``.
    csv : bool
        Rows are lines of a CSV file (header on line 1).
    """

    label: str
    csv: bool = True

    def fail(self, column: str, msg: str) -> DataFormatError:
        """The error for ``column``: the source, the column and ``msg``."""
        return DataFormatError(f"{self.label}: column {column!r}: {msg}")

    def row(self, i: int) -> str:
        """Sample ``i`` (0-based) as the user finds it: ``line i + 2`` or ``sample i``."""
        return f"line {i + 2}" if self.csv else f"sample {i}"


def _csv_source(path: Path) -> Source:
    return Source(f"demo file {str(path)!r}")


def check_columns(src: Source, columns: Any, dt: float = _DT) -> dict[str, np.ndarray]:
    """Check one lap's columns, whatever file they were read from (a lap CSV, a Minari
    episode's infos), and return them as float64 arrays in :data:`COLUMNS` order.

    Every column of :data:`COLUMNS` present and no other; each a one-dimensional array of real
    numbers (not strings, booleans or complex numbers), all of the same length, at least 2
    samples; every value finite and inside its column's range; ``time`` starting at 0,
    strictly increasing and sampled every ``dt``; ``s`` increasing.

    Raises
    ------
    DataFormatError
        ``src.fail(column, why)``: the source, the column, the line or sample and the value.
    """
    if not isinstance(columns, dict):
        raise src.fail("<all>", f"expected the columns {list(_NAMES)}, got {type(columns)}")
    for key in columns:
        if key not in _NAMES:
            raise src.fail(str(key), f"unknown column; expected {list(_NAMES)}")
    for name in _NAMES:
        if name not in columns:
            raise src.fail(name, "missing column")
    data: dict[str, np.ndarray] = {}
    n = -1
    for spec in COLUMNS:
        raw = np.asarray(columns[spec.name])
        if raw.dtype.kind not in "fiu":
            raise src.fail(spec.name, f"not real numbers (array of dtype {raw.dtype})")
        if raw.ndim != 1:
            raise src.fail(spec.name, f"expected one value per sample, got shape {raw.shape}")
        col = raw.astype(np.float64, copy=True)
        if n < 0:
            n = col.size
            if n < 2:
                raise src.fail(spec.name, f"need at least 2 samples, got {n}")
        elif col.size != n:
            raise src.fail(
                spec.name,
                f"{col.size} samples, but column 'time' has {n}: every column has one value "
                "per sample",
            )
        bad = ~np.isfinite(col)
        if bad.any():
            raise src.fail(spec.name, f"{src.row(int(np.argmax(bad)))}: non-finite value (NaN/inf)")
        out = (col < spec.lo) | (col > spec.hi)
        if out.any():
            i = int(np.argmax(out))
            raise src.fail(
                spec.name,
                f"{src.row(i)}: value {col[i]:.6g} {spec.unit} outside "
                f"the plausible range [{spec.lo:g}, {spec.hi:g}] {spec.unit} "
                "(wrong units?)",
            )
        data[spec.name] = col
    t = data["time"]
    if abs(t[0]) > 1e-6:
        raise src.fail(
            "time",
            f"{src.row(0)}: the lap starts at time {t[0]:.6g} s; time restarts at 0 in each "
            "lap (the time since the lap's first sample)",
        )
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise src.fail("time", f"not strictly increasing at {src.row(i + 1)}")
    if np.any(np.abs(steps - dt) > 1e-6):
        i = int(np.argmax(np.abs(steps - dt) > 1e-6))
        raise src.fail(
            "time", f"sample period {steps[i]:.6g} s at {src.row(i + 1)}, expected {dt} s"
        )
    if np.any(np.diff(data["s"]) <= 0):
        i = int(np.argmax(np.diff(data["s"]) <= 0))
        raise src.fail("s", f"not increasing at {src.row(i + 1)} (one lap per file)")
    return data


def load_lap(path: str | Path, dt: float = _DT) -> Lap:
    """Read and validate one lap file.

    Parameters
    ----------
    path : str or Path
        A ``lapNN.csv`` file (format in the module docstring).
    dt : float
        Expected sample period [s] (0.1).

    Returns
    -------
    Lap

    Raises
    ------
    MissingFileError
        If the file does not exist (also a ``FileNotFoundError``).
    DataFormatError
        If the file is not UTF-8 text (a byte-order mark is accepted); on a missing, unknown
        or duplicated column, a short row, an unparsable or non-finite number, a value outside
        its column's range (:data:`COLUMNS`), fewer than 2 samples, ``time`` not starting at
        0, not strictly increasing or not sampled every ``dt``, or ``s`` not increasing
        (:func:`check_columns`); the message names the file and the column.
    """
    p = Path(path)
    if not p.is_file():
        raise MissingFileError(f"demonstration lap file {str(p)!r} does not exist")
    src = _csv_source(p)
    text = read_text(p, "demo file")
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or not rows[0]:
        raise src.fail("<header>", "empty file, expected a header line")
    header = [h.strip() for h in rows[0]]
    seen = set()
    for h in header:
        if h in seen:
            raise src.fail(h, "duplicated column")
        seen.add(h)
        if h not in _NAMES:
            raise src.fail(h, f"unknown column; expected {list(_NAMES)}")
    for name in _NAMES:
        if name not in seen:
            raise src.fail(name, "missing column")
    body = [r for r in rows[1:] if r]
    if len(body) < 2:
        raise src.fail("time", f"need at least 2 samples, got {len(body)}")
    arr = np.empty((len(body), len(header)), dtype=np.float64)
    for i, r in enumerate(body):
        if len(r) != len(header):
            field_name = header[min(len(r), len(header) - 1)]
            raise src.fail(field_name, f"line {i + 2} has {len(r)} fields, expected {len(header)}")
        for j, v in enumerate(r):
            try:
                arr[i, j] = float(v)
            except ValueError:
                raise src.fail(header[j], f"line {i + 2}: not a number: {v!r}") from None
    data = check_columns(src, {h: arr[:, j] for j, h in enumerate(header)}, dt)
    m = _LAP_RE.fullmatch(p.name)
    return Lap(path=p, number=int(m.group(1)) if m else 0, data=data)


def _check_s_rate(src: Source, data: dict[str, np.ndarray], dt: float) -> None:
    """Refuse a lap whose ``s`` does not advance by about ``vx * dt`` per sample (a lap file
    of a dataset, whose ``dt`` is recorded)."""
    ds = float(np.mean(np.diff(data["s"])))
    step = float(np.mean(0.5 * (data["vx"][1:] + data["vx"][:-1]))) * dt
    ratio = ds / step
    if 1.0 / S_RATE_FACTOR <= ratio <= S_RATE_FACTOR:
        return
    if abs(ratio - 1e-3) < 0.2e-3:
        hint = "s in km?"
    elif abs(ratio - 1 / 3.6) < 0.2 / 3.6:
        hint = "vx in km/h?"
    else:
        hint = "s or vx in other units?"
    raise src.fail(
        "s",
        f"advances {ds:.4g} m per sample ({ds / dt:.4g} m/s), but the column 'vx' gives "
        f"vx * dt = {step:.4g} m per sample ({step / dt:.4g} m/s); expected the same within a "
        f"factor {S_RATE_FACTOR:g}, found {ratio:.4g} times it: wrong units? ({hint})",
    )


def _check_kinematics(src: Source, c: dict[str, np.ndarray], dt: float) -> None:
    """Refuse a lap whose columns contradict each other (:data:`KINEMATICS`): a column
    negated or scaled while the others are left, a column in other units."""
    th, vx, vy, r, k = c["heading_error"], c["vx"], c["vy"], c["yaw_rate"], c["curvature"]
    psi = c["psi"]
    scale = 1.0 - k * c["d"]
    if np.any(scale <= 0.0):
        i = int(np.argmax(scale <= 0.0))
        raise src.fail(
            "d",
            f"{src.row(i)}: d = {c['d'][i]:.6g} m lies beyond the centre of the road's "
            f"curvature {k[i]:.6g} 1/m (1 - curvature * d = {scale[i]:.3g} <= 0): d or "
            "curvature in other units or of the wrong sign?",
        )
    sdot = (vx * np.cos(th) - vy * np.sin(th)) / scale

    def inc(rate: np.ndarray) -> np.ndarray:
        return 0.5 * dt * (rate[1:] + rate[:-1])

    pairs = {
        "s": (np.diff(c["s"]), inc(sdot)),
        "d": (np.diff(c["d"]), inc(vx * np.sin(th) + vy * np.cos(th))),
        "heading_error": (np.diff(th), inc(r - k * sdot)),
        "psi": (np.diff(psi), inc(r)),
        "x": (np.diff(c["x"]), inc(vx * np.cos(psi) - vy * np.sin(psi))),
        "y": (np.diff(c["y"]), inc(vx * np.sin(psi) + vy * np.cos(psi))),
        "lateral_acceleration": (c["lateral_acceleration"], np.gradient(vy, dt) + vx * r),
    }
    for name, law, unit, tol, floor in KINEMATICS:
        obs, pred = pairs[name]
        err = obs - pred
        rms_err = float(np.sqrt(np.mean(err**2)))
        rms_pred = float(np.sqrt(np.mean(pred**2)))
        if rms_err <= tol * rms_pred + floor:
            continue
        i = int(np.argmax(np.abs(err)))
        per = "" if name == "lateral_acceleration" else " change per sample"
        row = src.row(i if name == "lateral_acceleration" else i + 1)
        hint = "a column negated or scaled while the others were left, or in other units?"
        if name in ("psi", "heading_error") and abs(abs(obs[i]) - 2 * math.pi) < 0.5:
            hint = f"{name} wraps by 2 pi at {row}: write it unwrapped"
        raise src.fail(
            name,
            f"does not follow from the other columns: its{per} is {_rms(obs):.4g} {unit} "
            f"(RMS), the law {law} gives {rms_pred:.4g} {unit}, and they differ by "
            f"{rms_err:.4g} {unit} (RMS; allowed {tol:.0%} + {floor:g} {unit}), most at "
            f"{row}: {obs[i]:.6g} against {pred[i]:.6g} {unit}; {hint}",
        )


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2)))


def _s_margin(speed: float, dt: float) -> float:
    """How far ``s`` may leave ``[0, length]`` [m]: :data:`S_MARGIN_M`, or two samples."""
    return max(S_MARGIN_M, 2.0 * speed * dt)


def _check_s_range(lap: Lap, length: float, margin: float, src: Source | None = None) -> str | None:
    """Why ``lap``'s ``s`` leaves ``[-margin, length + margin]`` (None if it does not)."""
    s = lap.s
    out = (s < -margin) | (s > length + margin)
    if not out.any():
        return None
    i = int(np.argmax(out))
    row = src.row(i) if src is not None else f"line {i + 2}"
    return (
        f"{row}: s = {s[i]:.6g} m lies outside the track [0, {length:.6g}] m "
        f"(margin {margin:g} m; one lap per file, s restarting at 0 on each lap)"
    )


def check_laps(meta: dict[str, Any], laps: Any) -> None:
    """The cross-checks of a dataset's laps against its ``meta.json`` and against physics, the
    same for every format the laps were read from (:func:`load_dataset` for the CSV files,
    :func:`lmpcil.human.load_minari` for a Minari dataset), after :func:`check_columns`.

    For each lap: its speed ``vx`` is the recorded ``speed_mps`` (within :data:`SPEED_TOL`);
    ``s`` advances by ``vx * dt`` per sample (within a factor :data:`S_RATE_FACTOR`: ``s``
    in km, ``vx`` in km/h); ``s`` stays within ``[0, length]`` of the recorded
    ``track.length_m`` (give or take :data:`S_MARGIN_M` or two samples); and the columns
    follow the kinematics (:data:`KINEMATICS`: ``d`` negated or scaled while ``x``, ``y``,
    ``heading_error`` were left, ``psi`` wrapped, a column in other units).

    Parameters
    ----------
    meta : dict
        The dataset's ``meta.json``, validated against its schema.
    laps : sequence of (Source, Lap)
        The laps and where they were read from.

    Raises
    ------
    DataFormatError
        Naming the source, the column and what was found.
    """
    speed = float(meta["speed_mps"])
    dt = float(meta["dt_s"])
    rec = meta.get("track", {})
    for src, lap in laps:
        vx = lap["vx"]
        err = np.abs(vx - speed)
        if np.any(err > SPEED_TOL * speed):
            i = int(np.argmax(err))
            raise src.fail(
                "vx",
                f"{src.row(i)}: speed {vx[i]:.4g} m/s differs from the "
                f"recorded {speed:.4g} m/s by more than {SPEED_TOL:.0%}",
            )
        _check_s_rate(src, lap.data, dt)
        if "length_m" in rec:
            why = _check_s_range(lap, float(rec["length_m"]), _s_margin(speed, dt), src)
            if why is not None:
                raise src.fail("s", f"{why}; the length is meta.json's track.length_m")
        _check_kinematics(src, lap.data, dt)


def dataset_dir(data: str | Path, experiment: str) -> Path:
    """The dataset directory for ``experiment``: ``data`` itself if it holds ``meta.json``, else
    its ``D2/`` (for an experiment named ``"d2-..."``) or ``D1/`` subdirectory (a root holding
    both)."""
    root = Path(data)
    if (root / "meta.json").exists():
        return root
    sub = root / ("D2" if experiment.startswith("d2") else "D1")
    if (sub / "meta.json").exists():
        return sub
    raise InvalidInputError(f"--data {data}: no meta.json there nor in {sub}")


def check_meta(meta: Any, bad: Any) -> None:
    """Validate a dataset's ``meta.json`` content: the declared schema
    (``lmpcil/data/schemas/meta.schema.json``), a ``dataset`` name that can be part of a path
    or an id (:func:`name_problem`), lap entries that are plain file names ``lapNN.csv`` (no
    folder, no ``..``, not absolute) with unique lap numbers. ``bad(field, msg)`` makes the
    error (:class:`~lmpcil.errors.DataFormatError` naming the file and the field)."""
    validate(meta, "meta", bad)
    if "dataset" in meta:
        why = name_problem(meta["dataset"])
        if why is not None:
            raise bad("dataset", why)
    numbers: dict[int, str] = {}
    for k, n in enumerate(meta["laps"]):
        # the schema's pattern is searched (a trailing newline passes); the whole name here
        m = _LAP_RE.fullmatch(n) if isinstance(n, str) else None
        if m is None or Path(n).name != n or Path(n).is_absolute():
            raise bad(
                f"laps[{k}]",
                f"lap file {n!r} is not a plain file name lapNN.csv in the dataset directory "
                "(no folder, no '..', no absolute path)",
            )
        number = int(m.group(1))
        if number in numbers:
            raise bad(
                f"laps[{k}]",
                f"lap file {n!r} has lap number {number}, as {numbers[number]!r} has; "
                "lap numbers must be unique",
            )
        numbers[number] = n


def lap_number(name: str) -> int:
    """The lap number of a lap file name ``lapNN.csv`` (0 if it has none)."""
    m = _LAP_RE.fullmatch(name)
    return int(m.group(1)) if m else 0


def load_dataset(directory: str | Path | None = None, name: str | None = None) -> Dataset:
    """Read and validate a dataset directory (``meta.json`` and ``lapNN.csv``).

    Parameters
    ----------
    directory : str or Path, optional
        The dataset directory, e.g. ``data/demos/D1``; if omitted, the shipped dataset
        ``name`` under :data:`SHIPPED_DEMOS`.
    name : str, optional
        ``"D1"`` or ``"D2"`` when ``directory`` is omitted.

    Returns
    -------
    Dataset

    Raises
    ------
    DataFormatError
        If ``meta.json`` is missing, not UTF-8 or not JSON, or does not follow the declared
        schema ``lmpcil/data/schemas/meta.schema.json`` (the message names the field as a path,
        ``track.length_m``, ``laps[0]``, and what was expected); if its ``dataset`` is not a
        plain name (:func:`name_problem`: it becomes part of paths and ids); if a lap it lists
        is missing, is not a plain name ``lapNN.csv`` inside the dataset directory or repeats
        a lap number (:func:`check_meta`); if any lap file is invalid (:func:`load_lap`); or if
        the laps fail the cross-checks of :func:`check_laps` (speed, ``s`` against ``vx * dt``
        and the recorded track length, the kinematics of the columns).
    """
    if directory is None:
        if name is None:
            raise InvalidInputError("give a dataset directory or a dataset name ('D1', 'D2')")
        check_option(name, tuple(DATASETS), "dataset")
        directory = SHIPPED_DEMOS / name
    ddir = Path(directory)
    mpath = ddir / "meta.json"
    if not mpath.is_file():
        raise DataFormatError(f"dataset {str(ddir)!r}: missing meta.json")

    def bad(key: str, msg: str) -> DataFormatError:
        return DataFormatError(f"demo file {str(mpath)!r}: field {key!r}: {msg}")

    meta = read_json(mpath, "demo file")
    check_meta(meta, bad)
    root = ddir.resolve()
    dt = float(meta["dt_s"])
    laps = []
    for k, n in enumerate(meta["laps"]):
        lp = ddir / n  # a plain name lapNN.csv (check_meta): no folder, no '..'
        if lp.resolve().parent != root:  # a link out of the dataset directory
            raise bad(
                f"laps[{k}]",
                f"lap file {n!r} resolves to {str(lp.resolve())!r}, outside the dataset "
                f"directory {str(root)!r}",
            )
        if not lp.is_file():
            raise bad(f"laps[{k}]", f"lap file {n!r} is missing")
        laps.append(load_lap(lp, dt=dt))
    check_laps(meta, [(_csv_source(lap.path), lap) for lap in laps])
    return Dataset(
        name=str(meta.get("dataset", ddir.name)),
        laps=tuple(laps),
        lane_width=float(meta["lane_width_m"]),
        meta=meta,
        path=ddir,
    )


# ============================================================================================
# summary and plot
# ============================================================================================
def check_dataset_track(dataset: Dataset, track: Track, speed: float | None = None) -> None:
    """Check that ``track`` is the road ``dataset`` was recorded on, and ``speed`` the speed.

    ``meta.json`` records the track's name, length and (for an open road) ``closed: false``;
    the length and the kind must match (the name may differ: it defaults to a file's stem).
    Each lap's ``s`` must lie on the track (``[0, length]``, give or take :data:`S_MARGIN_M`
    or two samples) and its
    ``curvature`` column must be the track's curvature at ``s`` (within
    :data:`CURVATURE_TOL`): a mirrored road or another road of the same length is refused.
    Each lap's ``(x, y)`` must be the track's point at its ``(s, d)`` (within
    :data:`POSITION_TOL_M`, the road moved rigidly to fit: a track placed elsewhere is the
    same road): ``d`` negated or changed while ``x``, ``y`` were left is refused.
    The recorded ``speed_mps`` must be the car's speed (within 5 %): the policies are
    trained and evaluated on a car driving at ``speed``. Training or evaluating on another
    road, or at another speed, would compare the policy's closed loop with a human who drove
    different curves.

    Parameters
    ----------
    dataset : Dataset
        The demonstrations (:func:`load_dataset`).
    track : Track
        The road the policies are trained or evaluated on.
    speed : float, optional
        The car's constant longitudinal speed [m/s] (default
        :attr:`lmpcil.vehicle.VehicleParams.vx`, :data:`lmpcil.paper.SPEED`).

    Raises
    ------
    InvalidInputError
        Naming the dataset, the road it was recorded on and the road given, and what to pass;
        or the two speeds.
    """
    speed = _car_speed(speed)
    how = (
        'pass the dataset\'s track file (--track FILE on the command line, track = "FILE" in '
        "a sweep file's [sweep] table, track=load_track(FILE) in Python)"
    )
    recorded = _check_recorded_track(dataset, track, how)
    given = f"the track given, {track.name!r} ({track.length:.3f} m, {_kind(track.closed)})"
    _check_recorded_speed(dataset, speed)
    _check_laps_on_track(dataset, track, speed, f"was recorded on {recorded}", given, how)
    why = _position_problem(dataset, track)
    if why is not None:
        raise InvalidInputError(
            f"dataset {dataset.name} ({dataset.path}), recorded on {recorded}: {why}; the "
            "columns s, d, x, y of a lap must describe the same positions on the road"
        )


def _car_speed(speed: float | None) -> float:
    """The car's speed [m/s] of :func:`check_dataset_track`: ``speed`` checked, or the
    model's."""
    if speed is None:
        from ..vehicle import VehicleParams

        return float(VehicleParams().vx)
    if (
        isinstance(speed, bool)
        or not isinstance(speed, (int, float))
        or not (math.isfinite(speed) and speed > 0)
    ):
        raise InvalidInputError(f"speed must be a positive number [m/s], got {speed!r}")
    return float(speed)


def _kind(closed: bool) -> str:
    return "closed lap" if closed else "open road"


def _check_recorded_track(dataset: Dataset, track: Track, how: str) -> str:
    """The road ``meta.json`` records (its length and kind checked against ``track``'s), as
    words for the messages."""
    rec = dataset.meta.get("track")
    rec = rec if isinstance(rec, dict) else {}
    name = rec.get("name", "?")
    if "length_m" not in rec:
        return "a track its meta.json does not name"
    length = float(rec["length_m"])
    closed = rec.get("closed", True) is not False
    recorded = f"track {name!r} ({length:.3f} m, {_kind(closed)})"
    if abs(length - float(track.length)) > 1e-6 * max(1.0, length) or closed != track.closed:
        raise InvalidInputError(
            f"dataset {dataset.name} ({dataset.path}) was recorded on {recorded}, but the "
            f"track given is {track.name!r} ({track.length:.3f} m, {_kind(track.closed)}); "
            f"{how}"
        )
    return recorded


def _check_recorded_speed(dataset: Dataset, speed: float) -> None:
    """``meta.json``'s ``speed_mps`` (when given) within :data:`SPEED_TOL` of ``speed``."""
    rec_speed = dataset.meta.get("speed_mps")
    if not isinstance(rec_speed, (int, float)) or isinstance(rec_speed, bool):
        return
    if abs(float(rec_speed) - speed) > SPEED_TOL * speed:
        ratio = float(rec_speed) / speed
        if abs(ratio - 3.6) < SPEED_TOL * 3.6:
            hint = "km/h written as m/s?"
        elif abs(ratio - 1 / 3.6) < SPEED_TOL / 3.6:
            hint = "m/s written as km/h?"
        else:
            hint = f"more than {SPEED_TOL:.0%} apart: demonstrations of another car?"
        raise InvalidInputError(
            f"dataset {dataset.name} ({dataset.path}): the demonstrations drive at "
            f"{float(rec_speed):.4g} m/s (meta.json's speed_mps) but the car model runs at "
            f"{speed:.4g} m/s; {hint} The policies learn from demonstrations driven at the "
            "car's speed (lmpcil.vehicle.VehicleParams.vx): record them at that speed"
        )


def _check_laps_on_track(
    dataset: Dataset, track: Track, speed: float, recorded: str, given: str, how: str
) -> None:
    """Each lap's ``s`` on the track and its ``curvature`` column the track's
    (:data:`CURVATURE_TOL`); ``recorded`` says where the dataset was recorded."""
    dt = float(dataset.meta.get("dt_s", DT))
    margin = _s_margin(speed, dt)
    for lap in dataset.laps:
        why = _check_s_range(lap, float(track.length), margin)
        if why is not None:
            raise InvalidInputError(
                f"dataset {dataset.name} ({dataset.path}) {recorded}, but lap "
                f"{lap.path.name}, {why}, is not on {given}; {how}"
            )
        s = torch.as_tensor(lap.s, dtype=DTYPE)
        err = np.abs(track.curvature(s).numpy() - lap["curvature"])
        if err.size and float(err.max()) > CURVATURE_TOL:
            i = int(np.argmax(err))
            raise InvalidInputError(
                f"dataset {dataset.name} ({dataset.path}) {recorded}, but its "
                f"curvature differs from that of {given}: lap {lap.path.name} line {i + 2}, "
                f"s = {lap.s[i]:.1f} m: recorded {lap['curvature'][i]:.6g} 1/m, the track has "
                f"{float(track.curvature(lap.s[i])):.6g} 1/m (tolerance {CURVATURE_TOL:g} 1/m; "
                f"a mirrored or another road?); {how}"
            )


def _rigid_fit(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Distances from the points ``p`` to ``q`` moved by the rigid motion (a rotation and a
    translation, no reflection) that fits them best (least squares)."""
    mq, mp = q.mean(axis=0), p.mean(axis=0)
    u, _, vt = np.linalg.svd((q - mq).T @ (p - mp))
    sign = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, sign]) @ u.T
    return np.asarray(np.hypot(*((q - mq) @ rot.T + mp - p).T))


def _position_problem(dataset: Dataset, track: Track) -> str | None:
    """Why the laps' ``(x, y)`` are not the track's points ``(s, d)`` (within
    :data:`POSITION_TOL_M`, after the best rigid motion of all laps together), or None."""
    if not dataset.laps:
        return None
    with torch.no_grad():

        def points(sign: float) -> np.ndarray:
            s = torch.as_tensor(np.concatenate([lap.s for lap in dataset.laps]), dtype=DTYPE)
            d = torch.as_tensor(np.concatenate([lap.d for lap in dataset.laps]), dtype=DTYPE)
            x, y, _ = track.to_cartesian(s, sign * d)
            return np.stack([x.numpy(), y.numpy()], axis=1)

        p = np.concatenate([np.stack([lap["x"], lap["y"]], axis=1) for lap in dataset.laps])
        dist = _rigid_fit(points(1.0), p)
    if float(dist.max()) <= POSITION_TOL_M:
        return None
    i = int(np.argmax(dist))
    for lap in dataset.laps:
        if i < lap.n:
            break
        i -= lap.n
    flipped = float(_rigid_fit(points(-1.0), p).max())
    hint = (
        f"with d negated they would lie within {flipped:.3g} m: d of the wrong sign?"
        if flipped <= POSITION_TOL_M
        else "d, x or y changed, or in other units?"
    )
    return (
        f"lap {lap.path.name} line {i + 2}: (x, y) = ({lap['x'][i]:.6g}, {lap['y'][i]:.6g}) m "
        f"lies {float(dist.max()):.3g} m from the track's point at s = {lap.s[i]:.6g} m, "
        f"d = {lap.d[i]:.6g} m (tolerance {POSITION_TOL_M:g} m, the road moved rigidly to fit "
        f"the laps best); {hint}"
    )


def dataset_summary(dataset: Dataset) -> dict[str, Any]:
    """Key numbers of a dataset, per lap and overall (JSON-ready).

    Per lap: ``mean_d``, ``std_d``, ``min_d``, ``max_d`` [m], ``min_tlc_s`` (straight-line
    TLC with ``vy``, :func:`lmpcil.metrics.min_time_to_lane_crossing`), ``max_abs_ay``
    [m/s^2], ``comfort`` (``int a_y^2 dt`` [m^2/s^3]), ``violations`` (samples with
    ``|d| > w/2``), ``samples``. Overall: the same over all laps plus the spread (std) of the
    per-lap means.
    """
    w = dataset.lane_width
    per = []
    for lap in dataset.laps:
        d, th, vy, vx = lap.d, lap["heading_error"], lap["vy"], lap["vx"]
        ay = lap["lateral_acceleration"]
        per.append(
            {
                "lap": lap.number,
                "samples": lap.n,
                "mean_d": float(np.mean(d)),
                "std_d": float(np.std(d)),
                "min_d": float(np.min(d)),
                "max_d": float(np.max(d)),
                "min_tlc_s": float(metrics.min_time_to_lane_crossing(d, th, vx, w, vy)),
                "max_abs_ay": float(np.max(np.abs(ay))),
                "comfort": float(metrics.comfort(ay).integral_ay2),
                "violations": int(metrics.safety(d, w).violations),
            }
        )
    means = np.array([p["mean_d"] for p in per])
    all_d = np.concatenate([lap.d for lap in dataset.laps])
    return {
        "dataset": dataset.name,
        "lane_width": w,
        "laps": per,
        "overall": {
            "mean_d": float(np.mean(all_d)),
            "std_d": float(np.std(all_d)),
            "std_of_lap_means": float(np.std(means)),
            "min_d": float(np.min(all_d)),
            "max_d": float(np.max(all_d)),
            "min_tlc_s": float(min(p["min_tlc_s"] for p in per)),
            "max_abs_ay": float(max(p["max_abs_ay"] for p in per)),
            "violations": int(sum(p["violations"] for p in per)),
        },
    }


def plot_dataset(dataset: Dataset, track: Track | None = None) -> Figure:
    """``d`` over ``s`` for all laps with the lane edges, the curvature beneath.

    Parameters
    ----------
    dataset : Dataset
        The data.
    track : Track, optional
        For the curvature panel (default :func:`lmpcil.road.load_track`).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    track = load_track() if track is None else track
    fig = Figure(figsize=(10, 5.5), constrained_layout=True)
    ax, axk = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    cmap = colormaps["viridis"]
    n = len(dataset.laps)
    for i, lap in enumerate(dataset.laps):
        ax.plot(
            lap.s,
            lap.d,
            lw=0.9,
            color=cmap(i / max(n - 1, 1)),
            label=f"lap {lap.number}" if n <= 12 else None,
        )
    half = 0.5 * dataset.lane_width
    for edge in (half, -half):
        ax.axhline(edge, color="k", lw=1.5)
    ax.axhline(0.0, color="0.5", lw=0.8, ls="--")
    ax.set_ylim(-half - 0.4, half + 0.4)
    ax.set_ylabel("d (m, + left)")
    summ = dataset_summary(dataset)["overall"]
    ax.set_title(
        f"{dataset.name}: lane {dataset.lane_width:g} m, {n} laps; mean d "
        f"{summ['mean_d']:+.2f} m, min TLC {summ['min_tlc_s']:.2f} s, "
        f"max |a_y| {summ['max_abs_ay']:.2f} m/s$^2$"
    )
    ax.legend(loc="upper right", fontsize=7, ncol=5)
    sg = np.linspace(0.0, track.length, 2401)
    axk.plot(sg, track.curvature(torch.as_tensor(sg, dtype=DTYPE)).numpy() * 1e3, color="k")
    axk.axhline(0.0, color="0.5", lw=0.8, ls="--")
    axk.set_ylabel("kappa (1/km)")
    axk.set_xlabel("s (m)")
    axk.set_xlim(0.0, track.length)
    return fig


__all__ = [
    "COLUMNS",
    "Column",
    "DATASETS",
    "Dataset",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "KINEMATICS",
    "Lap",
    "NAME_PATTERN",
    "POSITION_TOL_M",
    "SHIPPED_DEMOS",
    "Source",
    "check_columns",
    "check_dataset_track",
    "check_laps",
    "check_meta",
    "dataset_dir",
    "dataset_summary",
    "load_dataset",
    "lap_number",
    "load_lap",
    "name_problem",
    "plot_dataset",
]
