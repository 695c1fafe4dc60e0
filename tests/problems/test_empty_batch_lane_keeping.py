"""The paper's lane-keeping QP-MPC with a batch of 0: empty answers and empty gradients on the
real-time iteration and SQP, ``grad="qp"`` and ``grad="map"``, hard and soft lanes."""

from __future__ import annotations

import pytest
import torch
from conftest import F64

from lmpcil.mpc import LayerConfig
from lmpcil.problems.lane_keeping import QPMPC, LaneKeepingConfig

N = 8


@pytest.mark.parametrize(
    "layer",
    [{}, {"sqp_iters": 3}, {"grad": "map"}, {"grad": "map", "sqp_iters": 3}],
    ids=["rti-qp", "sqp-qp", "rti-map", "sqp-map"],
)
@pytest.mark.parametrize("soft", [False, True], ids=["hard", "soft"])
def test_lane_keeping_batch_zero(track, layer, soft):
    mpc = QPMPC(track, config=LaneKeepingConfig(horizon=N, soft=soft, layer=LayerConfig(**layer)))
    x0 = torch.zeros(0, 6, dtype=F64, requires_grad=True)
    theta = {
        k: torch.ones(0, dtype=F64, requires_grad=True) for k in ("W_d", "dbar", "W_th", "W_dd")
    }
    res = mpc(x0, theta)
    assert res.u.shape == (0, N, 1) and res.x.shape == (0, N + 1, 6) and res.u0.shape == (0, 1)
    assert res.info.active_lane.shape == (0, N) and res.info.slack.shape[0] == 0
    assert res.info.status == [] and res.info.sqp_status == []
    (res.u.sum() + res.x.sum()).backward()
    assert x0.grad.shape == (0, 6)
    assert all(t.grad is not None and t.grad.shape == (0,) for t in theta.values())
    # a (0, P) theta and the empty answer as the next call's warm start
    again = mpc(torch.zeros(0, 6, dtype=F64), torch.zeros(0, 4, dtype=F64), warm=res)
    assert again.u.shape == (0, N, 1)
