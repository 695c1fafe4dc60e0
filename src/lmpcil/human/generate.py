"""Generating demonstrations D1 and D2 (:func:`generate_demos`).

The paper's human demonstrations are not public. :func:`generate_demos` makes stand-ins with
the human steering model of :mod:`lmpcil.human.driver` driving CommonRoad's multi-body car
(:class:`~lmpcil.vehicle.CommonRoadPlant`), never the MPC: D1 (lane 4.5 m, "just keep the
lane") and D2 (lane 8 m, "keep the inner radius of the curves"), 10 laps each at 50 km/h.
The files are written in the format of :mod:`lmpcil.human.demos`; the data card is
``data/README.md``.
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._io import atomic_file, check_target, one_thread, output_dir, write_text
from ..errors import InvalidInputError
from ..mpc.validate import check_option
from ..road import Track, load_track
from ..vehicle.carfile import check_multibody_vehicle, commonroad_vehicle_name
from .drive import drive
from .driver import DriverParams, HumanDriver, style_for

if TYPE_CHECKING:  # pragma: no cover
    pass
from .demos import (
    _DT,
    _NAMES,
    COLUMNS,
    DATASETS,
    FORMAT_NAME,
    FORMAT_VERSION,
    load_dataset,
    plot_dataset,
)

_SEED_STREAM = {"D1": 1, "D2": 2}


#: The most laps one dataset may be generated with (a cap before time and memory are spent).
MAX_LAPS = 1000


#: Significant digits of the lap files' numbers (the shipped data's); 17 writes every float64
#: exactly (``generate_demos(digits=17)``), so the laps replay bit for bit.
DIGITS = 9


# ============================================================================================
# writing
# ============================================================================================
def _csv_text(columns: dict[str, np.ndarray], digits: int = DIGITS) -> str:
    fmt = f"{{:.{digits}g}}"
    buf = io.StringIO()
    buf.write(",".join(_NAMES) + "\n")
    arr = np.stack([np.asarray(columns[n], dtype=np.float64) for n in _NAMES], axis=1)
    for row in arr:
        buf.write(",".join(fmt.format(float(v)) for v in row) + "\n")
    return buf.getvalue()


def _make_plant(plant: str, track: Track, vehicle: int = 1) -> Any:
    check_option(plant, ("commonroad", "nonlinear"), "plant")
    if plant == "commonroad":
        from ..vehicle import CommonRoadPlant

        return CommonRoadPlant(track, params_id=vehicle, dt=_DT)
    from ..vehicle import NonlinearPlant, VehicleParams

    return NonlinearPlant(VehicleParams(), track, dt=_DT, substeps=10)


def _plant_description(plant: str, obj: Any) -> dict[str, Any]:
    if plant == "commonroad":
        return {
            "name": "commonroad",
            "model": "CommonRoad multi-body model (vehiclemodels.vehicle_dynamics_mb), 29 states",
            "params_id": int(obj.params_id),
            "vehicle": commonroad_vehicle_name(int(obj.params_id)),
            "speed_set_point_mps": float(obj.vx),
            "speed_controller": {"kp": float(obj.speed_gain), "ki": float(obj.speed_integral_gain)},
            "integrator": {"method": obj.method, "rtol": float(obj.rtol), "atol": float(obj.atol)},
            "steering_rate_limits_radps": [float(v) for v in obj.rate_limits],
        }
    p = obj.params
    return {
        "name": "nonlinear",
        "model": "lmpcil.vehicle.NonlinearPlant (Pacejka bicycle, steering lag)",
        "vehicle_params": {k: float(getattr(p, k)) for k in p.__dataclass_fields__},
        # how it was integrated, so that plant_from_record builds the same plant (the
        # Minari export's environment replays the laps with it)
        "options": {"dt": float(obj.dt), "substeps": int(obj.substeps), "saturate": obj.saturate},
    }


def _check_arguments(
    seed: Any, laps: Any, max_steps: Any, datasets: Sequence[str], plant: str, vehicle: Any
) -> int:
    """:func:`generate_demos`' arguments checked (before anything is written); the vehicle."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInputError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(laps, bool) or not isinstance(laps, (int, np.integer)) or laps < 1:
        raise InvalidInputError(f"laps must be an integer >= 1, got {laps!r}")
    if laps > MAX_LAPS:
        raise InvalidInputError(
            f"laps = {laps} is more than the {MAX_LAPS} laps a dataset may have (the files of "
            "10 laps are 2 MB; ask for fewer)"
        )
    if max_steps is not None and (isinstance(max_steps, bool) or int(max_steps) < 2):
        raise InvalidInputError(f"max_steps must be an integer >= 2, got {max_steps!r}")
    for name in datasets:
        check_option(name, tuple(DATASETS), "dataset")
    check_option(plant, ("commonroad", "nonlinear"), "plant")
    vehicle = check_multibody_vehicle(vehicle)
    if plant != "commonroad" and vehicle != 1:
        raise InvalidInputError(
            f"vehicle = {vehicle} needs plant='commonroad' (CommonRoad's multi-body car); the "
            "nonlinear plant drives VehicleParams' car only"
        )
    return vehicle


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
    digits: int = DIGITS,
    driver_params: DriverParams | None = None,
    overwrite: bool = False,
    vehicle: int = 1,
) -> list[Path]:
    """Drive the human driver model and write the demonstration files.

    For each dataset the driver of :mod:`lmpcil.human.driver` with the dataset's style drives
    ``laps`` laps continuously on ``plant`` (an open road: ``laps`` runs from its start to its
    end, one file each); the record is cut at the start line into
    ``out_dir/<name>/lap01.csv, ...`` and ``out_dir/<name>/meta.json`` is written; with
    ``plots`` also ``out_dir/<name>.png`` (:func:`plot_dataset`). Each dataset directory is
    written all or nothing (built aside, completed by a ``manifest.json``, then renamed into
    place: :func:`lmpcil._io.output_dir`); an existing one (or its plot) is refused before
    anything is driven, unless ``overwrite``, which replaces it only once the new one is
    complete. The same arguments give byte-identical CSV and JSON files (the manifest included:
    it carries no time stamp) on the same machine. Torch runs single-threaded during the call
    (restored afterwards).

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
        The road (default: :func:`lmpcil.road.load_track`).
    plots : bool
        Also write the dataset plots.
    digits : int
        Significant digits of the numbers in the lap files, 6 to 17 (default 9, the shipped
        data's); 17 writes every float64 exactly, so that the laps replay bit for bit (in the
        Minari export's environment, say).
    driver_params : DriverParams, optional
        Driver parameters (default :class:`~lmpcil.human.DriverParams`).
    overwrite : bool
        Replace existing dataset directories and plots (default: refuse them).
    vehicle : {1, 2, 3}
        CommonRoad's parameter set of the multi-body car (``plant="commonroad"``): 1 Ford
        Escort (the shipped data), 2 BMW 320i, 3 VW Vanagon (4, the semi-trailer truck, has no
        multi-body model and is refused). ``meta.json``'s ``plant`` records it
        (``params_id`` and ``vehicle``). The nonlinear plant is always
        :class:`~lmpcil.vehicle.VehicleParams`' car: another vehicle is refused with it.

    Returns
    -------
    list of Path
        Every file written.
    """
    vehicle = _check_arguments(seed, laps, max_steps, datasets, plant, vehicle)
    if isinstance(digits, bool) or not isinstance(digits, int) or not 6 <= digits <= 17:
        raise InvalidInputError(
            f"digits must be a whole number from 6 to 17 (significant digits of the lap files; "
            f"17 keeps every float64 exactly), got {digits!r}"
        )
    track = load_track() if track is None else track
    dp = driver_params if driver_params is not None else DriverParams()
    root = Path(out_dir)
    for name in datasets:  # before anything is driven
        check_target(root / name, overwrite, kind="dir")
        if plots:
            check_target(root / f"{name}.png", overwrite, kind="file")
    root.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    figures: dict[Path, Any] = {}
    # one thread (the loop is tiny scalar ops); every dataset built first, then all moved in
    with one_thread(), contextlib.ExitStack() as stack:
        for name in datasets:
            _generate_one(
                stack, root, name, int(seed), int(laps), plant, progress, max_steps,
                track, plots, dp, overwrite, written, figures, vehicle, digits,
            )  # fmt: skip
    for png, fig in figures.items():
        with atomic_file(png, "wb") as fh:
            fig.savefig(fh, format="png", dpi=110, metadata={"Software": None})
        written.append(png)
    return written


