"""The benchmark's problem: the paper's condensed QP for a seeded batch of states along the lap
(a third near a lane edge, heading outward, some targets beyond the lane, so that lane rows are
active), its loss and the central-difference reference gradient.
"""

from __future__ import annotations

import numpy as np
import torch

from ...errors import InfeasibleError
from ...mpc import LayerConfig, Parametrization
from ...mpc.validate import DTYPE
from ...paper import DEFAULT_LANE_WIDTH, DELTA, NX, TH, VY, D, R, S
from ...problems.lane_keeping import QPMPC, LaneKeepingConfig
from ...vehicle import VehicleParams

LEARNABLE = ("W_d", "dbar", "W_th", "W_dd", "W_N", "dbar_N")


LANE_WIDTH = DEFAULT_LANE_WIDTH


FD_STEP = 1e-6


# The finite-difference reference: our kkt pipeline with DAQP (an exact dual active-set solver)
# forward, polished to round-off. OSQP at eps 1e-10 stalls ("solved inaccurate" after 20000
# iterations) on some N = 40 instances.
REF_SOLVER = "daqp"


# ------------------------------------------------------------------------------- the problem
class Problem:
    """A seeded batch: states ``x0`` (B, 6), parameters ``theta`` (B, 6), loss weights ``w``."""

    def __init__(self, x0: torch.Tensor, theta: torch.Tensor, w: torch.Tensor):
        self.x0, self.theta, self.w = x0, theta, w

    def loss(self, u0: torch.Tensor) -> torch.Tensor:
        """``sum(u0 * w)``."""
        return (u0 * self.w).sum()


def make_problem(
    track,
    batch: int,
    seed: int = 0,
    vehicle: VehicleParams | None = None,
    lane_width: float = LANE_WIDTH,
) -> Problem:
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
    return Problem(
        torch.as_tensor(x0, dtype=DTYPE),
        torch.as_tensor(theta, dtype=DTYPE),
        torch.as_tensor(w, dtype=DTYPE),
    )


def _make_mpc(track, horizon: int, **config) -> QPMPC:
    cfg = LaneKeepingConfig(lane_width=LANE_WIDTH, horizon=horizon, layer=LayerConfig(**config))
    return QPMPC(track, config=cfg, parametrization=Parametrization(learnable=LEARNABLE))


def _make_feasible(mpc: QPMPC, problem: Problem, tries: int = 50) -> None:
    """Pull infeasible states toward the centerline (in place) until the batch solves."""
    for _ in range(tries):
        mpc.reset()
        try:
            with torch.no_grad():
                mpc(problem.x0, problem.theta)
            return
        except InfeasibleError as exc:
            b = exc.batch_index
            problem.x0[b, D] *= 0.5
            problem.x0[b, TH] = 0.0
    raise RuntimeError("could not make the benchmark batch feasible")  # pragma: no cover


def finite_difference_grad(mpc: QPMPC, problem: Problem, step: float = FD_STEP) -> torch.Tensor:
    """Central differences of the loss w.r.t. ``theta`` (B, 6), 2 batched calls per column."""
    grad = torch.zeros_like(problem.theta)
    with torch.no_grad():
        for j in range(problem.theta.shape[1]):
            u = []
            for sign in (1.0, -1.0):
                theta = problem.theta.clone()
                theta[:, j] += sign * step
                mpc.reset()
                u.append(mpc(problem.x0, theta).u0)
            grad[:, j] = (problem.w * (u[0] - u[1]) / (2.0 * step)).squeeze(-1)
    return grad


#: Every backend the grid measures (optional peers are skipped, with a note, when missing).
BACKENDS = (
    "kkt",
    "kkt-daqp",
    "kkt-osqp",
    "kkt-torch",
    "cvxpylayers",
    "osqp.nn.torch",
    "proxsuite",
    "qpth",
)


__all__ = [
    "BACKENDS",
    "FD_STEP",
    "LANE_WIDTH",
    "LEARNABLE",
    "Problem",
    "REF_SOLVER",
    "finite_difference_grad",
    "make_problem",
]
