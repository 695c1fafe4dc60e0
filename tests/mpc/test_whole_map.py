"""``LayerConfig(grad="map")``: gradients of the whole map ``(x0, theta) -> answer``.

Checked against central differences of the layer's own output (cold calls, so each call
depends on its arguments only), at points where constraints are active, on a declared pendulum
with a learnable damping (a parameter inside the dynamics); converged SQP against
:class:`~lmpcil.mpc.nlp.NLPMPC`'s exact gradient. The kinematic car and the paper's problem:
``tests/problems/test_whole_map_problems.py``. The default ``grad="qp"`` is shown to differ
from the differences (it is the QP's gradient, by design).
"""

from __future__ import annotations

import warnings

import pytest
import torch
from _gradcheck import fd_gradient, gradient, rel_error
from conftest import F64

from lmpcil.mpc import (
    LSQ,
    Box,
    Dynamics,
    LayerConfig,
    LinearizedMPC,
    MapGradient,
    MPCProblem,
    Parameter,
)
from lmpcil.mpc.errors import InvalidInputError


def pendulum(horizon: int = 20) -> MPCProblem:
    def ode(x, u, p, mx):
        th, om = mx.unstack(x)
        (tau,) = mx.unstack(u)
        return mx.stack([om, -2.0 * mx.sin(th) - p["damping"] * om + tau])

    return MPCProblem(
        dynamics=Dynamics(states=("th", "om"), inputs=("tau",), ode=ode, dt=0.1),
        horizon=horizon,
        cost=(
            LSQ("angle", states=("th", "om"), weight=[1.0, 0.1], stages=slice(1, None)),
            LSQ("torque", inputs=("tau",), weight=0.05),
        ),
        constraints=(Box("limit", inputs=("tau",), lower=-1.5, upper=1.5),),
        parameters=(Parameter("damping", 0.2, kind="learnable"),),
    )


# ---------------------------------------------------------------------------- pendulum
PEND_X0 = torch.tensor([[2.0, 0.0], [0.5, 0.3], [1.2, -0.5]], dtype=F64)
PEND_TH = torch.tensor([[0.2], [0.3], [0.1]], dtype=F64)
PEND_W = torch.randn(3, 20, 1, generator=torch.Generator().manual_seed(0), dtype=F64)


def _pend_loss(res):
    return (res.u * PEND_W).sum(dim=(1, 2)) + res.x[..., 0].pow(2).sum(1)


@pytest.mark.parametrize("sqp", [False, True], ids=["rti", "sqp"])
def test_pendulum_map_gradient_matches_central_differences(sqp):
    cfg = {"sqp_iters": 50, "sqp_tol": 1e-12} if sqp else {}
    mpc = LinearizedMPC(pendulum(), LayerConfig(grad="map", **cfg))
    g, res = gradient(mpc, _pend_loss, PEND_X0, PEND_TH)
    assert res.info.status == ["solved"] * 3
    active = res.info.active["limit"].flatten(1).sum(1)
    assert int(active.sum()) > 0 and int(active.min()) < 20  # some rows active, not all
    if sqp:
        assert res.info.sqp_status == ["converged"] * 3
    fd = fd_gradient(mpc, _pend_loss, PEND_X0, PEND_TH)
    assert rel_error(g, fd) < 1e-6
    # the default gradient is the QP's at a constant linearization point: not the map's
    qp = LinearizedMPC(pendulum(), LayerConfig(**cfg))
    g_qp, res_qp = gradient(qp, _pend_loss, PEND_X0, PEND_TH)
    # the same answer (to round-off: the Jacobians may come from CasADi or torch.func), only
    # the derivative differs
    assert float((res_qp.u - res.u).detach().abs().max()) < 1e-12
    assert rel_error(g_qp, fd) > 1e-3


def test_map_warm_started_rti_includes_x0_in_the_linearization():
    """With a warm start the first linearization state is ``x0`` itself: its effect counts."""
    mpc = LinearizedMPC(pendulum(), LayerConfig(grad="map"))
    with torch.no_grad():
        warm = mpc(PEND_X0, PEND_TH).warm
    x1 = PEND_X0 + torch.tensor([0.02, -0.01], dtype=F64)

    class Warm(torch.nn.Module):
        def forward(self, x, t, runtime=None):
            return mpc(x, t, warm=warm)

    call = Warm()
    g, _ = gradient(call, _pend_loss, x1, PEND_TH)
    assert rel_error(g, fd_gradient(call, _pend_loss, x1, PEND_TH)) < 1e-6


def test_map_sqp_equals_nlp_gradient_on_pendulum():
    pytest.importorskip("casadi")
    from lmpcil.mpc.nlp import NLPMPC

    sqp = LinearizedMPC(pendulum(), LayerConfig(grad="map", sqp_iters=50, sqp_tol=1e-12))
    g, res = gradient(sqp, _pend_loss, PEND_X0, PEND_TH)
    gn, nres = gradient(NLPMPC(pendulum()), _pend_loss, PEND_X0, PEND_TH)
    assert (res.u - nres.u).abs().max() < 1e-8
    assert rel_error(g, gn) < 1e-6


def test_map_refuses_other_backward_methods_and_bad_settings():
    with pytest.raises(InvalidInputError, match="diff='kkt'"):
        LayerConfig(grad="map", diff="cvxpylayers")
    with pytest.raises(InvalidInputError, match="diff='kkt'"):
        LayerConfig(grad=MapGradient(tol=1e-10), diff="osqp", solver="osqp")
    # the adjoint's settings belong to MapGradient: checked there, and nowhere else
    with pytest.raises(InvalidInputError, match="MapGradient iters must be an integer >= 1"):
        MapGradient(iters=0)
    with pytest.raises(InvalidInputError, match="MapGradient tol must be > 0"):
        MapGradient(tol=0.0)
    with pytest.raises(TypeError, match="map_iters"):
        LayerConfig(grad="map", map_iters=0)
    with pytest.raises(Exception, match="gradient mode"):
        LayerConfig(grad="whole")


def test_map_warns_when_sqp_has_not_converged():
    mpc = LinearizedMPC(pendulum(), LayerConfig(grad="map", sqp_iters=2, sqp_tol=1e-14))
    with pytest.warns(RuntimeWarning, match="did not converge"):
        g, res = gradient(mpc, _pend_loss, PEND_X0, PEND_TH)
    assert torch.isfinite(g).all() and "not_converged" in res.info.sqp_status


def test_map_direct_solve_equals_the_iteration():
    """``MapGradient(iters=1)`` forces the direct solve of the adjoint system: the same
    gradient."""
    cfg = {"sqp_iters": 50, "sqp_tol": 1e-12}
    it = LinearizedMPC(pendulum(), LayerConfig(grad="map", **cfg))
    g_it, _ = gradient(it, _pend_loss, PEND_X0, PEND_TH)
    direct = LinearizedMPC(pendulum(), LayerConfig(grad=MapGradient(iters=1), **cfg))
    g_dir, _ = gradient(direct, _pend_loss, PEND_X0, PEND_TH)
    assert rel_error(g_dir, g_it) < 1e-9


def test_map_without_gradients_is_the_plain_call():
    a = LinearizedMPC(pendulum(), LayerConfig(grad="map", sqp_iters=20, sqp_tol=1e-12))
    b = LinearizedMPC(pendulum(), LayerConfig(sqp_iters=20, sqp_tol=1e-12))
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("error")
        assert float((a(PEND_X0, PEND_TH).u - b(PEND_X0, PEND_TH).u).abs().max()) < 1e-12
