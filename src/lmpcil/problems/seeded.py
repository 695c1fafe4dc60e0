"""A seeded batch of the paper's lane-keeping problem: states along the lap (a third near a
lane edge, heading outward, some targets beyond the lane, so that lane rows are active), cost
parameters and loss weights. The benchmark (:mod:`lmpcil.studies.bench`) measures on it and
the tests of the layer check gradients on it.
"""

from __future__ import annotations

import numpy as np
import torch

from ..mpc.validate import DTYPE
from ..paper import DEFAULT_LANE_WIDTH, DELTA, NX, TH, VY, D, R, S
from ..vehicle import VehicleParams

#: The cost parameters the batch's ``theta`` holds, in its column order.
LEARNABLE = ("W_d", "dbar", "W_th", "W_dd", "W_N", "dbar_N")

LANE_WIDTH = DEFAULT_LANE_WIDTH


class SeededBatch:
    """A seeded batch: states ``x0`` (B, 6), parameters ``theta`` (B, 6), loss weights ``w``."""

    def __init__(self, x0: torch.Tensor, theta: torch.Tensor, w: torch.Tensor):
        self.x0, self.theta, self.w = x0, theta, w

    def loss(self, u0: torch.Tensor) -> torch.Tensor:
        """``sum(u0 * w)``."""
        return (u0 * self.w).sum()


def seeded_batch(
    track,
    batch: int,
    seed: int = 0,
    vehicle: VehicleParams | None = None,
    lane_width: float = LANE_WIDTH,
) -> SeededBatch:
    """Sample ``batch`` states along ``track`` and cost parameters (seeded).

    About a third of the states lie 0.3-0.6 m inside a lane edge heading outward (up to
    0.03 rad); the others within 1 m of the centerline. The yaw rate and wheel angle follow the
    local curvature (steady cornering) plus noise. Parameters: ``W_d, W_th`` in [0.5, 2],
    ``W_dd`` in [5, 20] (with ``W_dd`` about 1 most first inputs sit at the rate limit, where
    the gradient is zero), ``W_N`` in [1, 5], ``dbar, dbar_N`` in [-1, 1] except for about one
    element in eight whose targets lie beyond the lane edge (|dbar| = 2.6 m), which activates
    the lane. Element 0 (the whole batch when ``batch = 1``) is always an interior state with
    targets inside the lane.
    """
    vehicle = vehicle or VehicleParams()
    rng = np.random.default_rng(seed)
    half = lane_width / 2.0
    s = rng.uniform(0.0, float(track.length), batch)
    kappa = track.curvature(torch.as_tensor(s, dtype=DTYPE)).numpy()
    edge = rng.uniform(size=batch) < 1.0 / 3.0
    edge[0] = False
    side = rng.choice([-1.0, 1.0], batch)
    d = np.where(edge, side * (half - rng.uniform(0.3, 0.6, batch)), rng.uniform(-1, 1, batch))
    th = np.where(edge, side * rng.uniform(0.0, 0.03, batch), rng.normal(0.0, 0.02, batch))
    vx = vehicle.vx
    x0 = np.zeros((batch, NX))
    x0[:, VY] = rng.normal(0.0, 0.05, batch)
    x0[:, R] = kappa * vx + rng.normal(0.0, 0.01, batch)
    x0[:, S], x0[:, D], x0[:, TH] = s, d, th
    x0[:, DELTA] = np.array([vehicle.steady_state_steering(1.0)]) * kappa + rng.normal(
        0.0, 0.005, batch
    )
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
    return SeededBatch(
        torch.as_tensor(x0, dtype=DTYPE),
        torch.as_tensor(theta, dtype=DTYPE),
        torch.as_tensor(w, dtype=DTYPE),
    )


__all__ = ["LANE_WIDTH", "LEARNABLE", "SeededBatch", "seeded_batch"]
