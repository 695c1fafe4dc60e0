"""One closed-loop lap (or an open road, start to end) of the baseline controller and the QP-MPC
with fixed weights on the Pacejka plant: ``lmpcil lap``."""

from __future__ import annotations

import time
from pathlib import Path

import torch

from .._io import check_target, output_dir, write_json
from ..errors import InvalidInputError
from ..learning import BaselineController, MPCPolicy, closed_loop, lap_steps
from ..paper import DEFAULT_LANE_WIDTH, DT
from ..plots import plot_lap, save_figure
from ..problems.lane_keeping import QPMPC, LaneKeepingConfig
from ..road import load_track
from ..vehicle import NonlinearPlant, VehicleParams


def run_lap(
    out: Path,
    track_path: str | None = None,
    lane_width: float = DEFAULT_LANE_WIDTH,
    controllers: tuple[str, ...] = ("baseline", "mpc"),
    laps: float = 1.0,
    progress: bool = True,
    overwrite: bool = False,
) -> dict:
    """Closed-loop lap(s) of the baseline controller and the QP-MPC on the nonlinear plant.

    Writes the directory ``out`` (``lap.png``, ``metrics.json``, ``manifest.json``), all or
    nothing (:func:`lmpcil._io.output_dir`); an existing ``out`` is refused unless
    ``overwrite``. Returns the metrics.
    """
    torch.set_num_threads(1)
    check_target(out, overwrite)
    track = load_track(track_path)
    if not track.closed and laps > 1.0:
        raise InvalidInputError(
            f"track {track.name!r} is an open road ({track.length:.1f} m), driven once from "
            f"start to end: --laps must be at most 1, got {laps:g}"
        )
    vehicle = VehicleParams()
    plant = NonlinearPlant(vehicle, track)
    steps = lap_steps(track.length * laps, vehicle.vx)
    policies = {
        "baseline": lambda: BaselineController(vehicle, track),
        "mpc": lambda: MPCPolicy(
            QPMPC(track, vehicle, LaneKeepingConfig(lane_width=lane_width)),
            {"W_d": 1.0, "dbar": 0.0, "W_th": 1.0, "W_dd": 1.0},
        ),
    }
    unknown = [c for c in controllers if c not in policies]
    if unknown:
        raise InvalidInputError(f"unknown controller(s) {unknown}; choose from {sorted(policies)}")
    x0 = torch.zeros(6, dtype=torch.float64)
    runs, metrics = {}, {}
    for name in controllers:
        t0 = time.perf_counter()
        run = closed_loop(plant, policies[name](), x0, steps, progress=progress, desc=name)
        wall = time.perf_counter() - t0
        runs[name] = run
        metrics[name] = {
            **run.metrics(lane_width, vx=vehicle.vx),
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


__all__ = ["run_lap"]
