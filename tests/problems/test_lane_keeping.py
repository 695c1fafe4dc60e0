"""Tests of lmpcil.mpc: the differentiable linearized QP-MPC layer.

What is exact and what is tested against what
---------------------------------------------
The layer treats its linearization point ``(xbar, ubar)`` as a constant. On a cold start
(``mpc.reset()``) that point is the zero-input rollout from ``x0`` with the given
``stiffness_scale``, so it does *not* depend on ``W_d, dbar, W_th, W_dd, W_N, dbar_N,
lane_margin``: for those, finite differences through the layer itself (with a reset before
every evaluation) are exact. It *does* depend on ``x0`` and ``stiffness_scale``; the gradient
the layer returns for those is the derivative with the point held fixed. The exact reference
is therefore the "fixed-point map" :func:`fixed_point_map` (``condense`` at a given
``(xbar, ubar)`` + ``kkt_solve``), which we finite-difference for all 8 parameters and x0.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import scipy.optimize
import torch
from _gradcheck import central_difference
from conftest import F64

from lmpcil.errors import InfeasibleError, InvalidInputError, UnknownOptionError
from lmpcil.mpc import LayerConfig, MPCResult
from lmpcil.mpc.backends import make_backend
from lmpcil.mpc.qp import kkt_solve
from lmpcil.paper import DELTA, TH, D
from lmpcil.problems.lane_keeping import (
    PARAM_NAMES,
    QPMPC,
    LaneKeepingConfig,
    condense,
)
from lmpcil.problems.lane_keeping import LaneKeepingParametrization as Parametrization
from lmpcil.road import paper_track
from lmpcil.vehicle import VehicleParams

N = 20
ALL = Parametrization(learnable=PARAM_NAMES)
BASIC = {"W_d": 1.0, "dbar": 0.0, "W_th": 1.0, "W_dd": 1.0}


def _batch(rows):
    """``(x0, theta)`` from rows ``(s, d, th, W_d, dbar, W_th, W_dd, W_N, dbar_N, margin, c)``."""
    t = torch.tensor(rows, dtype=F64)
    x0 = torch.zeros(len(rows), 6, dtype=F64)
    x0[:, 2], x0[:, D], x0[:, TH] = t[:, 0], t[:, 1], t[:, 2]
    return x0, t[:, 3:].clone()


# Plans that ride the lane boundary for some k and not for others (asserted below), plus an
# interior one. Row: s, d, th | W_d, dbar, W_th, W_dd, W_N, dbar_N, lane_margin, stiffness.
EDGE = [
    (300.0, 1.5, 0.03, 5.0, 2.6, 1.0, 1.0, 2.0, 2.0, 0.1, 1.1),
    (300.0, 1.9, 0.0, 10.0, 3.0, 1.0, 1.0, 1.0, 2.4, 0.1, 1.0),
    (600.0, 0.0, 0.0, 1.0, 0.5, 2.0, 0.5, 1.0, 0.3, 0.2, 0.9),
    (820.0, -1.8, -0.02, 3.0, -2.4, 1.0, 2.0, 3.0, -1.0, 0.05, 1.0),
]
# Lane-active points at which the reference backends (OSQP adjoint, cvxpylayers) are accurate.
BENIGN = [
    (300.0, 1.0, 0.0, 2.0, 2.4, 1.0, 1.0, 1.0, 1.92, 0.1, 1.0),
    (600.0, 1.5, 0.03, 2.0, 2.4, 1.0, 1.0, 1.0, 1.92, 0.1, 1.0),
    (600.0, 0.0, 0.0, 1.0, 0.5, 2.0, 0.5, 1.0, 0.3, 0.2, 0.9),
]
W_D = torch.linspace(-1.0, 1.0, N + 1, dtype=F64)  # fixed weights projecting the d trajectory


def cold_point(mpc: QPMPC, x0, theta):
    """The cold-start linearization point of ``mpc`` (zero input rolled out from x0)."""
    ubar = torch.zeros(x0.shape[0], mpc.config.horizon, 1, dtype=F64)
    with torch.no_grad():
        xbar = mpc.model.rollout(x0, ubar[:, :-1], theta[:, PARAM_NAMES.index("stiffness_scale")])
    return xbar, ubar


def fixed_point_map(mpc: QPMPC, x0, theta, xbar, ubar, backend=None):
    """``(u0, d, y, info)`` of the condensed QP at the FIXED point (xbar, ubar), exact (kkt)."""
    p = ALL.resolve(theta, x0.shape[0])
    qp = condense(mpc.model, x0, xbar, ubar, p, mpc.config, mpc.vehicle)
    v, y, info = kkt_solve(backend or make_backend("osqp"), qp.H, qp.g, qp.C, qp.lower, qp.upper)
    u = v[:, : mpc.config.horizon]
    x = qp.z + (qp.G @ u.unsqueeze(1).unsqueeze(-1)).squeeze(-1)
    return u[:, 0], x[..., D], y, info, qp, v


def _outputs(u0, d):
    """The two scalar outputs per element that we differentiate: u0 and a projection of d."""
    return torch.stack((u0, (d * W_D).sum(-1)), dim=-1)


def fd_jacobian(fun, x0, theta, h_theta=1e-5, h_x=1e-5):
    """Central differences ``(B, 2, 14)`` of ``fun(x0, theta) -> (B, 2)`` (theta cols, then x0).

    Step 1e-5: truncation ~h^2 ~1e-10 relative; with 1e-6 round-off (~eps * cond / h) gives up
    to 7e-7 relative on the W_th column, with 1e-5 the kkt gradients agree to 9e-8.
    """
    p = theta.shape[1]
    return central_difference(
        lambda z: fun(z[:, p:].contiguous(), z[:, :p].contiguous()),
        torch.cat((theta, x0), dim=1),
        [h_theta] * p + [h_x] * 6,
        batched=True,
    )


def layer_jacobian(mpc: QPMPC, x0, theta):
    """Autograd ``(B, 2, 14)`` of the layer's ``(u0, d-projection)`` after a cold start."""
    x0r, thr = x0.clone().requires_grad_(True), theta.clone().requires_grad_(True)
    mpc.reset()
    res = mpc(x0r, thr)
    out = _outputs(res.u0[:, 0], res.x[..., D])
    rows = []
    for i in range(2):
        gt, gx = torch.autograd.grad(out[:, i].sum(), (thr, x0r), retain_graph=True)
        rows.append(torch.cat((gt, gx), dim=-1))
    return torch.stack(rows, dim=1), res


