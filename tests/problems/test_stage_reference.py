"""One offset reference per stage of the horizon (``LaneKeepingConfig(stage_reference=True)``).

The paper's problem tracks one scalar ``dbar`` at every stage ``k = 1..N-1``; with
``stage_reference`` the same declaration carries ``dbar`` of shape ``(N-1, 1)``. Checked here:
a constant per-stage reference is the scalar problem; the gradient in every stage's reference
matches central differences of the layer at plans that ride the lane edge, on the QP layer's
own backward, and at a constant reference the stages' gradients sum to the paper's scalar
one; cvxpylayers and the NLP layer take the same declaration (the NLP finds the converged
SQP's optimum); bad input is refused. The policy that reads the road ahead of each stage, and
the study's rebuilt MPCs: ``tests/studies/test_stage_reference_policies.py``.
"""

from __future__ import annotations

import pytest
import torch
from _gradcheck import central_difference
from _stage_reference import LANE, X0, K, N
from conftest import F64

from lmpcil.errors import InvalidInputError
from lmpcil.learning import ContextHead
from lmpcil.mpc import LayerConfig
from lmpcil.paper import D
from lmpcil.problems.lane_keeping import (
    QPMPC,
    LaneKeepingConfig,
    LaneKeepingNLP,
    lane_keeping_problem,
)
from lmpcil.problems.lane_keeping import LaneKeepingParametrization as Parametrization

COST = ("W_d", "dbar", "W_th", "W_dd", "W_N", "dbar_N", "lane_margin")
PARAMS = Parametrization(learnable=COST)
# X0: two plans pushed past the lane edges by their references (the lane rows active at some
# stages and not at others) and one inside.
_k = torch.linspace(0.0, 1.0, K, dtype=F64)
DBAR = torch.stack((1.0 + 2.0 * _k, -2.6 + 1.5 * _k**2, 0.4 * torch.sin(6.0 * _k))).unsqueeze(-1)
# (W_d, W_th, W_dd, W_N, dbar_N, lane_margin) per element
OTHERS = torch.tensor(
    [
        [5.0, 1.0, 1.0, 2.0, 2.0, 0.1],
        [3.0, 1.0, 0.5, 1.0, -1.0, 0.0],
        [1.0, 2.0, 0.5, 1.0, 0.3, 0.2],
    ],
    dtype=F64,
)


def _theta(dbar: torch.Tensor, others: torch.Tensor = OTHERS) -> torch.Tensor:
    """``(B, 6 + K)`` in the order of ``COST``: ``W_d``, the K references, then the rest."""
    return torch.cat((others[:, :1], dbar.reshape(dbar.shape[0], -1), others[:, 1:]), dim=1)


def _mpc(track, stage: bool = True, **layer) -> QPMPC:
    cfg = LaneKeepingConfig(lane_width=LANE, stage_reference=stage, layer=LayerConfig(**layer))
    return QPMPC(track, config=cfg, parametrization=PARAMS)


def _outputs(res) -> torch.Tensor:
    """``u0`` and a fixed projection of the planned offsets, ``(B, 2)``."""
    w = torch.linspace(-1.0, 1.0, N + 1, dtype=F64)
    return torch.stack((res.u0[:, 0], (res.x[..., D] * w).sum(-1)), dim=-1)


def test_the_problem_declares_one_reference_per_stage(track):
    one = lane_keeping_problem(track, lane_width=LANE)
    per = lane_keeping_problem(track, lane_width=LANE, horizon=12, stage_reference=True)
    shapes = {p.name: p.dims for p in per.parameters}
    assert shapes["dbar"] == (11, 1)
    assert {p.name: p.dims for p in one.parameters}["dbar"] == ()
    assert all(shapes[n] == () for n in shapes if n != "dbar")


def test_a_constant_stage_reference_is_the_scalar_problem(track):
    scalar = QPMPC(track, config=LaneKeepingConfig(lane_width=LANE), parametrization=PARAMS)
    value = torch.tensor([2.6, -2.4, 0.3], dtype=F64)
    ref = scalar(X0, torch.cat((OTHERS[:, :1], value[:, None], OTHERS[:, 1:]), dim=1))
    res = _mpc(track)(X0, _theta(value.view(-1, 1, 1).expand(-1, K, 1)))
    assert ref.info.active_lane[:2].any(dim=-1).all()
    torch.testing.assert_close(res.u, ref.u, rtol=0, atol=1e-12)
    torch.testing.assert_close(res.x, ref.x, rtol=0, atol=1e-12)


