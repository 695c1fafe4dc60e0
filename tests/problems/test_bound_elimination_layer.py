"""The layer is unchanged by the elimination of the active variable bounds from its KKT solves
(:func:`lmpcil.mpc.kkt.reduced_kkt_solve_numpy`; the solves themselves:
``tests/mpc/test_bound_elimination.py``): forward and gradients to 1e-10 on the paper's
problem with hard and with soft lane rows (whose slacks at zero are such bounds), against the
same layer with the elimination switched off.
"""

from __future__ import annotations

import pytest
import torch
from conftest import F64

from lmpcil.mpc import kkt


def _counting(monkeypatch) -> list:
    """Record whether each call of the elimination eliminated something."""
    hits: list = []
    inner = kkt._eliminate_bounds

    def spy(*args):
        out = inner(*args)
        hits.append(out is not None)
        return out

    monkeypatch.setattr(kkt, "_eliminate_bounds", spy)
    return hits


def _hard_batch():
    """Starts near the left edge with a reference beyond the right one and a light steering
    weight: every first input at its rate limit (a bound common to the batch)."""
    batch = 6
    x0 = torch.zeros(batch, 6, dtype=F64)
    x0[:, 2] = torch.linspace(100.0, 900.0, batch, dtype=F64)
    x0[:, 3], x0[:, 4] = 1.6, 0.05
    theta = torch.tensor([1.0, -2.0, 1.0, 0.2], dtype=F64).repeat(batch, 1)
    return x0, theta


def _soft_batch():
    gen = torch.Generator().manual_seed(0)
    batch = 24
    x0 = torch.zeros(batch, 6, dtype=F64)
    x0[:, 2] = torch.rand(batch, generator=gen, dtype=F64) * 1000
    x0[:, 3] = (torch.randn(batch, generator=gen, dtype=F64) * 0.8).clamp(-1.8, 1.8)
    theta = torch.tensor([1.0, 0.0, 1.0, 1.0], dtype=F64).repeat(batch, 1)
    theta[:, 1] = torch.randn(batch, generator=gen, dtype=F64) * 2.0  # some beyond the edge
    return x0, theta


@pytest.mark.parametrize("soft", [False, True])
def test_the_layer_is_unchanged_by_the_elimination(track, monkeypatch, soft):
    from lmpcil.problems.lane_keeping import QPMPC, LaneKeepingConfig

    x0, theta = _soft_batch() if soft else _hard_batch()
    weights = torch.linspace(-1, 1, 20, dtype=F64)[:, None]

    from lmpcil.mpc import LayerConfig

    # soft: the soft QP solved whole (a cold call would solve its hard twin instead, where no
    # slack column exists to eliminate; warm calls and the twin's failures solve it whole)
    cfg = LaneKeepingConfig(soft=soft, layer=LayerConfig(warm_active_set=not soft))

    # the LU path, where the elimination serves (the range-space kernel, tried first, solves
    # these systems whole: tests/mpc/test_range_space_kkt.py)
    monkeypatch.setattr(kkt, "_range_space", lambda: None)

    def run():
        mpc = QPMPC(track, config=cfg)
        th = theta.clone().requires_grad_(True)
        res = mpc(x0, th)
        (grad,) = torch.autograd.grad((res.u * weights).sum(), th)
        return res, grad

    with monkeypatch.context() as mp:
        hits = _counting(mp)
        res, grad = run()
    assert any(hits)  # the comparison below is not of the plain path with itself
    assert res.info.active_lane.any() or not soft
    with monkeypatch.context() as mp:
        mp.setattr(kkt, "_eliminate_bounds", lambda *a: None)
        ref, ref_grad = run()
    torch.testing.assert_close(res.u, ref.u, rtol=0, atol=1e-10)
    torch.testing.assert_close(grad, ref_grad, rtol=0, atol=1e-10)


def test_a_soft_qp_starts_from_its_hard_twin(track):
    """A cold call of a soft problem solves the QP without its slack columns first (the hard
    problem's size): where every soft row holds and its multiplier is at most ``l1`` that is
    the soft answer with every slack at zero, certified by the polish (``"hard_rows_first"``);
    where the lane cannot hold (a start outside it) the solver runs on the soft QP as before.
    Answers and gradients are those of the same layer without the first solve."""
    from lmpcil.mpc import LayerConfig
    from lmpcil.problems.lane_keeping import QPMPC, LaneKeepingConfig

    x0 = torch.zeros(4, 6, dtype=F64)
    x0[:, 2] = torch.tensor([100.0, 300.0, 600.0, 820.0], dtype=F64)
    x0[:, 3] = torch.tensor([0.2, 1.9, 2.6, -0.4], dtype=F64)  # element 2 starts outside
    theta = torch.tensor([[1.0, d, 1.0, 1.0] for d in (0.0, 3.0, 0.0, -3.0)], dtype=F64)

    def run(first: bool):
        cfg = LaneKeepingConfig(soft=True, layer=LayerConfig(warm_active_set=first))
        th = theta.clone().requires_grad_(True)
        res = QPMPC(track, config=cfg)(x0, th)
        (grad,) = torch.autograd.grad(res.u.sum() + res.x[..., 3].sum(), th)
        return res, grad

    import lmpcil.mpc.backends.torch_ipm as ipm

    searches = []
    inner = ipm.ipm_solve

    def counted(*args, **kwargs):
        searches.append(1)
        return inner(*args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ipm, "ipm_solve", counted)
        res, grad = run(True)
    assert searches == []  # the twin's infeasible element is not searched for a certificate
    ref, ref_grad = run(False)
    assert res.info.solved_by == ["hard_rows_first", "hard_rows_first", "solver", "hard_rows_first"]
    mpc = QPMPC(track, config=LaneKeepingConfig(soft=True, layer=LayerConfig(solver="osqp")))
    mpc(x0, theta)
    assert mpc._twin is not None and mpc._twin is not mpc.backend  # its own solver objects
    assert ref.info.solved_by == ["solver"] * 4
    assert res.info.active_lane[[1, 3]].any(dim=-1).all()  # soft rows active, slack at zero
    assert res.info.slack[2].max() > 0.1 and res.info.slack[[0, 1, 3]].abs().max() < 1e-12
    torch.testing.assert_close(res.u, ref.u, rtol=0, atol=1e-10)
    torch.testing.assert_close(grad, ref_grad, rtol=0, atol=1e-10)
