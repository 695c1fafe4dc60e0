"""Steady-state cornering of any plant or model: the settled yaw rate and lateral acceleration
at a constant wheel angle, and the effective understeer gradient (used to compare the cars).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import InvalidInputError
from ..mpc.validate import DTYPE, check_number
from ..paper import DELTA, NU, NX, VY, R, S
from .commonroad import CommonRoadPlant
from .model import FrenetBicycle
from .pacejka import NonlinearPlant


# ============================================================================================
# steady-state cornering
# ============================================================================================
@dataclass(frozen=True)
class SteadyStateResponse:
    """Settled response to a constant wheel angle.

    Attributes
    ----------
    delta : float
        Wheel angle held [rad].
    yaw_rate : float
        Settled yaw rate ``r`` [rad/s] (mean over the averaging window).
    lateral_acceleration : float
        Settled body-frame lateral acceleration [m/s^2] (mean over the window).
    lateral_velocity : float
        Settled body-frame lateral velocity ``vy`` [m/s].
    sideslip : float
        ``atan2(vy, vx)`` [rad].
    spread : float
        ``max - min`` of the yaw rate over the window [rad/s] (how well it settled).
    """

    delta: float
    yaw_rate: float
    lateral_acceleration: float
    lateral_velocity: float
    sideslip: float
    spread: float


def steady_state_response(
    model: FrenetBicycle | NonlinearPlant | CommonRoadPlant,
    delta: float,
    duration: float = 5.0,
    average: float = 1.0,
    s0: float = 0.0,
) -> SteadyStateResponse:
    """Hold the wheel angle ``delta`` (``u = 0``) from straight driving and measure the result.

    The car starts at ``x = (0, 0, s0, 0, 0, delta)`` (for :class:`NonlinearPlant` with
    ``delta_cmd = delta``, so the actuator is settled) and is stepped with zero steering rate
    for ``duration`` seconds; yaw rate and lateral acceleration are averaged over the last
    ``average`` seconds. The Frenet part of the state does not affect ``vy`` and ``r``, but
    keep the path away from the track's curvature singularity (``1 - kappa d = 0``), e.g. use a
    straight track or one whose radius matches the response.

    Parameters
    ----------
    model : FrenetBicycle, NonlinearPlant or CommonRoadPlant
        Anything with the matching ``step`` / ``lateral_acceleration``.
    delta : float
        Wheel angle [rad].
    duration, average : float
        Simulated time and averaging window [s] (``average <= duration``).
    s0 : float
        Initial arc length [m].

    Returns
    -------
    SteadyStateResponse
    """
    duration = check_number(duration, "duration", low=0.0, open_low=True)
    average = check_number(average, "average", low=0.0, open_low=True)
    if average > duration:
        raise InvalidInputError(f"average ({average}) must be <= duration ({duration})")
    if not math.isfinite(delta):
        raise InvalidInputError(f"delta must be finite, got {delta}")
    dt = model.dt
    n = max(1, round(duration / dt))
    n_avg = max(1, min(n, round(average / dt)))
    x0 = torch.zeros(NX, dtype=DTYPE)
    x0[S] = s0
    x0[DELTA] = delta
    u = torch.zeros(NU, dtype=DTYPE)
    rs: list[float] = []
    ays: list[float] = []
    vys: list[float] = []
    with torch.no_grad():
        if isinstance(model, CommonRoadPlant):
            model.reset(x0)
            for _ in range(n):
                x = model.step(0.0)
                rs.append(float(x[R]))
                vys.append(float(x[VY]))
                ays.append(model.lateral_acceleration())
            vx = model.vx
        elif isinstance(model, NonlinearPlant):
            xp = model.initial_state(x0)
            for _ in range(n):
                xp = model.step(xp, u)
                rs.append(float(xp[R]))
                vys.append(float(xp[VY]))
                ays.append(float(model.lateral_acceleration(xp)))
            vx = model.params.vx
        else:
            x = x0
            for _ in range(n):
                x = model.step(x, u)
                rs.append(float(x[R]))
                vys.append(float(x[VY]))
                ays.append(float(model.lateral_acceleration(x, u)))
            vx = model.params.vx
    r_win = np.asarray(rs[-n_avg:])
    vy_mean = float(np.mean(vys[-n_avg:]))
    return SteadyStateResponse(
        delta=float(delta),
        yaw_rate=float(r_win.mean()),
        lateral_acceleration=float(np.mean(ays[-n_avg:])),
        lateral_velocity=vy_mean,
        sideslip=math.atan2(vy_mean, vx),
        spread=float(r_win.max() - r_win.min()),
    )


def effective_understeer_gradient(
    delta: float, yaw_rate: float, vx: float, wheelbase: float
) -> float:
    """Understeer gradient ``K = (delta - L r / vx) / (vx r)`` [rad/(m/s^2)] of a steady turn.

    From ``delta = L/R + K a_y`` with ``R = vx / r`` and ``a_y = vx r`` (Gillespie 1992).
    """
    if yaw_rate == 0 or vx == 0:
        raise InvalidInputError("yaw_rate and vx must be nonzero")
    return (delta - wheelbase * yaw_rate / vx) / (vx * yaw_rate)


__all__ = [
    "SteadyStateResponse",
    "effective_understeer_gradient",
    "steady_state_response",
]
