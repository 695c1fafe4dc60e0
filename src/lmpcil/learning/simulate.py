"""Closed-loop simulation: a policy (MPC or baseline) driving a plant along the track.

A *policy* is any callable ``u = policy(x)`` mapping MPC states ``(B, 6)`` to steering rates
``(B, 1)``; a *plant* is a :class:`lmpcil.vehicle.Plant` (``initial_state``, ``step``,
``observe``, ``lateral_acceleration``, ``describe``): a built-in one or a class of the user's
own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError
from ..metrics import trajectory_metrics
from ..mpc.validate import DTYPE
from ..paper import DELTA, DT, TH, VY, D, S
from ..vehicle import VehicleParams


@dataclass(frozen=True)
class BaselineController:
    """A simple lane-keeping controller (the reference point for the learned ones).

    Wheel-angle target = curvature feedforward for steady cornering (``L kappa + K vx^2
    kappa``, see :meth:`VehicleParams.steady_state_steering`) plus state feedback on the
    offset and heading error, ``- k_d (d - d_ref) - k_th th``; the steering rate drives the
    wheel angle to it with time constant ``tau`` and is clipped to the car's rate limit.

    Attributes
    ----------
    vehicle : VehicleParams
    track : object with ``curvature(s)``
    k_d : float
        Offset gain [rad/m].
    k_th : float
        Heading gain [rad/rad].
    tau : float
        Steering servo time constant [s].
    d_ref : float
        Target offset [m].
    preview_m : float
        Curvature is read this far ahead [m] (a driver looks ahead).
    """

    vehicle: VehicleParams
    track: Any
    k_d: float = 0.05
    k_th: float = 0.6
    tau: float = 0.25
    d_ref: float = 0.0
    preview_m: float = 5.0

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        p = self.vehicle
        kappa = self.track.curvature(x[..., S] + self.preview_m)
        feedforward = (p.wheelbase + p.understeer_gradient * p.vx**2) * kappa
        target = feedforward - self.k_d * (x[..., D] - self.d_ref) - self.k_th * x[..., TH]
        rate = (target - x[..., DELTA]) / self.tau
        return torch.clamp(rate, -p.delta_rate_max, p.delta_rate_max).unsqueeze(-1)


class MPCPolicy:
    """Wrap an MPC layer (:class:`~lmpcil.QPMPC`, any :class:`~lmpcil.mpc.LinearizedMPC` or
    :class:`~lmpcil.mpc.NLPMPC`) with fixed parameters as a closed-loop policy ``u = pi(x)``.

    The policy, not the layer, carries the closed loop's warm start: each call passes the
    previous call's result (``warm=``); :meth:`reset` starts the next loop cold, or from
    ``warm`` (a :class:`~lmpcil.mpc.WarmStart`, e.g. a demonstration's recent inputs).
    """

    def __init__(self, mpc, theta=None):
        self.mpc = mpc
        self.theta = theta
        self.last_info = None
        self._warm = None

    def reset(self, warm=None) -> None:
        """Start the next call cold (or from ``warm``)."""
        self._warm = warm
        self.last_info = None

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        try:
            res = self.mpc(x, self.theta, warm=self._warm)
        except Exception:
            self._warm = None  # a failed call: the next one starts cold
            raise
        self._warm = res.warm
        self.last_info = res.info
        return res.u0


@dataclass
class Trajectory:
    """A simulated run, batch of one unless stated: all numpy, SI units.

    ``t`` (T+1,) [s]; ``x`` (T+1, 6) MPC states; ``u`` (T, 1) steering rate [rad/s];
    ``a_y`` (T+1,) lateral acceleration [m/s^2].
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    a_y: np.ndarray

    @property
    def s(self) -> np.ndarray:
        return self.x[:, S]

    @property
    def d(self) -> np.ndarray:
        return self.x[:, D]

    def metrics(
        self,
        lane_width: Any,
        d_ref: np.ndarray | None = None,
        dt: float = DT,
        vx: float | None = None,
    ) -> dict:
        """:func:`lmpcil.metrics.trajectory_metrics` of this run.

        Evaluated on the ``T`` samples at which an input was applied (the final state is
        dropped so that every sample has its steering rate); ``d_ref`` must have ``T`` or
        ``T + 1`` samples (a longer one is cut). ``lane_width``: a number, or one width per
        sample (``T``) on a road whose width varies.
        """
        kwargs = {} if vx is None else {"vx": vx}
        n = len(self.u)
        ref = None if d_ref is None else np.asarray(d_ref)[:n]
        out = trajectory_metrics(
            self.d[:n],
            ref,
            lane_width=lane_width,
            dt=dt,
            a_y=self.a_y[:n],
            th=self.x[:n, TH],
            vy=self.x[:n, VY],
            delta_dot=self.u[:, 0],
            **kwargs,
        )
        out["max_abs_d_m"] = float(np.abs(self.d[:n]).max())
        out["mean_d_m"] = float(self.d[:n].mean())
        return out


def closed_loop(
    plant, policy, x0, steps: int, progress: bool = False, desc: str = "closed loop"
) -> Trajectory:
    """Simulate ``policy`` on ``plant`` (a :class:`lmpcil.vehicle.Plant`) for ``steps`` steps
    from MPC state ``x0`` (6,).

    Runs under ``torch.no_grad()``. Returns a :class:`Trajectory`.
    """
    if steps < 1:
        raise InvalidInputError(f"steps must be >= 1, got {steps}")
    x0 = torch.as_tensor(x0, dtype=DTYPE).reshape(1, -1)
    if hasattr(policy, "reset"):
        policy.reset()
    xs, us, ays = [], [], []
    with torch.no_grad():
        xp = plant.initial_state(x0)
        iterator = range(steps)
        if progress:
            from tqdm.auto import tqdm

            iterator = tqdm(iterator, desc=desc, unit="step", leave=False)
        for _ in iterator:
            x = plant.observe(xp)
            u = policy(x)
            xs.append(x[0])
            us.append(u[0])
            ays.append(plant.lateral_acceleration(xp)[0])
            xp = plant.step(xp, u)
        xs.append(plant.observe(xp)[0])
        ays.append(plant.lateral_acceleration(xp)[0])
    dt = float(getattr(plant, "dt", 0.1))
    return Trajectory(
        np.arange(steps + 1) * dt,
        torch.stack(xs).numpy(),
        torch.stack(us).numpy(),
        torch.stack(ays).numpy(),
    )


def lap_steps(track_length: float, vx: float, dt: float = DT) -> int:
    """Number of steps of ``dt`` to drive one lap of ``track_length`` at ``vx``."""
    return int(math.ceil(track_length / (vx * dt)))


__all__ = ["BaselineController", "MPCPolicy", "Trajectory", "closed_loop", "lap_steps"]
