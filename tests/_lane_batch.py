"""A seeded batch of lane-keeping problems for the tests of the lower layers (``problems``,
``vehicle``), built from the public API of those layers only: the same sampling as the
benchmark's problem (``lmpcil.studies.bench.make_problem``, checked equal in
``tests/studies/test_bench_problem.py``), so that these tests need not import the application."""

from __future__ import annotations

import numpy as np
import torch

from lmpcil.paper import DEFAULT_LANE_WIDTH, DELTA, NX, TH, VY, D, R, S
from lmpcil.vehicle import VehicleParams

#: The parameters the batch's ``theta`` columns hold, in order.
LEARNABLE = ("W_d", "dbar", "W_th", "W_dd", "W_N", "dbar_N")


class LaneBatch:
    """States ``x0`` (B, 6), parameters ``theta`` (B, 6) in the order of :data:`LEARNABLE`,
    loss weights ``w`` (B, 1)."""

    def __init__(self, x0: torch.Tensor, theta: torch.Tensor, w: torch.Tensor):
        self.x0, self.theta, self.w = x0, theta, w

    def loss(self, u0: torch.Tensor) -> torch.Tensor:
        """``sum(u0 * w)``."""
        return (u0 * self.w).sum()


def lane_batch(
    track,
    batch: int,
    seed: int = 0,
    vehicle: VehicleParams | None = None,
    lane_width: float = DEFAULT_LANE_WIDTH,
) -> LaneBatch:
    """``batch`` states along ``track`` and cost parameters (seeded): about a third 0.3-0.6 m
    inside a lane edge heading outward, about one in eight with targets beyond the lane
    (|dbar| = 2.6 m); element 0 interior with targets inside the lane."""
    vehicle = vehicle or VehicleParams()
    rng = np.random.default_rng(seed)
    half = lane_width / 2.0
    s = rng.uniform(0.0, float(track.length), batch)
    kappa = track.curvature(torch.as_tensor(s, dtype=torch.float64)).numpy()
    edge = rng.uniform(size=batch) < 1.0 / 3.0
    edge[0] = False
    side = rng.choice([-1.0, 1.0], batch)
    d = np.where(edge, side * (half - rng.uniform(0.3, 0.6, batch)), rng.uniform(-1, 1, batch))
    th = np.where(edge, side * rng.uniform(0.0, 0.03, batch), rng.normal(0.0, 0.02, batch))
    x0 = np.zeros((batch, NX))
    x0[:, VY] = rng.normal(0.0, 0.05, batch)
    x0[:, R] = kappa * vehicle.vx + rng.normal(0.0, 0.01, batch)
    x0[:, S], x0[:, D], x0[:, TH] = s, d, th
    steer = np.array([vehicle.steady_state_steering(1.0)]) * kappa
    x0[:, DELTA] = steer + rng.normal(0.0, 0.005, batch)
    theta = np.column_stack(
        (
            rng.uniform(0.5, 2.0, batch),
            rng.uniform(-1.0, 1.0, batch),
            rng.uniform(0.5, 2.0, batch),
            rng.uniform(5.0, 20.0, batch),
            rng.uniform(1.0, 5.0, batch),
            rng.uniform(-1.0, 1.0, batch),
        )
    )
    beyond = rng.uniform(size=batch) < 1.0 / 8.0
    beyond[0] = False
    theta[beyond, 1] = side[beyond] * 2.6
    theta[beyond, 5] = side[beyond] * 2.6
    w = rng.normal(size=(batch, 1))
    return LaneBatch(*(torch.as_tensor(a, dtype=torch.float64) for a in (x0, theta, w)))
