"""One closed-loop lap (or an open road, start to end) of the baseline controller and the QP-MPC
with fixed weights on the Pacejka plant: ``lmpcil lap``."""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from .._io import check_target, one_thread, output_dir, write_json
from ..errors import InvalidInputError
from ..learning import BaselineController, MPCPolicy, closed_loop, lap_steps
from ..paper import DEFAULT_LANE_WIDTH, DT
from ..plots import plot_lap, save_figure
from ..problems.feasibility import CAR_WIDTH, check_lane_width, check_track_feasible
from ..problems.lane_keeping import QPMPC, TRACK_WIDTH, LaneKeepingConfig, check_track_width
from ..road import Track, load_track
from ..vehicle import NonlinearPlant, VehicleParams
from ..vehicle.plant import describe_record

#: Most laps :func:`run_lap` drives in one call (``--laps``): a check made before any memory is
#: spent on the trajectories (one lap of the shipped track is about 870 steps).
MAX_LAPS = 100

#: File extensions of a CommonRoad scenario (read with the ``commonroad`` extra).
COMMONROAD_SUFFIXES = (".xml", ".pb")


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


def load_road(
    track_path: str | Path | None,
    lanelets: Sequence[int] | None = None,
    route: Sequence[int] | None = None,
) -> Track:
    """The road ``lmpcil lap --track`` names: the shipped lap (None), a track ``.json``, or a
    CommonRoad scenario (``.xml``/``.pb``, the ``commonroad`` extra) with ``lanelets`` or
    ``route`` choosing its lanelets (:meth:`~lmpcil.road.Track.from_commonroad`).

    Raises
    ------
    InvalidInputError
        ``lanelets`` or ``route`` with a track that is not a CommonRoad scenario.
    """
    suffix = Path(track_path).suffix.lower() if track_path is not None else ""
    if track_path is not None and suffix in COMMONROAD_SUFFIXES:
        return Track.from_commonroad(track_path, lanelets=lanelets, route=route)
    if lanelets is not None or route is not None:
        raise InvalidInputError(
            "--lanelets and --route choose the lanelets of a CommonRoad scenario (.xml or .pb); "
            f"the track {str(track_path) if track_path else '(the shipped lap)'!r} is not one"
        )
    return load_track(track_path)


@one_thread()
def run_lap(
    out: Path,
    track_path: str | None = None,
    lane_width: float | str | None = None,
    controllers: tuple[str, ...] = ("baseline", "mpc"),
    laps: float = 1.0,
    progress: bool = True,
    overwrite: bool = False,
    hold_whole_car: bool = False,
    lanelets: Sequence[int] | None = None,
    route: Sequence[int] | None = None,
) -> dict:
    """Closed-loop lap(s) of the baseline controller and the QP-MPC on the nonlinear plant.

    Writes the directory ``out`` (``lap.png``, ``metrics.json``, ``track.json``,
    ``manifest.json``), all or nothing (:func:`lmpcil._io.output_dir`); an existing ``out`` is
    refused unless ``overwrite``. Returns the metrics.

    ``track_path``: a track ``.json``, a CommonRoad scenario (``.xml``/``.pb``, with
    ``lanelets`` or ``route``; :func:`load_road`), or None for the shipped lap. ``lane_width``:
    a number [m], ``"track"`` (the road's own width, per station), or None: the road's own
    width when it has one, else :data:`lmpcil.paper.DEFAULT_LANE_WIDTH` (in ``metrics.json``,
    ``lane_width_m`` is that width, or null when the lane is the road's, whose narrowest and
    widest are ``lane_width_range_m``; ``lane_width_source`` says which). ``track.json`` is the
    road driven (a CommonRoad road's fit, which ``--track`` can read back without the extra).

    ``hold_whole_car``: the MPC's lane rows hold the whole car, ``|d| <= (w - car_width)/2``
    (:class:`~lmpcil.problems.lane_keeping.LaneKeepingConfig`), instead of its centre of
    gravity. ``metrics.json`` records what the rows held (``lane_rows_hold``), the
    car's width (``car_width_m``) and, per controller, ``whole_car_violations``: the samples
    at which part of the car (width only, heading neglected) was outside the lane. With the
    road's own width, violations are counted against the width at each sample's station.

    Raises
    ------
    InvalidInputError
        Before any simulation: ``laps`` not a finite number in ``(0, MAX_LAPS]`` (or above 1 on
        an open road); a lane narrower than the car (not wider than it with
        ``hold_whole_car``), whichever controllers run; a road the car cannot follow at its
        speed in this lane (:func:`~lmpcil.problems.feasibility.check_track_feasible`); an
        unknown controller; ``lane_width="track"`` on a road without its own width.
    """
    laps = check_laps(laps)
    if lane_width is not None and not isinstance(lane_width, str):
        check_lane_width(lane_width, CAR_WIDTH, hold_whole_car, name="--lane-width")
        lane_width = float(lane_width)
    check_target(out, overwrite, kind="dir")
    track = load_road(track_path, lanelets, route)
    lane_width, config, w_min, w_max = _lap_lane(track, lane_width, laps, hold_whole_car)
    vehicle = VehicleParams()
    feasibility = check_track_feasible(track, vehicle, w_max)
    policies = _lap_policies(track, vehicle, config)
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
        metrics[name] = _run_metrics(run, track, config, lane_width, vehicle, wall, steps)
    lane_text = (
        f"the road's lane, {w_min:.2f}-{w_max:.2f} m"
        if config.follows_track
        else f"lane {lane_width} m"
    )
    fig = plot_lap(
        runs,
        track,
        lane_width,
        title=f"closed-loop lap on the nonlinear plant, {lane_text}",
    )
    result = _lap_result(track, config, lane_width, (w_min, w_max), feasibility, steps, vehicle)
    result["plant"] = describe_record(plant)  # which car, name and parameters
    result["controllers"] = metrics
    if track.source is not None:
        result["road_fit"] = track.source.to_dict()
    with output_dir(out, "lap", overwrite) as tmp:
        save_figure(fig, tmp / "lap.png")
        write_json(tmp / "metrics.json", result)
        track.save(tmp / "track.json")
    return result


