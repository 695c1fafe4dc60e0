"""Demonstrations D1 and D2: generation, file format, validated loading and windowing.

The paper's human demonstrations are not public. :func:`generate_demos` makes stand-ins with
the human steering model of :mod:`lmpcil.driver` driving CommonRoad's multi-body car
(:class:`~lmpcil.plant.CommonRoadPlant`), never the MPC: D1 (lane 4.5 m, "just keep the
lane") and D2 (lane 8 m, "keep the inner radius of the curves"), 10 laps each at 50 km/h.
The data card is ``data/README.md``.

File format
-----------
``<root>/<dataset>/lapNN.csv`` (one lap per file, ``NN`` = 01, 02, ...) and
``<root>/<dataset>/meta.json``. Each CSV has one header line with the column names of
:data:`COLUMNS` (in that order) and one row per 0.1 s sample, numbers written with ``%.9g``.
``time`` restarts at 0 in each lap; ``s`` runs from about 0 to the track length. ``meta.json``
holds the lane width, seed, plant, driver and style parameters and the columns with their
units (:func:`generate_demos`).

Loading
-------
:func:`load_lap` and :func:`load_dataset` validate everything (missing or unknown column,
unparsable or non-finite value, value out of the physical range of its unit, non-monotonic
time or wrong sample period, ``s`` not increasing, speed different from the recorded one) and
raise :class:`~lmpcil.errors.DataFormatError` naming the file and the column.
:class:`WindowDataset` cuts laps into sub-trajectories (10 s for MPC-BCO, 2 s for the
supervised pretraining) as a torch ``Dataset``; :func:`split_laps` splits by laps, seeded.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from . import metrics
from ._validate import DTYPE, check_option
from .driver import DriverParams, HumanDriver, TorchPlantAdapter, drive, style_for
from .errors import DataFormatError, InvalidInputError, MissingFileError
from .track import DEFAULT_LOOKAHEAD, Track, load_track

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

__all__ = [
    "COLUMNS",
    "DATASETS",
    "Column",
    "Dataset",
    "Lap",
    "WindowDataset",
    "check_dataset_track",
    "dataset_summary",
    "generate_demos",
    "load_dataset",
    "load_lap",
    "plot_dataset",
    "split_laps",
    "SHIPPED_DEMOS",
]

FORMAT_NAME = "lmpcil-demos"
FORMAT_VERSION = 1
#: Where the shipped demonstrations live (``data/demos`` of the source tree).
SHIPPED_DEMOS = Path(__file__).resolve().parents[2] / "data" / "demos"
#: Lane width [m] and the instruction of each dataset (paper, Sec. 4).
DATASETS: dict[str, tuple[float, str]] = {
    "D1": (4.5, "just keep the lane"),
    "D2": (8.0, "keep the lane while travelling on the inner radius of the curves"),
}
_SEED_STREAM = {"D1": 1, "D2": 2}
_DT = 0.1
_FLOAT_FMT = "{:.9g}"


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
_LAP_RE = re.compile(r"^lap(\d{2,})\.csv$")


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
# writing
# ============================================================================================
def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _csv_text(columns: dict[str, np.ndarray]) -> str:
    buf = io.StringIO()
    buf.write(",".join(_NAMES) + "\n")
    arr = np.stack([np.asarray(columns[n], dtype=np.float64) for n in _NAMES], axis=1)
    for row in arr:
        buf.write(",".join(_FLOAT_FMT.format(float(v)) for v in row) + "\n")
    return buf.getvalue()


def _make_plant(plant: str, track: Track) -> Any:
    check_option(plant, ("commonroad", "nonlinear"), "plant")
    if plant == "commonroad":
        from .plant import CommonRoadPlant

        return CommonRoadPlant(track, dt=_DT)
    return TorchPlantAdapter(track, dt=_DT)


def _plant_description(plant: str, obj: Any) -> dict[str, Any]:
    if plant == "commonroad":
        return {
            "name": "commonroad",
            "model": "CommonRoad multi-body model (vehiclemodels.vehicle_dynamics_mb), 29 states",
            "params_id": int(obj.params_id),
            "vehicle": "CommonRoad vehicle 1 (Ford Escort)",
            "speed_set_point_mps": float(obj.vx),
            "speed_controller": {"kp": float(obj.speed_gain), "ki": float(obj.speed_integral_gain)},
            "integrator": {"method": obj.method, "rtol": float(obj.rtol), "atol": float(obj.atol)},
            "steering_rate_limits_radps": [float(v) for v in obj.rate_limits],
        }
    p = obj.params
    return {
        "name": "nonlinear",
        "model": "lmpcil.plant.NonlinearPlant (Pacejka bicycle, steering lag)",
        "vehicle_params": {k: float(getattr(p, k)) for k in p.__dataclass_fields__},
    }


def generate_demos(
    out_dir: str | Path,
    seed: int = 2022,
    datasets: Sequence[str] = ("D1", "D2"),
    laps: int = 10,
    plant: str = "commonroad",
    progress: bool = True,
    max_steps: int | None = None,
    track: Track | None = None,
    plots: bool = True,
    driver_params: DriverParams | None = None,
) -> list[Path]:
    """Drive the human driver model and write the demonstration files.

    For each dataset the driver of :mod:`lmpcil.driver` with the dataset's style drives
    ``laps`` laps continuously on ``plant`` (an open road: ``laps`` runs from its start to its
    end, one file each); the record is cut at the start line into
    ``out_dir/<name>/lap01.csv, ...`` and ``out_dir/<name>/meta.json`` is written; with
    ``plots`` also ``out_dir/<name>.png`` (:func:`plot_dataset`). Files are written atomically
    (temporary file, then rename); stale ``lapNN.csv`` files of an earlier run with more laps
    are removed. The same arguments give byte-identical CSV and JSON files on the same machine.
    Torch runs single-threaded during the call (restored afterwards).

    Parameters
    ----------
    out_dir : str or Path
        Root directory (created if missing), e.g. ``data/demos``.
    seed : int
        Master seed; dataset ``D1`` uses the stream ``(seed, 1)``, ``D2`` ``(seed, 2)``.
    datasets : sequence of {"D1", "D2"}
        Which datasets.
    laps : int
        Laps per dataset.
    plant : {"commonroad", "nonlinear"}
        The driven car: CommonRoad's multi-body model (the data) or the fast torch Pacejka
        plant (tests).
    progress : bool
        Show a progress bar per dataset.
    max_steps : int, optional
        Stop each dataset after this many 0.1 s samples (short runs for tests).
    track : Track, optional
        The road (default: :func:`lmpcil.track.load_track`).
    plots : bool
        Also write the dataset plots.
    driver_params : DriverParams, optional
        Driver parameters (default :class:`~lmpcil.driver.DriverParams`).

    Returns
    -------
    list of Path
        Every file written.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInputError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(laps, bool) or not isinstance(laps, (int, np.integer)) or laps < 1:
        raise InvalidInputError(f"laps must be an integer >= 1, got {laps!r}")
    if max_steps is not None and (isinstance(max_steps, bool) or int(max_steps) < 2):
        raise InvalidInputError(f"max_steps must be an integer >= 2, got {max_steps!r}")
    for name in datasets:
        check_option(name, tuple(DATASETS), "dataset")
    check_option(plant, ("commonroad", "nonlinear"), "plant")
    track = load_track() if track is None else track
    dp = driver_params if driver_params is not None else DriverParams()
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the loop is tiny scalar ops: extra threads only slow them down
    try:
        return _generate(
            root, int(seed), datasets, int(laps), plant, progress, max_steps, track, plots, dp
        )
    finally:
        torch.set_num_threads(threads)