def rel_err_per_kind(an, fd):
    """Max relative error per column (parameter kind / x0 entry), floor 1e-3 * global max."""
    scale = fd.abs().amax(dim=(0, 1)).clamp(min=1e-3 * fd.abs().max().item())
    return (an - fd).abs().amax(dim=(0, 1)) / scale


_LAYER_KEYS = {f.name for f in dataclasses.fields(LayerConfig)}


def config(**cfg) -> LaneKeepingConfig:
    """The problem's options and the layer's, by name."""
    layer = LayerConfig(**{k: v for k, v in cfg.items() if k in _LAYER_KEYS})
    return LaneKeepingConfig(**{k: v for k, v in cfg.items() if k not in _LAYER_KEYS}, layer=layer)


def make_mpc(track, **cfg):
    return QPMPC(track, config=config(**cfg), parametrization=ALL)


def test_mpcconfig_is_removed_and_its_failure_names_the_replacement():
    import lmpcil
    import lmpcil.problems.lane_keeping as lane_keeping

    with pytest.raises(AttributeError, match=r"MPCConfig was removed.*LaneKeepingConfig\("):
        lmpcil.MPCConfig  # noqa: B018 - the attribute access is what is tested
    assert not hasattr(lmpcil, "MPCConfig") and "MPCConfig" not in lmpcil.__all__
    assert "MPCConfig" not in dir(lmpcil)
    with pytest.raises(ImportError, match=r"MPCConfig was removed.*LaneKeepingConfig\("):
        from lmpcil.problems.lane_keeping import MPCConfig  # noqa: F401
    assert "MPCConfig" not in lane_keeping.__all__
    with pytest.raises(AttributeError, match="has no attribute 'MPCConfg'"):
        lane_keeping.MPCConfg  # noqa: B018 - any other missing name: the usual error
    # what replaces it: the problem's options and the layer's apart
    new = LaneKeepingConfig(lane_width=3.5, soft=True, layer=LayerConfig(solver="osqp"))
    assert new.layer.solver == "osqp" and new.soft
    # the layer's configuration names are public from lmpcil too
    for name in ("LayerConfig", "QPGradient", "MapGradient", "NLPConfig"):
        assert getattr(lmpcil, name) is getattr(lmpcil.mpc, name) and name in lmpcil.__all__