def _jacobian(mpc, theta):
    """Autograd ``(B, 2, P)`` of :func:`_outputs` in ``theta`` after a cold start."""
    tr = theta.clone().requires_grad_(True)
    mpc.reset()
    res = mpc(X0, tr)
    out = _outputs(res)
    rows = [torch.autograd.grad(out[:, i].sum(), tr, retain_graph=True)[0] for i in (0, 1)]
    return torch.stack(rows, 1), res


def test_stage_reference_gradients_match_central_differences(track):
    mpc = _mpc(track)
    theta = _theta(DBAR)
    an, res = _jacobian(mpc, theta)
    active = res.info.active_lane
    assert active[:2].any(dim=-1).all() and not active[:2].all(dim=-1).any()

    def fn(t):
        mpc.reset()  # cost and lane parameters do not move the cold start: FD of the layer
        return _outputs(mpc(X0, t.contiguous()))

    fd = central_difference(fn, theta, 1e-4, batched=True, stencil=4)
    refs = slice(1, 1 + K)  # the per-stage references
    assert fd[..., refs].abs().amax() > 1e-3  # the stages' references matter
    scale = fd.abs().amax(dim=(0, 1)).clamp(min=1e-3 * fd.abs().max().item())
    err = (an - fd).abs().amax(dim=(0, 1)) / scale
    assert err.max() < 1e-6, err.tolist()


def test_the_scalar_gradient_is_the_sum_over_the_stages(track):
    """At a constant per-stage reference, d/d(dbar) of the paper's problem is the sum of the
    per-stage problem's d/d(dbar_k) (the chain rule), with active lane rows."""
    value = torch.tensor([2.6, -2.4, 0.3], dtype=F64)
    scalar = QPMPC(track, config=LaneKeepingConfig(lane_width=LANE), parametrization=PARAMS)
    one, res = _jacobian(scalar, torch.cat((OTHERS[:, :1], value[:, None], OTHERS[:, 1:]), 1))
    assert res.info.active_lane[:2].any(dim=-1).all()
    per, _ = _jacobian(_mpc(track), _theta(value.view(-1, 1, 1).expand(-1, K, 1)))
    torch.testing.assert_close(per[..., 1 : 1 + K].sum(-1), one[..., 1], rtol=0, atol=1e-10)
    torch.testing.assert_close(per[..., 1 + K :], one[..., 2:], rtol=0, atol=1e-10)
    torch.testing.assert_close(per[..., 0], one[..., 0], rtol=0, atol=1e-10)


def test_the_nlp_layer_takes_the_same_declaration(track):
    pytest.importorskip("casadi")
    cfg = LaneKeepingConfig(lane_width=LANE, stage_reference=True)
    nlp = LaneKeepingNLP(track, config=cfg, parametrization=PARAMS)
    theta = _theta(DBAR)
    res = nlp(X0, theta)
    sqp = _mpc(track, sqp_iters=50, sqp_tol=1e-10)(X0, theta)
    assert res.info.status == ["solved"] * 3
    assert (res.u - sqp.u).abs().max() < 1e-6
    assert torch.equal(res.info.active_lane, sqp.info.active_lane)


def test_cvxpylayers_takes_the_same_declaration(track):
    theta = _theta(DBAR).requires_grad_(True)  # cvxpylayers' no-grad path is broken upstream
    ref = _mpc(track)(X0, theta)
    res = _mpc(track, diff="cvxpylayers")(X0, theta)
    torch.testing.assert_close(res.u, ref.u, rtol=0, atol=1e-4)  # its solution's accuracy
    grad = torch.autograd.grad(res.u0.sum(), theta)[0]
    assert torch.isfinite(grad).all() and grad[:, 1 : 1 + K].abs().amax() > 0


def test_bad_stage_reference_input_is_refused(track):
    with pytest.raises(InvalidInputError, match="stage_reference must be True or False"):
        LaneKeepingConfig(stage_reference=1)
    with pytest.raises(InvalidInputError, match=r"context must be \(B, 7\)"):
        ContextHead(LANE)(torch.zeros(3, 5, dtype=F64))
    # a scalar reference given to a per-stage MPC names the shape it needs
    mpc = _mpc(track)
    bad = torch.cat((OTHERS[:, :1], torch.zeros(3, 1, dtype=F64), OTHERS[:, 1:]), dim=1)
    with pytest.raises(InvalidInputError, match=r"shape \(batch=3, 25\)"):
        mpc(X0, bad)