def _generate(
    root: Path,
    seed: int,
    datasets: Sequence[str],
    laps: int,
    plant: str,
    progress: bool,
    max_steps: int | None,
    track: Track,
    plots: bool,
    dp: DriverParams,
) -> list[Path]:
    written: list[Path] = []
    for name in datasets:
        lane_width, instruction = DATASETS[name]
        style = style_for(name)
        rng = np.random.default_rng([int(seed), _SEED_STREAM[name]])
        driver = HumanDriver(track, style, dp, seed=rng)
        car = _make_plant(plant, track)
        if track.closed:
            records = drive(
                track,
                driver,
                car,
                int(laps),
                max_steps=max_steps,
                progress=progress,
                desc=f"{name} ({plant})",
            )
        else:  # an open road is driven `laps` times from its start (the driver's state goes on)
            records = []
            left = max_steps
            for k in range(int(laps)):
                if left is not None and left < 2:
                    break  # max_steps counts the samples of all runs together
                runs = drive(
                    track,
                    driver,
                    car,
                    1,
                    max_steps=left,
                    progress=progress,
                    desc=f"{name} ({plant}) run {k + 1}/{laps}",
                )
                records += runs
                if left is not None:
                    left -= sum(len(r.columns["s"]) for r in runs)
        ddir = root / name
        ddir.mkdir(parents=True, exist_ok=True)
        names = []
        for i, rec in enumerate(records, start=1):
            path = ddir / f"lap{i:02d}.csv"
            _atomic_write(path, _csv_text(rec.columns))
            written.append(path)
            names.append(path.name)
        for old in ddir.glob("lap*.csv"):
            if _LAP_RE.match(old.name) and old.name not in names:
                old.unlink()
        meta = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "dataset": name,
            "instruction": instruction,
            "lane_width_m": lane_width,
            "speed_mps": float(car.vx if plant == "commonroad" else car.params.vx),
            "dt_s": _DT,
            "seed": int(seed),
            "seed_stream": [int(seed), _SEED_STREAM[name]],
            "laps": names,
            "track": {
                "name": track.name,
                "length_m": float(track.length),
                **({} if track.closed else {"closed": False}),
            },
            "plant": _plant_description(plant, car),
            "driver": {
                "model": "lmpcil.driver.HumanDriver (Salvucci & Gray 2004 two-point)",
                **dp.to_dict(),
            },
            "style": style.to_dict(),
            "columns": [
                {"name": c.name, "unit": c.unit, "description": c.description} for c in COLUMNS
            ],
        }
        mpath = ddir / "meta.json"
        _atomic_write(mpath, json.dumps(meta, indent=2) + "\n")
        written.append(mpath)
        if plots:
            fig = plot_dataset(load_dataset(ddir), track)
            png = root / f"{name}.png"
            tmp = png.with_name(f".{png.name}.tmp.png")
            fig.savefig(tmp, dpi=110, metadata={"Software": None})
            os.replace(tmp, png)
            written.append(png)
    return written