def test_config_checks_live_where_they_belong(track):
    with pytest.raises(InvalidInputError, match="LayerConfig"):
        LaneKeepingConfig(layer="daqp")
    with pytest.raises(InvalidInputError, match="LaneKeepingConfig"):
        QPMPC(track, config=LayerConfig())
    # the cvxpylayers-with-soft-rows refusal is the generic layer's (it names the group)
    with pytest.raises(InvalidInputError, match="'lane' are soft"):
        QPMPC(track, config=config(diff="cvxpylayers", soft=True))


# ------------------------------------------------------------------------------ set-up checks
def test_edge_batch_rides_lane_boundary_with_strict_complementarity(track):
    mpc = make_mpc(track)
    x0, theta = _batch(EDGE)
    res = mpc(x0, theta)
    lane = res.info.active_lane
    for b in (0, 1, 3):  # lane active for some k, inactive for others
        assert lane[b].any() and not lane[b].all(), lane[b]
    assert not lane[2].any()
    # Strict complementarity / strict inactivity, so that +-1e-6 perturbations keep the set.
    xbar, ubar = cold_point(mpc, x0, theta)
    _, _, y, info, qp, v = fixed_point_map(mpc, x0, theta, xbar, ubar)
    act = info.at_lower | info.at_upper
    cv = (qp.C @ v.unsqueeze(-1)).squeeze(-1)
    slack = torch.minimum(qp.upper - cv, cv - qp.lower)
    assert y[act].abs().min() > 1e-2
    assert slack[~act].min() > 1e-5
    assert (act[:, :N] == lane).all()


def test_layer_equals_fixed_point_map_at_cold_start(track):
    mpc = make_mpc(track)
    x0, theta = _batch(EDGE)
    res = mpc(x0, theta)
    xbar, ubar = cold_point(mpc, x0, theta)
    u0, d, *_ = fixed_point_map(mpc, x0, theta, xbar, ubar)
    torch.testing.assert_close(res.u0[:, 0], u0, rtol=0, atol=1e-13)
    torch.testing.assert_close(res.x[..., D], d, rtol=0, atol=1e-13)
    assert res.info.status == ["solved"] * len(EDGE)
    assert (res.info.kkt_error < 1e-10).all()


# ------------------------------------------------------------------------------ gradients vs FD
@pytest.fixture(scope="module")
def edge_fd(track):
    """FD Jacobian of the exact fixed-point map at the EDGE batch (all 8 parameters + x0)."""
    mpc = make_mpc(track)
    x0, theta = _batch(EDGE)
    xbar, ubar = cold_point(mpc, x0, theta)

    def fun(x, t):
        u0, d, *_ = fixed_point_map(mpc, x, t, xbar, ubar)
        return _outputs(u0, d)

    return fd_jacobian(fun, x0, theta)


@pytest.mark.parametrize("solver", ["osqp", "daqp", "clarabel"])
def test_kkt_gradients_match_fd_all_parameters_and_x0(track, edge_fd, solver):
    mpc = make_mpc(track, solver=solver)
    x0, theta = _batch(EDGE)
    an, res = layer_jacobian(mpc, x0, theta)
    assert res.info.active_lane.any()
    err = rel_err_per_kind(an, edge_fd)
    assert err.max() < 1e-6, dict(
        zip((*PARAM_NAMES, "vy", "r", "s", "d", "th", "delta"), err.tolist(), strict=True)
    )


def test_fd_through_the_layer_with_reset_is_exact_for_cost_and_lane_parameters(track, edge_fd):
    """Parameters that do not move the cold-start point: FD of the layer itself."""
    mpc = make_mpc(track)
    x0, theta = _batch(EDGE)

    def fun(x, t):
        mpc.reset()
        res = mpc(x, t)
        return _outputs(res.u0[:, 0], res.x[..., D])

    # Fourth-order central stencil, h = 1e-4: its truncation error is ~1e-10 here, while a
    # two-point difference at h = 1e-6 carries ~1e-6 of round-off from the solves (measured:
    # the two-point error moved between 5e-7 and 1.4e-6 with the forward's round-off alone).
    an, _ = layer_jacobian(mpc, x0, theta)
    # all but stiffness_scale
    fd = central_difference(
        lambda t: fun(x0, t), theta, 1e-4, batched=True, indices=range(7), stencil=4
    )
    assert rel_err_per_kind(an[..., :7], fd).max() < 1e-6
    torch.testing.assert_close(fd, edge_fd[..., :7], rtol=0, atol=1e-7)


