"""The benchmark's problem: the paper's condensed QP for a seeded batch of states along the lap
(a third near a lane edge, heading outward, some targets beyond the lane, so that lane rows are
active), its loss and the central-difference reference gradient.
"""

from __future__ import annotations

import torch

from ...errors import InfeasibleError
from ...mpc import LayerConfig, Parametrization
from ...paper import TH, D
from ...problems.lane_keeping import QPMPC, LaneKeepingConfig
from ...problems.seeded import LANE_WIDTH, LEARNABLE, SeededBatch, seeded_batch

FD_STEP = 1e-6


# The finite-difference reference: our kkt pipeline with DAQP (an exact dual active-set solver)
# forward, polished to round-off. OSQP at eps 1e-10 stalls ("solved inaccurate" after 20000
# iterations) on some N = 40 instances.
REF_SOLVER = "daqp"


# ------------------------------------------------------------------------------- the problem
# the seeded batch lives with the problems (the layer's tests use it too); the bench's names
Problem = SeededBatch
make_problem = seeded_batch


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