# ============================================================================================
# loading and validation
# ============================================================================================
def _fail(path: Path, column: str, msg: str) -> DataFormatError:
    return DataFormatError(f"demo file {str(path)!r}: column {column!r}: {msg}")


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
        On a missing, unknown or duplicated column, a short row, an unparsable or non-finite
        number, a value outside its column's range (:data:`COLUMNS`), fewer than 2 samples,
        ``time`` not strictly increasing or not sampled every ``dt``, or ``s`` not increasing;
        the message names the file and the column.
    """
    p = Path(path)
    if not p.is_file():
        raise MissingFileError(f"demonstration lap file {str(p)!r} does not exist")
    text = p.read_text(encoding="utf-8")
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or not rows[0]:
        raise _fail(p, "<header>", "empty file, expected a header line")
    header = [h.strip() for h in rows[0]]
    seen = set()
    for h in header:
        if h in seen:
            raise _fail(p, h, "duplicated column")
        seen.add(h)
        if h not in _NAMES:
            raise _fail(p, h, f"unknown column; expected {list(_NAMES)}")
    for name in _NAMES:
        if name not in seen:
            raise _fail(p, name, "missing column")
    body = [r for r in rows[1:] if r]
    if len(body) < 2:
        raise _fail(p, "time", f"need at least 2 samples, got {len(body)}")
    arr = np.empty((len(body), len(header)), dtype=np.float64)
    for i, r in enumerate(body):
        if len(r) != len(header):
            field_name = header[min(len(r), len(header) - 1)]
            raise _fail(p, field_name, f"line {i + 2} has {len(r)} fields, expected {len(header)}")
        for j, v in enumerate(r):
            try:
                arr[i, j] = float(v)
            except ValueError:
                raise _fail(p, header[j], f"line {i + 2}: not a number: {v!r}") from None
    data: dict[str, np.ndarray] = {}
    for spec in COLUMNS:
        col = arr[:, header.index(spec.name)].copy()
        bad = ~np.isfinite(col)
        if bad.any():
            raise _fail(p, spec.name, f"line {int(np.argmax(bad)) + 2}: non-finite value (NaN/inf)")
        out = (col < spec.lo) | (col > spec.hi)
        if out.any():
            i = int(np.argmax(out))
            raise _fail(
                p,
                spec.name,
                f"line {i + 2}: value {col[i]:.6g} {spec.unit} outside "
                f"the plausible range [{spec.lo:g}, {spec.hi:g}] {spec.unit} "
                "(wrong units?)",
            )
        data[spec.name] = col
    steps = np.diff(data["time"])
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise _fail(p, "time", f"not strictly increasing at line {i + 3}")
    if np.any(np.abs(steps - dt) > 1e-6):
        i = int(np.argmax(np.abs(steps - dt) > 1e-6))
        raise _fail(p, "time", f"sample period {steps[i]:.6g} s at line {i + 3}, expected {dt} s")
    if np.any(np.diff(data["s"]) <= 0):
        i = int(np.argmax(np.diff(data["s"]) <= 0))
        raise _fail(p, "s", f"not increasing at line {i + 3} (one lap per file)")
    m = _LAP_RE.match(p.name)
    return Lap(path=p, number=int(m.group(1)) if m else 0, data=data)


def dataset_dir(data: str | Path, experiment: str) -> Path:
    """The dataset directory for ``experiment``: ``data`` itself if it holds ``meta.json``, else
    its ``D2/`` (for ``"d2-indirect"``) or ``D1/`` subdirectory (a root holding both)."""
    root = Path(data)
    if (root / "meta.json").exists():
        return root
    sub = root / ("D2" if experiment == "d2-indirect" else "D1")
    if (sub / "meta.json").exists():
        return sub
    raise InvalidInputError(f"--data {data}: no meta.json there nor in {sub}")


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
        If ``meta.json`` is missing or malformed, the laps it lists are missing, any lap file
        is invalid (:func:`load_lap`), or a lap's speed differs from the recorded speed by more
        than 5 %.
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
    try:
        meta = json.loads(mpath.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"demo file {str(mpath)!r}: not valid JSON ({exc})") from exc

    def bad(key: str, msg: str) -> DataFormatError:
        return DataFormatError(f"demo file {str(mpath)!r}: field {key!r}: {msg}")

    if not isinstance(meta, dict):
        raise bad("<root>", "must be a JSON object")
    if meta.get("format") != FORMAT_NAME:
        raise bad("format", f"expected {FORMAT_NAME!r}, got {meta.get('format')!r}")
    for key in ("lane_width_m", "speed_mps", "dt_s"):
        v = meta.get(key)
        if (
            isinstance(v, bool)
            or not isinstance(v, (int, float))
            or not (math.isfinite(v) and v > 0)
        ):
            raise bad(key, f"must be a positive number, got {v!r}")
    names = meta.get("laps")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise bad("laps", "must be a non-empty list of file names")
    laps = []
    speed = float(meta["speed_mps"])
    for n in names:
        lp = ddir / n
        if not lp.is_file():
            raise bad("laps", f"lap file {n!r} is missing")
        lap = load_lap(lp, dt=float(meta["dt_s"]))
        vx = lap["vx"]
        err = np.abs(vx - speed)
        if np.any(err > 0.05 * speed):
            i = int(np.argmax(err))
            raise _fail(
                lp,
                "vx",
                f"line {i + 2}: speed {vx[i]:.4g} m/s differs from the "
                f"recorded {speed:.4g} m/s by more than 5 %",
            )
        laps.append(lap)
    return Dataset(
        name=str(meta.get("dataset", ddir.name)),
        laps=tuple(laps),
        lane_width=float(meta["lane_width_m"]),
        meta=meta,
        path=ddir,
    )


# ============================================================================================
# windows and splits
# ============================================================================================
class WindowDataset(torch.utils.data.Dataset):
    """Sub-trajectories of ``window_s`` seconds cut from laps (never across laps).

    Parameters
    ----------
    laps : sequence of Lap
        The laps (e.g. ``dataset.laps`` or one side of :func:`split_laps`).
    window_s : float
        Window length [s]: 10 for MPC-BCO, 2 for the supervised pretraining.
    stride_s : float, optional
        Distance between window starts [s] (default ``window_s``: non-overlapping).
    dt : float
        Sample period [s] (0.1).
    track : Track, optional
        For the curvature look-ahead (default :func:`lmpcil.track.load_track`).
    lookahead : sequence of float
        Look-ahead distances [m] of the curvature features (default 0, 5, ..., 30).

    Notes
    -----
    With ``T = round(window_s / dt)`` each item is a dict of float64 tensors

    * ``"x"``: ``(T+1, 6)`` MPC state ``(vy, r, s, d, th, delta)``;
    * ``"d"``: ``(T+1,)`` lateral offset [m];
    * ``"kappa_ahead"``: ``(T+1, 7)`` curvature at ``s + lookahead`` [1/m];
    * ``"u"``: ``(T,)`` steering rate [rad/s];
    * ``"t"``: ``(T+1,)`` time in the lap [s];
    * ``"lap"`` and ``"start"``: lap number and first sample index (int64 scalars).

    A lap of ``n`` samples gives the windows starting at ``0, stride, 2 stride, ...`` with
    ``start + T <= n - 1``.
    """

    def __init__(
        self,
        laps: Sequence[Lap],
        window_s: float = 10.0,
        stride_s: float | None = None,
        dt: float = _DT,
        track: Track | None = None,
        lookahead: Sequence[float] = DEFAULT_LOOKAHEAD,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise InvalidInputError(f"dt must be > 0, got {dt}")
        if not (math.isfinite(window_s) and window_s >= dt):
            raise InvalidInputError(f"window_s must be >= dt, got {window_s}")
        stride_s = window_s if stride_s is None else stride_s
        if not (math.isfinite(stride_s) and stride_s >= dt):
            raise InvalidInputError(f"stride_s must be >= dt, got {stride_s}")
        if len(laps) == 0:
            raise InvalidInputError("laps must not be empty")
        self.steps = int(round(window_s / dt))
        self.stride = int(round(stride_s / dt))
        self.laps = list(laps)
        track = load_track() if track is None else track
        self._x, self._kap, self._u, self._t = [], [], [], []
        self.index: list[tuple[int, int]] = []
        for i, lap in enumerate(self.laps):
            self._x.append(torch.as_tensor(lap.states, dtype=DTYPE))
            self._kap.append(track.lookahead(torch.as_tensor(lap.s, dtype=DTYPE), list(lookahead)))
            self._u.append(torch.as_tensor(lap["steering_rate"], dtype=DTYPE))
            self._t.append(torch.as_tensor(lap.t, dtype=DTYPE))
            for start in range(0, lap.n - self.steps, self.stride):
                self.index.append((i, start))

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        if not -len(self) <= k < len(self):
            raise IndexError(f"window index {k} out of range for {len(self)} windows")
        i, a = self.index[k]
        b = a + self.steps + 1
        x = self._x[i][a:b]
        return {
            "x": x,
            "d": x[:, 3],
            "kappa_ahead": self._kap[i][a:b],
            "u": self._u[i][a : b - 1],
            "t": self._t[i][a:b],
            "lap": torch.tensor(self.laps[i].number),
            "start": torch.tensor(a),
        }


def split_laps(
    laps: Sequence[Lap],
    val_fraction: float = 0.2,
    seed: int = 0,
    val_laps: int | None = None,
) -> tuple[list[Lap], list[Lap]]:
    """Seeded split of laps into disjoint training and validation lists.

    Parameters
    ----------
    laps : sequence of Lap
        At least 2 laps.
    val_fraction : float
        Fraction of laps for validation (rounded, at least 1 and at most ``n - 1``).
    seed : int
        Seed of the permutation.
    val_laps : int, optional
        Number of validation laps (overrides ``val_fraction``).

    Returns
    -------
    train, val : list of Lap
        Each in lap order.
    """
    n = len(laps)
    if n < 2:
        raise InvalidInputError(f"need at least 2 laps to split, got {n}")
    if val_laps is None:
        if not (0.0 < val_fraction < 1.0):
            raise InvalidInputError(f"val_fraction must be in (0, 1), got {val_fraction}")
        k = min(max(int(round(val_fraction * n)), 1), n - 1)
    else:
        if isinstance(val_laps, bool) or not 1 <= int(val_laps) <= n - 1:
            raise InvalidInputError(f"val_laps must be in [1, {n - 1}], got {val_laps!r}")
        k = int(val_laps)
    perm = np.random.default_rng(seed).permutation(n)
    val_idx = set(int(i) for i in perm[:k])
    train = [lap for i, lap in enumerate(laps) if i not in val_idx]
    val = [lap for i, lap in enumerate(laps) if i in val_idx]
    return train, val


# ============================================================================================
# summary and plot
# ============================================================================================
def check_dataset_track(dataset: Dataset, track: Track) -> None:
    """Check that ``track`` is the road ``dataset`` was recorded on.

    ``meta.json`` records the track's name, length and (for an open road) ``closed: false``;
    the length and the kind must match (the name may differ: it defaults to a file's stem).
    Training or evaluating on another road would compare the policy's closed loop with a
    human who drove different curves.

    Raises
    ------
    InvalidInputError
        Naming the dataset, the road it was recorded on and the road given, and what to pass.
    """
    rec = dataset.meta.get("track")
    if not isinstance(rec, dict) or "length_m" not in rec:
        return  # an older or hand-made dataset without the record: nothing to compare
    length = float(rec["length_m"])
    closed = bool(rec.get("closed", True))

    def kind(c: bool) -> str:
        return "closed lap" if c else "open road"

    if abs(length - float(track.length)) > 1e-6 * max(1.0, length) or closed != track.closed:
        raise InvalidInputError(
            f"dataset {dataset.name} ({dataset.path}) was recorded on track "
            f"{rec.get('name', '?')!r} ({length:.3f} m, {kind(closed)}), but the track given is "
            f"{track.name!r} ({track.length:.3f} m, {kind(track.closed)}); pass the dataset's "
            'track file (--track FILE on the command line, track = "FILE" in a sweep file\'s '
            "[sweep] table, track=load_track(FILE) in Python)"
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
        For the curvature panel (default :func:`lmpcil.track.load_track`).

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