@pytest.fixture(scope="module")
def benign_fd(track):
    mpc = make_mpc(track)
    x0, theta = _batch(BENIGN)
    xbar, ubar = cold_point(mpc, x0, theta)

    def fun(x, t):
        u0, d, *_ = fixed_point_map(mpc, x, t, xbar, ubar)
        return _outputs(u0, d)

    return fd_jacobian(fun, x0, theta)


# Measured max relative errors (per parameter kind) at BENIGN: kkt 3e-8, osqp adjoint 2.3e-7,
# cvxpylayers (diffcp dense + Clarabel) 1.1e-2 -- its forward solution is only ~1e-5 accurate
# (SOC reformulation of the quadratic cost; tightening Clarabel's tol_* to 1e-9 gives ~1e-5,
# below ~1e-11 Clarabel stalls at AlmostSolved), and its derivative is worse, even for the
# lane-inactive element. The cvxpylayers bound below is what it honestly achieves.
@pytest.mark.parametrize(("diff", "tol"), [("kkt", 1e-6), ("osqp", 1e-6), ("cvxpylayers", 3e-2)])
def test_reference_backends_match_fd_at_lane_active_point(track, benign_fd, diff, tol):
    mpc = make_mpc(track, diff=diff)
    x0, theta = _batch(BENIGN)
    an, res = layer_jacobian(mpc, x0, theta)
    assert res.info.active_lane[:2].any(dim=-1).all()
    assert rel_err_per_kind(an, benign_fd).max() < tol


def test_backend_forward_solutions_agree(track):
    x0, theta = _batch(BENIGN)
    theta.requires_grad_(True)  # cvxpylayers' no-grad path is broken (see the xfail below)
    ref = make_mpc(track)(x0, theta)
    for diff, atol in (("osqp", 1e-8), ("cvxpylayers", 1e-4)):  # measured 2e-10, 4.6e-5
        res = make_mpc(track, diff=diff)(x0, theta)
        torch.testing.assert_close(res.u, ref.u, rtol=0, atol=atol)
        torch.testing.assert_close(res.x, ref.x, rtol=0, atol=atol)
    for solver in ("daqp", "clarabel"):
        res = make_mpc(track, solver=solver)(x0, theta)
        torch.testing.assert_close(res.u, ref.u, rtol=0, atol=1e-12)


@pytest.mark.xfail(
    strict=True,
    reason=(
        "upstream accuracy: OSQP's adjoint (1e-6-regularized KKT + 200 refinement steps) and "
        "cvxpylayers (Clarabel stalls at AlmostSolved; interior-point smoothing of near-active "
        "rows) are off by 1e-4..1 relative where the plan rides the lane boundary for many k"
    ),
)
@pytest.mark.parametrize("diff", ["osqp", "cvxpylayers"])
def test_reference_backends_at_lane_riding_point(track, edge_fd, diff):
    mpc = make_mpc(track, diff=diff, solver_options={"max_iter": 400000} if diff == "osqp" else {})
    x0, theta = _batch(EDGE)
    an, _ = layer_jacobian(mpc, x0, theta)
    assert rel_err_per_kind(an, edge_fd).max() < 1e-6


# ------------------------------------------------------------------------------ gradcheck
def test_gradcheck_layer_theta(track):
    """Layer w.r.t. the 7 parameters that do not move the cold-start point (reset per call)."""
    par = Parametrization(learnable=PARAM_NAMES[:7], fixed={"stiffness_scale": 1.0})
    mpc = QPMPC(track, config=LaneKeepingConfig(horizon=5), parametrization=par)
    x0, theta = _batch([EDGE[0], EDGE[3]])
    x0[:, D] = torch.tensor([2.0, -2.0], dtype=F64)  # lane active within 5 steps
    theta = theta[:, :7].clone().requires_grad_(True)

    def fun(t):
        mpc.reset()
        res = mpc(x0, t)
        return res.u0, res.x[..., D]

    mpc.reset()
    assert mpc(x0, theta).info.active_lane.any()
    assert torch.autograd.gradcheck(fun, (theta,), eps=1e-6, atol=1e-7, rtol=1e-5)