def _lap_result(track: Track, config, lane_width, widths, feasibility, steps: int, vehicle) -> dict:
    """A lap's ``metrics.json`` but the controllers' metrics: the road, lane and set-up."""
    return {
        "track": track.name,
        "track_length_m": track.length,
        "track_closed": track.closed,
        "lane_width_m": None if config.follows_track else lane_width,
        "lane_width_source": "track" if config.follows_track else "setting",
        "lane_width_range_m": list(widths),
        "lane_rows_hold": config.lane_rows_hold,
        "car_width_m": CAR_WIDTH,
        "track_checks": feasibility.to_dict(),
        "steps": steps,
        "dt_s": DT,
        "vx_mps": vehicle.vx,
    }


def _lap_lane(track: Track, lane_width, laps: float, hold_whole_car: bool):
    """The lap's lane: its width (the default resolved), MPC config and narrowest/widest width."""
    if lane_width is None:
        lane_width = TRACK_WIDTH if track.has_lane_width else DEFAULT_LANE_WIDTH
    if not track.closed and laps > 1.0:
        raise InvalidInputError(
            f"track {track.name!r} is an open road ({track.length:.1f} m), driven once from "
            f"start to end: --laps must be at most 1, got {laps:g}"
        )
    config = LaneKeepingConfig(lane_width=lane_width, hold_whole_car=hold_whole_car)
    if config.follows_track:  # refused here whichever controllers run
        w_min, w_max = check_track_width(track, CAR_WIDTH, hold_whole_car)
    else:
        w_min = w_max = float(lane_width)
    return lane_width, config, w_min, w_max


def _lap_policies(track: Track, vehicle: VehicleParams, config: LaneKeepingConfig) -> dict:
    """``name -> factory`` of the controllers a lap can drive."""
    return {
        "baseline": lambda: BaselineController(vehicle, track),
        "mpc": lambda: MPCPolicy(
            QPMPC(track, vehicle, config),
            {"W_d": 1.0, "dbar": 0.0, "W_th": 1.0, "W_dd": 1.0},
        ),
    }


def _run_metrics(run, track: Track, config, lane_width, vehicle, wall: float, steps: int) -> dict:
    """One controller's metrics: the run's own, whole-car violations and the wall time."""
    n = len(run.u)
    if config.follows_track:  # the width at each sample's station
        width = track.lane_width(torch.as_tensor(run.s[:n])).numpy()
    else:
        width = np.full(n, float(lane_width))
    return {
        **run.metrics(width if config.follows_track else float(lane_width), vx=vehicle.vx),
        "whole_car_violations": int(
            np.count_nonzero(np.abs(run.d[:n]) > (width - CAR_WIDTH) / 2.0)
        ),
        "wall_s": wall,
        "ms_per_step": 1e3 * wall / steps,
    }


__all__ = ["COMMONROAD_SUFFIXES", "MAX_LAPS", "check_laps", "load_road", "run_lap"]
