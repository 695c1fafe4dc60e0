"""Driving a lap: the human driver model in closed loop with a plant.

:func:`drive` runs a :class:`~lmpcil.human.driver.HumanDriver` on a plant (any
:class:`lmpcil.vehicle.Plant`, driven as a batch of one, or CommonRoad's car through its own
function, :class:`~lmpcil.vehicle.CommonRoadPlant`, which drove the shipped demonstrations)
for whole laps (or an open road start to end) and records them as :class:`LapRecord` columns
in the demonstration file format.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError
from ..interfaces import Road, as_road
from ..mpc.validate import DTYPE, check_count
from ..paper import DT, TH, D, S
from ..vehicle import VehicleParams
from ..vehicle.plant import check_plant, describe_record
from .driver import HumanDriver


# ============================================================================================
# plants and the driving loop
# ============================================================================================
class _OneCar:
    """A batched :class:`~lmpcil.vehicle.Plant` driven as one car (a batch of one): the
    driving loop's view of it (``reset``, ``step``, ``lateral_acceleration``,
    ``global_pose``, ``speed``), as :class:`~lmpcil.vehicle.CommonRoadPlant` has it.

    The state handed to the driver is the plant's ``observe`` with ``s`` wrapped into
    ``[0, L)`` on a closed lap; the global pose is the plant's ``global_pose(xp)`` when it has
    one, else the road's ``to_cartesian`` of the observed (unwrapped) pose; the speed the
    plant's ``speed(xp)`` when it has one, else ``describe()["params"]["vx"]``, else
    :attr:`VehicleParams.vx`.
    """

    def __init__(self, plant: Any, road: Road):
        self.plant = check_plant(plant)
        self.track = road
        self.dt = float(plant.dt)
        vx = (describe_record(plant).get("params") or {}).get("vx")
        self._vx = float(vx) if isinstance(vx, int | float) else float(VehicleParams().vx)
        self._xp: torch.Tensor | None = None

    def _require(self) -> torch.Tensor:
        if self._xp is None:  # pragma: no cover - drive() resets first
            raise InvalidInputError("call reset(x) before step()")
        return self._xp

    def reset(self, x: torch.Tensor) -> torch.Tensor:
        """Place the car at ``x = (vy, r, s, d, th, delta)``; returns the state."""
        with torch.no_grad():
            self._xp = self.plant.initial_state(torch.as_tensor(x, dtype=DTYPE).reshape(1, -1))
        return self.state()

    def _observed(self) -> torch.Tensor:
        return self.plant.observe(self._require())[0]

    def state(self) -> torch.Tensor:
        """The observed state ``(6,)``, ``s`` wrapped on a closed lap."""
        x = self._observed().clone()
        if self.track.closed:
            x[S] = torch.remainder(x[S], float(self.track.length))
        return x

    def step(self, u: float) -> torch.Tensor:
        """Advance ``dt`` with steering rate ``u`` held; returns the state."""
        with torch.no_grad():
            self._xp = self.plant.step(self._require(), torch.tensor([[float(u)]], dtype=DTYPE))
        return self.state()

    def lateral_acceleration(self) -> float:
        """Lateral acceleration [m/s^2]."""
        with torch.no_grad():
            return float(self.plant.lateral_acceleration(self._require()).reshape(-1)[0])

    def global_pose(self) -> tuple[float, float, float]:
        """Global ``(x, y, psi)`` [m, m, rad]."""
        xp = self._require()
        own = getattr(self.plant, "global_pose", None)
        if callable(own):
            gx, gy, gp = (float(v) for v in torch.as_tensor(own(xp)).reshape(-1)[:3])
            return gx, gy, gp
        x = self._observed()
        px, py, ppsi = self.track.to_cartesian(x[S], x[D], x[TH])
        return float(px), float(py), float(ppsi)

    @property
    def speed(self) -> float:
        """Longitudinal speed [m/s]."""
        own = getattr(self.plant, "speed", None)
        if callable(own):
            return float(torch.as_tensor(own(self._require())).reshape(-1)[0])
        return self._vx


def _one_car(plant: Any, road: Road) -> Any:
    """The driving loop's car: :class:`~lmpcil.vehicle.CommonRoadPlant` itself (one car
    through CommonRoad's function), any other :class:`~lmpcil.vehicle.Plant` as a batch of
    one (:class:`_OneCar`); anything else refused naming what it lacks."""
    from ..vehicle import CommonRoadPlant

    if isinstance(plant, CommonRoadPlant):
        return plant
    return _OneCar(plant, road)


def TorchPlantAdapter(  # noqa: N802 - the removed class's name, kept for old code
    track: Any, params: VehicleParams | None = None, dt: float = DT, substeps: int = 10
) -> Any:
    """Deprecated: :func:`drive` takes any batched plant now; pass
    ``NonlinearPlant(params, track, dt=dt, substeps=substeps)`` itself.

    Returns that plant (what ``drive`` drove through this adapter, the same numbers) with a
    :class:`DeprecationWarning`; the adapter's own methods (``reset``, ``global_pose``, ...)
    are gone.
    """
    import warnings

    from ..vehicle import NonlinearPlant

    warnings.warn(
        "lmpcil.human.TorchPlantAdapter is deprecated: drive() takes any lmpcil.vehicle.Plant; "
        "pass NonlinearPlant(VehicleParams(), track, dt=dt, substeps=substeps) itself",
        DeprecationWarning,
        stacklevel=2,
    )
    return NonlinearPlant(params if params is not None else VehicleParams(), track, dt, substeps)


@dataclass
class LapRecord:
    """Signals of one recorded lap (numpy arrays of equal length, 10 Hz).

    Attributes
    ----------
    columns : dict of str to numpy.ndarray
        One array per data column (see :data:`lmpcil.human.demos.COLUMNS`).
    target : numpy.ndarray
        The driver's target offset at the car's ``s`` [m] (diagnostic, not written).
    """

    columns: dict[str, np.ndarray] = field(default_factory=dict)
    target: np.ndarray = field(default_factory=lambda: np.zeros(0))


#: The recorded columns, in the order of a row of ``_drive_rows``.
_COLUMNS = (
    "time",
    "s",
    "d",
    "heading_error",
    "vy",
    "yaw_rate",
    "steering_angle",
    "steering_rate",
    "curvature",
    "x",
    "y",
    "psi",
    "lateral_acceleration",
    "vx",
)


def drive(
    track: Any,
    driver: HumanDriver,
    plant: Any,
    laps: int,
    max_steps: int | None = None,
    d0: float | None = None,
    progress: bool = False,
    desc: str = "",
) -> list[LapRecord]:
    """Drive ``laps`` laps continuously and cut the record into laps at each start-line crossing.

    The car starts at ``s = 0`` (on the straight before curve 1) at the driver's preferred
    offset (or ``d0``), straight ahead, and then drives without interruption; a new lap starts
    at the first sample after ``s`` wraps from ``L`` to 0, so laps 2.. begin in the state in
    which the previous one ended. An open road (``track.closed`` False) is driven once, and
    the record ends at the last sample before ``s`` reaches its end.

    Parameters
    ----------
    track : Track
        The road (any :class:`~lmpcil.interfaces.Road`).
    driver : HumanDriver
        The driver (reset here).
    plant : Plant or CommonRoadPlant
        The car: any :class:`~lmpcil.vehicle.Plant` (e.g.
        :class:`~lmpcil.vehicle.NonlinearPlant`, :class:`~lmpcil.vehicle.MultiBodyBatch`, a
        class of the user's own), driven as a batch of one (the recorded ``x, y, psi`` are the
        plant's ``global_pose(xp)`` if it has one, else the road's ``to_cartesian`` of the
        observed pose; ``vx`` its ``speed(xp)``, else ``describe()["params"]["vx"]``, else
        :attr:`VehicleParams.vx`); or :class:`~lmpcil.vehicle.CommonRoadPlant`, CommonRoad's
        car one at a time through its own function (the shipped demonstrations': its own
        pose and measured speed).
    laps : int
        Number of laps.
    max_steps : int, optional
        Stop after this many samples in total (short runs for tests); the last lap may then
        be incomplete.
    d0 : float, optional
        Initial lateral offset [m] (default: the driver's target at ``s = 0``).
    progress : bool
        Show a tqdm progress bar.
    desc : str
        Progress-bar label.

    Returns
    -------
    list of LapRecord
        Columns ``time`` (from each lap's start), ``s, d, heading_error, vy, yaw_rate,
        steering_angle, steering_rate, curvature, x, y, psi, lateral_acceleration, vx``.
    """
    road = as_road(track)
    laps = check_count(laps, "laps", 1)
    if not road.closed and laps != 1:
        raise InvalidInputError(
            f"track {road.name!r} is an open road, driven once from start to "
            f"end: laps must be 1, got {laps}"
        )
    plant = _one_car(plant, road)
    x = _start(driver, plant, d0)
    est = int(math.ceil(laps * float(road.length) / (plant.speed * driver.params.dt)))
    total = est if max_steps is None else min(est, int(max_steps))
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=desc, unit="step", leave=True)
    try:
        records, targets = _drive_rows(road, driver, plant, x, laps, max_steps, bar)
    finally:
        if bar is not None:
            bar.close()
    return _lap_records(records, targets)


def _start(driver: HumanDriver, plant: Any, d0: float | None) -> torch.Tensor:
    """Place the car at ``s = 0``, straight ahead, at ``d0`` or the driver's target offset
    there (the driver reset with it, its style drawn once); returns the state."""
    x0 = torch.zeros(6, dtype=DTYPE)
    x = plant.reset(x0)
    driver.reset(x, plant.global_pose(), plant.speed)
    start = float(driver.target_offset(0.0)) if d0 is None else float(d0)
    x0[3] = start
    x = plant.reset(x0)
    driver.reset(x, plant.global_pose(), plant.speed, draw_style=False)
    return x


def _drive_rows(
    road: Road,
    driver: HumanDriver,
    plant: Any,
    x: torch.Tensor,
    laps: int,
    max_steps: int | None,
    bar: Any,
) -> tuple[list[list[list[float]]], list[list[float]]]:
    """The driving loop of :func:`drive`: one row of :data:`_COLUMNS` and one target offset
    per sample, a new list of each at each start-line crossing."""
    dt = driver.params.dt
    length = float(road.length)
    records: list[list[list[float]]] = [[]]
    targets: list[list[float]] = [[]]
    lap, k_start, k = 0, 0, 0
    s_prev = float(x[S])
    while max_steps is None or k < max_steps:
        s_now = float(x[S])
        if not road.closed and s_now >= length:
            break  # the end of an open road
        if k > 0 and s_now < s_prev - 0.5 * length:
            lap += 1
            if lap == laps:
                break
            driver.new_lap()
            records.append([])
            targets.append([])
            k_start = k
        s_prev = s_now
        pose = plant.global_pose()
        vx = plant.speed
        a_y = plant.lateral_acceleration()
        u = driver.act(x, pose, vx)
        xs = [float(v) for v in x]
        kappa = float(road.curvature(torch.tensor(s_now, dtype=DTYPE)))
        records[-1].append(
            [(k - k_start) * dt, xs[2], xs[3], xs[4], xs[0], xs[1], xs[5], u, kappa]
            + [pose[0], pose[1], pose[2], a_y, vx]
        )
        targets[-1].append(driver.last_target)
        x = plant.step(u)
        k += 1
        if bar is not None:
            bar.update(1)
            if k % 50 == 0:
                bar.set_postfix(lap=f"{lap + 1}/{laps}")
    return records, targets


def _lap_records(records: list[list[list[float]]], targets: list[list[float]]) -> list[LapRecord]:
    """The rows of each lap as a :class:`LapRecord` (a lap of fewer than 2 samples dropped)."""
    out = []
    for rows, tg in zip(records, targets, strict=True):
        if len(rows) < 2:
            continue
        arr = np.asarray(rows, dtype=np.float64)
        out.append(
            LapRecord(
                {n: arr[:, i].copy() for i, n in enumerate(_COLUMNS)},
                np.asarray(tg, dtype=np.float64),
            )
        )
    return out


__all__ = [
    "LapRecord",
    "TorchPlantAdapter",
    "drive",
]
