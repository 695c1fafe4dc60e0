"""The cost Hessian's factors in the KKT backward on the paper's lane keeping, hard and soft
lane rows (the declared problems and the mechanism: ``tests/mpc/test_cost_hessian_factors.py``):
answers equal and gradients in ``x0`` and the learnable weights and reference to 1e-12 against
the dense ``dH``, at starts near the walls (lane rows active)."""

from __future__ import annotations

import pytest
import torch
from _hessian_factors import assert_same, both
from conftest import F64

from lmpcil import QPMPC, LaneKeepingConfig
from lmpcil.mpc import Parametrization

pytest.importorskip("numba")


@pytest.mark.parametrize("soft", [False, True])
def test_the_paper_lane_keeping(monkeypatch, track, soft):
    learn = ("W_d", "dbar", "W_th", "W_dd")
    cfg = LaneKeepingConfig(lane_width=4.0, horizon=20, soft=soft)
    mpc = QPMPC(track, config=cfg, parametrization=Parametrization(learnable=learn))
    gen = torch.Generator().manual_seed(4)
    batch = 8
    x0 = torch.zeros(batch, 6, dtype=F64)
    x0[:, 2] = 300.0 * torch.rand(batch, generator=gen, dtype=F64)  # s
    x0[:, 3] = 1.5 * (2 * torch.rand(batch, generator=gen, dtype=F64) - 1)  # d: near the walls
    x0[:, 4] = 0.1 * (2 * torch.rand(batch, generator=gen, dtype=F64) - 1)  # heading
    theta = 0.5 + torch.rand(batch, len(learn), generator=gen, dtype=F64)

    def loss(res):
        return (res.u[..., 0] * torch.linspace(1, 2, 20, dtype=F64)).sum()

    fact, dense = both(monkeypatch, mpc, x0, theta, loss)
    assert any(bool(a.any()) for a in fact[0].info.active.values())
    assert_same(fact, dense)