def test_gradcheck_fixed_point_map_x0_and_stiffness(track):
    """x0 and stiffness_scale move the cold-start point, so gradcheck the map at a fixed one."""
    mpc = QPMPC(track, config=LaneKeepingConfig(horizon=5), parametrization=ALL)
    x0, theta = _batch([EDGE[0], EDGE[3]])
    x0[:, D] = torch.tensor([2.0, -2.0], dtype=F64)
    xbar, ubar = cold_point(mpc, x0, theta)
    stiff = theta[:, 7:].clone().requires_grad_(True)
    x0r = x0.clone().requires_grad_(True)

    def fun(x, c):
        u0, d, _, info, _, _ = fixed_point_map(mpc, x, torch.cat((theta[:, :7], c), -1), xbar, ubar)
        return u0, d

    assert fixed_point_map(mpc, x0, theta, xbar, ubar)[3].at_upper[:, :5].any()
    assert torch.autograd.gradcheck(fun, (x0r, stiff), eps=1e-6, atol=1e-7, rtol=1e-5)


# ------------------------------------------------------------------------------ SQP vs NLP
def _trajectory_and_jacobian(model, x0, u, c):
    """Nonlinear rollout ``x`` (N+1, 6) and ``dx/du`` (N+1, 6, N) of inputs ``u`` (N,)."""
    n = u.shape[0]
    xs, js = [x0], [torch.zeros(6, n, dtype=F64)]
    for k in range(n):
        x_next, a, b = model.step_jacobians(xs[-1], u[k : k + 1], c)
        j = a @ js[-1]
        j[:, k] += b[:, 0]
        xs.append(x_next)
        js.append(j)
    return torch.stack(xs), torch.stack(js)


def _nlp_reference(mpc: QPMPC, x0, p: dict, u_init):
    """Single-shooting NLP over the N inputs (nonlinear RK4 rollout), solved by SLSQP.

    Derivatives by the chain rule through ``FrenetBicycle.step_jacobians``, which the caller
    checks against autograd (so SLSQP does not share an unchecked derivative with the SQP).
    """
    n, veh = mpc.config.horizon, mpc.vehicle
    half = mpc.config.lane_width / 2 - p["lane_margin"]
    c = torch.tensor(p["stiffness_scale"], dtype=F64)
    wd = torch.full((n,), p["W_d"], dtype=F64)
    wd[-1] = p["W_N"]
    ref = torch.full((n,), p["dbar"], dtype=F64)
    ref[-1] = p["dbar_N"]
    wth = torch.full((n,), p["W_th"], dtype=F64)
    wth[-1] = 0.0  # no heading term at k = N
    cache: dict = {}

    def ev(u):
        key = u.tobytes()
        if key not in cache:
            ut = torch.tensor(u, dtype=F64)
            cache.clear()
            cache[key] = (ut, *_trajectory_and_jacobian(mpc.model, x0, ut, c))
        return cache[key]

    def cost(u):
        ut, x, j = ev(u)
        rd, rth = x[1:, D] - ref, x[1:, TH]
        f = (wd * rd**2).sum() + (wth * rth**2).sum() + p["W_dd"] * (ut**2).sum()
        g = 2 * (j[1:, D].T @ (wd * rd) + j[1:, TH].T @ (wth * rth)) + 2 * p["W_dd"] * ut
        return f.item(), g.numpy()

    def cons(u):
        _, x, _ = ev(u)
        d, de = x[1:, D], x[1:, DELTA]
        return torch.cat((half - d, half + d, veh.delta_max - de, veh.delta_max + de)).numpy()

    def cons_jac(u):
        _, _, j = ev(u)
        jd, jde = j[1:, D], j[1:, DELTA]
        return torch.cat((-jd, jd, -jde, jde)).numpy()

    return scipy.optimize.minimize(
        cost,
        u_init,
        jac=True,
        method="SLSQP",
        bounds=[(-veh.delta_rate_max, veh.delta_rate_max)] * n,
        constraints=[{"type": "ineq", "fun": cons, "jac": cons_jac}],
        options={"ftol": 1e-15, "maxiter": 500},
    )


