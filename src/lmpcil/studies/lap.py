"""One closed-loop lap (or an open road, start to end) of the baseline controller and the QP-MPC
with fixed weights on the Pacejka plant: ``lmpcil lap``."""

from __future__ import annotations

import math
import numbers
import time
from pathlib import Path

import numpy as np
import torch

from .._io import check_target, output_dir, write_json
from ..errors import InvalidInputError
from ..learning import BaselineController, MPCPolicy, closed_loop, lap_steps
from ..paper import DEFAULT_LANE_WIDTH, DT
from ..plots import plot_lap, save_figure
from ..problems.feasibility import CAR_WIDTH, check_lane_width, check_track_feasible
from ..problems.lane_keeping import QPMPC, LaneKeepingConfig
from ..road import load_track
from ..vehicle import NonlinearPlant, VehicleParams

#: Most laps :func:`run_lap` drives in one call (``--laps``): a check made before any memory is
#: spent on the trajectories (one lap of the shipped track is about 870 steps).
MAX_LAPS = 100


def check_laps(laps) -> float:
    """``laps`` as a float, checked: a finite number > 0 and at most :data:`MAX_LAPS`.

    Raises
    ------
    InvalidInputError
        Naming ``--laps`` and the value.
    """
    if isinstance(laps, bool) or not isinstance(laps, numbers.Real):
        raise InvalidInputError(
            f"--laps must be a number of laps (fraction allowed), got {laps!r} "
            f"({type(laps).__name__})"
        )
    value = float(laps)
    if not math.isfinite(value) or value <= 0:
        raise InvalidInputError(
            f"--laps must be a finite number > 0 (fraction allowed, e.g. 0.5), got {laps!r}"
        )
    if value > MAX_LAPS:
        raise InvalidInputError(
            f"--laps must be at most {MAX_LAPS} (one call drives at most {MAX_LAPS} laps), "
            f"got {laps!r}"
        )
    return value


def run_lap(
    out: Path,
    track_path: str | None = None,
    lane_width: float = DEFAULT_LANE_WIDTH,
    controllers: tuple[str, ...] = ("baseline", "mpc"),
    laps: float = 1.0,
    progress: bool = True,
    overwrite: bool = False,
    hold_whole_car: bool = False,
) -> dict:
    """Closed-loop lap(s) of the baseline controller and the QP-MPC on the nonlinear plant.

    Writes the directory ``out`` (``lap.png``, ``metrics.json``, ``manifest.json``), all or
    nothing (:func:`lmpcil._io.output_dir`); an existing ``out`` is refused unless
    ``overwrite``. Returns the metrics.

    ``hold_whole_car``: the MPC's lane rows hold the whole car, ``|d| <= (w - car_width)/2``
    (:class:`~lmpcil.problems.lane_keeping.LaneKeepingConfig`), instead of its centre of
    gravity. ``metrics.json`` records what the rows held (``lane_rows_hold``), the
    car's width (``car_width_m``) and, per controller, ``whole_car_violations``: the samples
    at which part of the car (width only, heading neglected) was outside the lane.

    Raises
    ------
    InvalidInputError
        Before any simulation: ``laps`` not a finite number in ``(0, MAX_LAPS]`` (or above 1 on
        an open road); a lane narrower than the car (not wider than it with
        ``hold_whole_car``), whichever controllers run; a road the car cannot follow at its
        speed in this lane (:func:`~lmpcil.problems.feasibility.check_track_feasible`); an
        unknown controller.
    """
    laps = check_laps(laps)
    check_lane_width(lane_width, CAR_WIDTH, hold_whole_car, name="--lane-width")
    lane_width = float(lane_width)
    torch.set_num_threads(1)
    check_target(out, overwrite, kind="dir")
    track = load_track(track_path)
    if not track.closed and laps > 1.0:
        raise InvalidInputError(
            f"track {track.name!r} is an open road ({track.length:.1f} m), driven once from "
            f"start to end: --laps must be at most 1, got {laps:g}"
        )
    vehicle = VehicleParams()
    feasibility = check_track_feasible(track, vehicle, lane_width)
    config = LaneKeepingConfig(lane_width=lane_width, hold_whole_car=hold_whole_car)
    policies = {
        "baseline": lambda: BaselineController(vehicle, track),
        "mpc": lambda: MPCPolicy(
            QPMPC(track, vehicle, config),
            {"W_d": 1.0, "dbar": 0.0, "W_th": 1.0, "W_dd": 1.0},
        ),
    }
    unknown = [c for c in controllers if c not in policies]
    if unknown:
        raise InvalidInputError(f"unknown controller(s) {unknown}; choose from {sorted(policies)}")
    plant = NonlinearPlant(vehicle, track)
    steps = lap_steps(track.length * laps, vehicle.vx)
    x0 = torch.zeros(6, dtype=torch.float64)
    runs, metrics = {}, {}
    for name in controllers:
        t0 = time.perf_counter()
        run = closed_loop(plant, policies[name](), x0, steps, progress=progress, desc=name)
        wall = time.perf_counter() - t0
        runs[name] = run
        metrics[name] = {
            **run.metrics(lane_width, vx=vehicle.vx),
            "whole_car_violations": int(
                np.count_nonzero(np.abs(run.d[: len(run.u)]) > (lane_width - CAR_WIDTH) / 2.0)
            ),
            "wall_s": wall,
            "ms_per_step": 1e3 * wall / steps,
        }
    fig = plot_lap(
        runs,
        track,
        lane_width,
        title=f"closed-loop lap on the nonlinear plant, lane {lane_width} m",
    )
    result = {
        "track": track.name,
        "track_length_m": track.length,
        "track_closed": track.closed,
        "lane_width_m": lane_width,
        "lane_rows_hold": config.lane_rows_hold,
        "car_width_m": CAR_WIDTH,
        "track_checks": feasibility.to_dict(),
        "steps": steps,
        "dt_s": DT,
        "vx_mps": vehicle.vx,
        "plant": "NonlinearPlant",
        "controllers": metrics,
    }
    with output_dir(out, "lap", overwrite) as tmp:
        save_figure(fig, tmp / "lap.png")
        write_json(tmp / "metrics.json", result)
    return result


__all__ = ["MAX_LAPS", "check_laps", "run_lap"]