def _generate_one(
    stack: contextlib.ExitStack,
    root: Path,
    name: str,
    seed: int,
    laps: int,
    plant: str,
    progress: bool,
    max_steps: int | None,
    track: Track,
    plots: bool,
    dp: DriverParams,
    overwrite: bool,
    written: list[Path],
    figures: dict,
    vehicle: int = 1,
    digits: int = DIGITS,
) -> None:
    """Drive dataset ``name`` and write it into an output directory entered on ``stack``."""
    lane_width, instruction = DATASETS[name]
    style = style_for(name)
    rng = np.random.default_rng([int(seed), _SEED_STREAM[name]])
    driver = HumanDriver(track, style, dp, seed=rng)
    car = _make_plant(plant, track, vehicle)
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
    final = root / name
    names = [f"lap{i:02d}.csv" for i in range(1, len(records) + 1)]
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
            "model": "lmpcil.human.HumanDriver (Salvucci & Gray 2004 two-point)",
            **dp.to_dict(),
        },
        "style": style.to_dict(),
        "columns": [
            {"name": c.name, "unit": c.unit, "description": c.description} for c in COLUMNS
        ],
    }
    ddir = stack.enter_context(output_dir(final, "demos generate", overwrite, stamp=False))
    for fname, rec in zip(names, records, strict=True):
        write_text(ddir / fname, _csv_text(rec.columns, digits))
    write_text(ddir / "meta.json", json.dumps(meta, indent=2) + "\n")
    written += [final / fname for fname in names] + [final / "meta.json"]
    if plots:
        figures[root / f"{name}.png"] = plot_dataset(load_dataset(ddir), track)


__all__ = [
    "generate_demos",
]