# SLSQP from zero input: measured |u - u_sqp| 2e-9 (lane inactive) and 1.2e-6 (lane active,
# where SLSQP stops at its line-search precision limit, status 8, after 18 iterations);
# restarted at the SQP solution it stays there (1e-13), i.e. SLSQP finds no descent direction.
@pytest.mark.parametrize(
    ("row", "lane_active", "tol"),
    [
        ((300.0, 0.8, 0.02, 1.0, 0.5, 1.0, 1.0, 1.0, 0.4, 0.0, 1.0), False, 1e-6),
        ((600.0, 1.5, 0.03, 2.0, 2.4, 1.0, 1.0, 1.0, 1.92, 0.1, 1.0), True, 5e-6),
    ],
)
def test_converged_sqp_equals_nlp_solution(track, row, lane_active, tol):
    mpc = make_mpc(track, sqp_iters=50, sqp_tol=1e-10)
    x0, theta = _batch([row])
    res = mpc(x0, theta)
    assert res.info.sqp_step.max() < 1e-10 and res.info.sqp_iterations < 50
    assert bool(res.info.active_lane.any()) == lane_active
    p = {k: float(v) for k, v in zip(PARAM_NAMES, theta[0].tolist(), strict=True)}
    c = torch.tensor(p["stiffness_scale"], dtype=F64)
    u_sqp = res.u[0].detach()
    # The reference's derivatives are independent of the SQP's: check them against autograd.
    x_nl, jac = _trajectory_and_jacobian(mpc.model, x0[0], u_sqp[:, 0], c)
    jac_ad = torch.autograd.functional.jacobian(
        lambda u: mpc.model.rollout(x0[0], u, c), u_sqp, vectorize=True
    )[..., 0]
    torch.testing.assert_close(jac, jac_ad, rtol=1e-10, atol=1e-12)
    # At the SQP fixed point the linear prediction is the nonlinear rollout.
    torch.testing.assert_close(res.x[0].detach(), x_nl, rtol=0, atol=1e-9)

    ref = _nlp_reference(mpc, x0[0], p, np.zeros(N))
    assert ref.success or ref.status == 8, ref.message  # 8: at SLSQP's precision limit
    u_ref = torch.tensor(ref.x, dtype=F64)
    x_ref = mpc.model.rollout(x0[0], u_ref.reshape(N, 1), c)
    err_u = (u_sqp[:, 0] - u_ref).abs().max().item()
    err_d = (res.x[0, :, D].detach() - x_ref[:, D]).abs().max().item()
    assert err_u < tol and err_d < tol, (err_u, err_d)
    again = _nlp_reference(mpc, x0[0], p, u_sqp[:, 0].numpy())
    assert np.abs(again.x - u_sqp[:, 0].numpy()).max() < 1e-9


# ------------------------------------------------------------------------------ API behaviour
def test_no_grad_works_and_matches(track):
    mpc = QPMPC(track)
    x0 = torch.zeros(2, 6, dtype=F64)
    x0[:, D] = torch.tensor([0.5, -1.0], dtype=F64)
    with_grad = mpc(x0, BASIC).u0
    mpc.reset()
    with torch.no_grad():
        res = mpc(x0, BASIC)
    assert not res.u0.requires_grad
    torch.testing.assert_close(res.u0, with_grad.detach(), rtol=0, atol=1e-14)


def test_no_grad_with_cvxpylayers(track):
    """Without gradients cvxpylayers takes diffcp's solve-only path (no 'mode' option). At the
    lane-active BENIGN batch that path's plan is the kkt layer's (to its forward accuracy,
    measured 1.5e-5), and central differences of it match the kkt gradient: h = 3e-3, above
    the forward's round-off and below the active-set changes, measured 2.1e-2 (the bound its
    own backward meets is 3e-2, test_reference_backends_match_fd_at_lane_active_point)."""
    mpc = QPMPC(track, config=LaneKeepingConfig(layer=LayerConfig(diff="cvxpylayers")))
    with torch.no_grad():
        res = mpc(torch.zeros(1, 6, dtype=F64), BASIC)
    assert torch.isfinite(res.u0).all()
    solve_only = make_mpc(track, diff="cvxpylayers")
    x0, theta = _batch(BENIGN)
    with torch.no_grad():
        res = solve_only(x0, theta)
    an, ref = layer_jacobian(make_mpc(track), x0, theta)
    assert ref.info.active_lane[:2].any(dim=-1).all()
    torch.testing.assert_close(res.u, ref.u, rtol=0, atol=1e-4)
    torch.testing.assert_close(res.x, ref.x, rtol=0, atol=1e-4)

    def fun(t):
        solve_only.reset()
        r = solve_only(x0, t)
        return _outputs(r.u0[:, 0], r.x[..., D])

    # all but stiffness_scale, which moves the cold-start point (the module docstring)
    fd = central_difference(fun, theta, 3e-3, batched=True, indices=range(7))
    assert rel_err_per_kind(an[..., :7], fd).max() < 5e-2


@pytest.mark.parametrize("shape", [(6,), (1, 6)])
def test_batch_of_one_keeps_its_dimension(track, shape):
    mpc = QPMPC(track)
    res = mpc(torch.zeros(shape, dtype=F64), BASIC)
    assert isinstance(res, MPCResult)
    assert res.u0.shape == (1, 1)
    assert res.u.shape == (1, N, 1) and res.x.shape == (1, N + 1, 6)
    assert res.info.active_lane.shape == (1, N)


def _nan_x0():
    x = torch.zeros(2, 6, dtype=F64)
    x[1, 3] = float("nan")
    return x


@pytest.mark.parametrize(
    ("x0", "theta", "par", "exc", "words"),
    [
        (_nan_x0(), BASIC, None, InvalidInputError, ["x0", "non-finite", "(1, 3)"]),
        (
            torch.zeros(2, 6),
            {**BASIC, "dbar": torch.tensor([0.0, float("nan")])},
            None,
            InvalidInputError,
            ["theta['dbar']", "non-finite"],
        ),
        (torch.zeros(3, 5), BASIC, None, InvalidInputError, ["x0", "(..., 6)", "(3, 5)"]),
        (torch.zeros(2, 3, 6), BASIC, None, InvalidInputError, ["x0", "(batch, 6)", "(2, 3, 6)"]),
        (torch.zeros(2, 6), torch.zeros(2, 3), None, InvalidInputError, ["theta", "(batch=2, 4)"]),
        (torch.zeros(2, 6), torch.ones(3, 4), None, InvalidInputError, ["theta", "(3, 4)"]),
        (
            torch.zeros(2, 6),
            {**BASIC, "W_d": torch.ones(3)},
            None,
            InvalidInputError,
            ["theta['W_d']", "(2,)"],
        ),
        (torch.zeros(2, 6), {"W_d": 1.0}, None, InvalidInputError, ["missing", "dbar"]),
        (torch.zeros(2, 6), {**BASIC, "W_N": 1.0}, None, UnknownOptionError, ["W_N", "learnable"]),
    ],
)
def test_bad_inputs_raise_the_right_error(track, x0, theta, par, exc, words):
    mpc = QPMPC(track, parametrization=par)
    with pytest.raises(exc) as info:
        mpc(x0, theta)
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_unknown_parameter_name_and_diff_method():
    with pytest.raises(UnknownOptionError, match="'W_x'.*expected one of"):
        Parametrization(learnable=("W_d", "W_x"))
    with pytest.raises(UnknownOptionError, match="'bogus'.*lane_margin"):
        Parametrization(fixed={"bogus": 1.0})
    with pytest.raises(UnknownOptionError, match="diff method 'adjoint'.*'kkt'"):
        LaneKeepingConfig(layer=LayerConfig(diff="adjoint"))
    with pytest.raises(InvalidInputError, match="both learnable and fixed"):
        Parametrization(learnable=("W_d",), fixed={"W_d": 1.0})
    with pytest.raises(UnknownOptionError, match="'nosuch'"):
        QPMPC(paper_track(), config=LaneKeepingConfig(layer=LayerConfig(solver="nosuch")))


# ------------------------------------------------------------------------------ infeasibility
def _three_states_bad_middle():
    x0 = torch.zeros(3, 6, dtype=F64)
    x0[:, 2] = torch.tensor([100.0, 300.0, 600.0], dtype=F64)
    x0[0, D], x0[2, D] = 0.5, -0.3
    x0[1, D], x0[1, TH] = 2.2, 0.2  # 5 cm from the edge of a 4.5 m lane, heading outward
    return x0


def test_infeasible_names_batch_element_and_rows_then_recovers(track):
    mpc = QPMPC(track)
    x0 = _three_states_bad_middle()
    mpc(x0[[0, 2, 0]], BASIC)  # a warm start exists before the failure
    with pytest.raises(InfeasibleError) as info:
        mpc(x0, BASIC)
    err = info.value
    assert err.batch_index == 1
    assert err.state == pytest.approx(x0[1].tolist())
    assert err.rows and all(r.split("[")[0] in ("lane", "steer", "rate") for r in err.rows)
    assert any(r.startswith("lane") for r in err.rows)
    assert "batch element 1" in str(err) and "soft=True" in str(err)
    assert isinstance(err, RuntimeError)
    # Not left half-written: the next feasible call equals a fresh layer's.
    good = x0[[0, 2, 0]]
    after = mpc(good, BASIC)
    fresh = QPMPC(track)(good, BASIC)
    torch.testing.assert_close(after.u, fresh.u, rtol=0, atol=1e-12)
    assert after.info.status == ["solved"] * 3


def test_soft_mode_degrades_gracefully_and_is_exact_when_feasible(track):
    x0 = _three_states_bad_middle()
    soft = QPMPC(track, config=LaneKeepingConfig(soft=True))
    res = soft(x0, BASIC)
    assert torch.isfinite(res.u).all() and torch.isfinite(res.x).all()
    assert res.info.slack[1].max() > 1e-3
    assert res.info.status == ["solved"] * 3
    # Feasible interior states: same action as hard mode, zero slack.
    good = x0[[0, 2]]
    soft.reset()
    r_soft = soft(good, BASIC)
    r_hard = QPMPC(track)(good, BASIC)
    torch.testing.assert_close(r_soft.u0, r_hard.u0, rtol=0, atol=1e-8)
    assert r_soft.info.slack.abs().max() < 1e-10


def test_soft_mode_gradients_match_central_differences(track):
    """The gradient of the soft QP where its lane rows are softened (the bad middle state,
    slack > 0 on 7 of 20 rows) and where they are not, against central differences of the
    layer with a reset before each call (these parameters do not move the cold-start point);
    measured 1.8e-7 relative."""
    soft = QPMPC(track, config=LaneKeepingConfig(soft=True))
    theta = {k: torch.tensor(v, dtype=F64, requires_grad=True) for k, v in BASIC.items()}
    res = soft(_three_states_bad_middle(), theta)
    grads = torch.autograd.grad(res.u0.sum(), list(theta.values()))
    assert all(torch.isfinite(g) for g in grads)
    x0 = _three_states_bad_middle()
    batch = {k: torch.full((3,), v, dtype=F64) for k, v in BASIC.items()}

    def loss(r):
        return r.u.sum((1, 2)) + (r.x[..., D] * W_D).sum(-1)

    def cold(value, name):
        soft.reset()
        return loss(soft(x0, {**batch, name: value}))

    theta = {k: v.clone().requires_grad_(True) for k, v in batch.items()}
    soft.reset()
    res = soft(x0, theta)
    assert (res.info.slack[1] > 1e-3).any() and res.info.slack[[0, 2]].abs().max() < 1e-10
    grads = torch.autograd.grad(loss(res).sum(), list(theta.values()))
    for name, g in zip(theta, grads, strict=True):
        # every element at once (they are independent): one column of a (B, 1) point
        col = batch[name].unsqueeze(1)
        fd = central_difference(lambda z, n=name: cold(z[:, 0], n), col, 1e-6, batched=True)
        fd = fd[:, 0]
        assert float(((g - fd).abs() / fd.abs().clamp(min=1.0)).max()) < 1e-6, name


# ------------------------------------------------------------------------------ closed loop
def _closed_loop(track, steps, s0, theta, cfg=None):
    from lmpcil.vehicle import NonlinearPlant

    veh = VehicleParams()
    mpc = QPMPC(track, veh, cfg or LaneKeepingConfig(lane_width=4.5))
    plant = NonlinearPlant(veh, track)
    x = torch.zeros(1, 6, dtype=F64)
    x[0, 2] = s0
    xp = plant.initial_state(x)
    ds = []
    with torch.no_grad():
        for _ in range(steps):
            obs = plant.observe(xp)
            res = mpc(obs, theta)
            assert res.info.status == ["solved"]
            xp = plant.step(xp, res.u0)
            ds.append(xp[0, D].item())
    return np.asarray(ds), plant.observe(xp)


def test_closed_loop_tightest_curve_offset_reference(track):
    """150 steps (208 m) through curve 7 (R = 68 m), tracking an offset of 1.6 m near the edge."""
    k_max = max(abs(c.kappa_peak) for c in track.curves())
    tight = next(c for c in track.curves() if abs(c.kappa_peak) == k_max)
    theta = {"W_d": 1.0, "dbar": 1.6, "W_th": 1.0, "W_dd": 1.0}
    d, _ = _closed_loop(track, 150, tight.s_start - 10.0, theta)
    assert np.all(np.abs(d) < 2.25)
    assert abs(d[-20:].mean() - 1.6) < 0.2


def test_closed_loop_full_lap_stays_in_lane(track):
    veh, dt = VehicleParams(), LaneKeepingConfig().dt
    steps = math.ceil(track.length / (veh.vx * dt))  # 1200 m at 13.89 m/s: 864 steps
    t = time.perf_counter()
    d, final = _closed_loop(track, steps, 0.0, BASIC)
    elapsed = time.perf_counter() - t
    assert final[0, 2] >= track.length - 1.0
    assert np.abs(d).max() < 0.5, np.abs(d).max()
    print(f"lap: {steps} steps in {elapsed:.1f} s, max |d| = {np.abs(d).max():.4f} m")
