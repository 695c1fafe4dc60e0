"""The paper's problem as an NLP (:class:`~lmpcil.problems.lane_keeping.LaneKeepingNLP`, CasADi)
against the QP layer and finite differences.

What is compared with what
--------------------------
* The declared model evaluated on CasADi symbols (``Dynamics.symbolic_step``, the NLP's route)
  is the torch model (``Dynamics.__call__``, here :meth:`FrenetBicycle.step`), to round-off.
* The NLP's optimum is the converged QP-SQP's (``sqp_iters=50, sqp_tol=1e-10``): at the SQP's
  fixed point the QP's KKT conditions are the NLP's.
* The NLP gradient (implicit function theorem on the exact KKT system) is checked against
  central finite differences of the NLP itself (cold starts), at plans with active and with
  inactive lane rows, for all 8 parameters and ``x0``.
* The converged QP-SQP gradient is the Gauss-Newton approximation of the same sensitivity
  (the second derivatives of the dynamics are dropped): close to the NLP's, not equal. We
  measured relative differences of 1e-5 to 2e-4 at these points; the bound below is loose.
* The same on a small generic declaration: ``tests/mpc/test_nlp.py``.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from _gradcheck import central_difference
from conftest import F64

from lmpcil.errors import InfeasibleError, InvalidInputError, SolverError
from lmpcil.mpc import (
    NLPMPC,
    LayerConfig,
)
from lmpcil.paper import TH, D
from lmpcil.problems.lane_keeping import (
    PARAM_NAMES,
    QPMPC,
    LaneKeepingConfig,
    LaneKeepingNLP,
    lane_keeping_problem,
)
from lmpcil.problems.lane_keeping import LaneKeepingParametrization as Parametrization
from lmpcil.vehicle import FrenetBicycle, VehicleParams

ALL = Parametrization(learnable=PARAM_NAMES)
BASIC = {"W_d": 1.0, "dbar": 0.0, "W_th": 1.0, "W_dd": 1.0}
# Row: s, d, th | W_d, dbar, W_th, W_dd, W_N, dbar_N, lane_margin, stiffness_scale.
ROWS = [
    (300.0, 1.5, 0.03, 5.0, 2.6, 1.0, 1.0, 2.0, 2.0, 0.1, 1.1),  # rides the left edge
    (620.0, -1.9, -0.04, 3.0, -2.6, 1.0, 0.5, 0.0, 0.0, 0.0, 1.0),  # rides the right edge
    (100.0, 0.2, 0.0, 1.0, -0.3, 1.0, 1.0, 0.5, 0.3, 0.2, 0.9),  # interior
]


def _batch(rows):
    t = torch.tensor(rows, dtype=F64)
    x0 = torch.zeros(len(rows), 6, dtype=F64)
    x0[:, 2], x0[:, D], x0[:, TH] = t[:, 0], t[:, 1], t[:, 2]
    return x0, t[:, 3:].clone()


@pytest.fixture(scope="module")
def nlp(track):
    pytest.importorskip("casadi")
    return LaneKeepingNLP(track, parametrization=ALL)


@pytest.fixture(scope="module")
def weights():
    gen = torch.Generator().manual_seed(0)
    return (
        torch.randn(len(ROWS), 20, 1, generator=gen, dtype=F64),
        torch.randn(len(ROWS), 21, generator=gen, dtype=F64),
    )


def _loss(res, weights):
    cu, cd = weights
    return (res.u * cu).sum(dim=(1, 2)) + (res.x[..., D] * cd).sum(dim=1)


def test_casadi_model_matches_torch(track):
    ca = pytest.importorskip("casadi")
    from lmpcil.mpc.ops import casadi_ops

    # the one model, evaluated on CasADi symbols (the NLP's route) and on torch tensors
    dyn = lane_keeping_problem(track, VehicleParams()).dynamics
    x, u, c = ca.SX.sym("x", 6), ca.SX.sym("u", 1), ca.SX.sym("c")
    step = ca.Function(
        "F", [x, u, c], [dyn.symbolic_step(x, u, {"stiffness_scale": c}, casadi_ops(ca))]
    )
    rng = np.random.default_rng(1)
    xs = rng.normal(size=(200, 6)) * [0.5, 0.2, 1.0, 1.5, 0.1, 0.05]
    xs[:, 2] = rng.uniform(-200.0, 2500.0, size=200)  # periodic in s, also past one lap
    us = rng.normal(size=(200, 1)) * 0.2
    cs = rng.uniform(0.8, 1.2, size=200)
    ref = dyn(
        torch.tensor(xs), torch.tensor(us), {"stiffness_scale": torch.tensor(cs, dtype=F64)}
    ).numpy()
    got = np.stack([np.asarray(step(xs[i], us[i], cs[i])).ravel() for i in range(200)])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-11)
    # ... which is the paper's FrenetBicycle step
    model = FrenetBicycle(VehicleParams(), track)
    direct = model.step(torch.tensor(xs), torch.tensor(us), torch.tensor(cs, dtype=F64)).numpy()
    np.testing.assert_allclose(got, direct, rtol=0, atol=1e-11)


def test_nlp_equals_converged_sqp(track, nlp):
    x0, theta = _batch(ROWS)
    nlp.reset()
    res = nlp(x0, theta)
    sqp = QPMPC(
        track,
        config=LaneKeepingConfig(layer=LayerConfig(sqp_iters=50, sqp_tol=1e-10)),
        parametrization=ALL,
    )
    ref = sqp(x0, theta)
    assert res.info.status == ["solved"] * len(ROWS)
    assert float(res.info.kkt_error.max()) < 1e-9
    assert (res.u - ref.u).abs().max() < 1e-6
    assert (res.x[..., D] - ref.x[..., D]).abs().max() < 1e-6
    assert torch.equal(res.info.active_lane, ref.info.active_lane)
    # the trajectory obeys the torch model (multiple-shooting defects closed)
    model = FrenetBicycle(VehicleParams(), track)
    sim = model.rollout(x0, res.u, theta[:, -1])
    assert (sim - res.x).abs().max() < 1e-8
    assert res.u0.shape == (len(ROWS), 1) and res.x.shape == (len(ROWS), 21, 6)


def test_gradient_matches_finite_differences(nlp, weights):
    x0, theta = _batch(ROWS)
    nlp.reset()
    xr, tr = x0.clone().requires_grad_(), theta.clone().requires_grad_()
    res = nlp(xr, tr)
    lane = res.info.active_lane.sum(1)
    assert (lane > 0).any() and (lane == 0).any(), "need plans with and without active lanes"
    assert ((lane > 0) & (lane < 20)).any(), "need a plan with some lane rows active, some not"
    gx, gt = torch.autograd.grad(_loss(res, weights).sum(), (xr, tr))

    def cold(z):
        nlp.reset()
        return _loss(nlp(z[:, :6].contiguous(), z[:, 6:].contiguous()), weights)

    fd = central_difference(cold, torch.cat((x0, theta), dim=1), 1e-6, batched=True)
    assert fd.shape == (len(ROWS), 14)
    grad = torch.cat((gx, gt), dim=1)
    rel = (grad - fd).norm(dim=1) / fd.norm(dim=1)
    assert rel.max() < 1e-6, rel


def test_gradient_close_to_sqp_gauss_newton(track, nlp, weights):
    x0, theta = _batch(ROWS)
    nlp.reset()
    sqp = QPMPC(
        track,
        config=LaneKeepingConfig(layer=LayerConfig(sqp_iters=50, sqp_tol=1e-10)),
        parametrization=ALL,
    )
    grads = []
    for layer in (nlp, sqp):
        xr, tr = x0.clone().requires_grad_(), theta.clone().requires_grad_()
        g = torch.autograd.grad(_loss(layer(xr, tr), weights).sum(), (xr, tr))
        grads.append(torch.cat(g, dim=1))
    rel = (grads[0] - grads[1]).norm(dim=1) / grads[0].norm(dim=1)
    # Gauss-Newton vs exact Hessian of the Lagrangian: measured 1e-5 to 2e-4 here.
    assert rel.max() < 1e-2, rel
    assert rel.max() > 1e-9, "the two should differ by the dropped dynamics curvature"


def test_sqpmethod_solver_and_warm_start(track):
    pytest.importorskip("casadi")

    x0, theta = _batch(ROWS[:2])
    a = LaneKeepingNLP(track, parametrization=ALL, solver="sqpmethod")
    b = LaneKeepingNLP(track, parametrization=ALL)
    ra, rb = a(x0, theta), b(x0, theta)
    assert (ra.u - rb.u).abs().max() < 1e-8
    # warm start along a rollout: the shifted guess takes fewer iterations than a cold start
    model = FrenetBicycle(VehicleParams(), track)
    x1 = model.step(x0, rb.u0, theta[:, -1])
    cold_iters = b.solve_one(x1[0].numpy(), np.array(theta[0].tolist())).iterations
    warm = b(x1, theta, warm=rb)
    assert warm.info.status == ["solved", "solved"]
    assert int(warm.info.iterations[0]) <= cold_iters
    # a bare call keeps nothing: the same call again is the cold start, bit for bit
    again, cold = b(x1, theta), b(x1, theta)
    assert torch.equal(again.u, cold.u) and int(again.info.iterations[0]) == cold_iters


def test_single_state_and_dict_theta(track):
    pytest.importorskip("casadi")

    layer = LaneKeepingNLP(track)
    res = layer(torch.zeros(6, dtype=F64), BASIC)
    assert res.u0.shape == (1, 1)
    assert abs(float(res.u0)) < 1e-6


def test_soft_lane_rows_match_qp(track):
    pytest.importorskip("casadi")

    x0, theta = _batch(ROWS[:2])
    cfg = LaneKeepingConfig(soft=True)
    res = LaneKeepingNLP(track, config=cfg, parametrization=ALL)(x0, theta)
    ref = QPMPC(
        track,
        config=LaneKeepingConfig(soft=True, layer=LayerConfig(sqp_iters=50, sqp_tol=1e-10)),
        parametrization=ALL,
    )(x0, theta)
    assert (res.u - ref.u).abs().max() < 1e-6
    assert res.info.slack.shape == (2, 20)


def test_solver_failure_reports_status(track):
    pytest.importorskip("casadi")

    x0 = torch.zeros(1, 6, dtype=F64)
    x0[0, D] = 5.0  # 2.75 m outside the lane: the hard lane rows cannot be met
    with pytest.raises(InfeasibleError, match="Infeasible_Problem_Detected"):
        LaneKeepingNLP(track)(x0, BASIC)
    x0[0, D], x0[0, TH] = 2.0, 0.03
    with pytest.raises(SolverError, match="Maximum_Iterations_Exceeded"):
        LaneKeepingNLP(track, max_iter=1, polish=False)(x0, BASIC)


def test_missing_casadi_gives_clear_error(track, monkeypatch):
    from lmpcil.mpc.nlp import MissingDependencyError

    monkeypatch.setitem(sys.modules, "casadi", None)
    with pytest.raises(ImportError, match=r"pip install 'lmpcil\[nlp\]'") as info:
        LaneKeepingNLP(track)
    assert isinstance(info.value, MissingDependencyError)


def test_the_generic_nlp_refuses_a_track_and_names_the_instance(track):
    pytest.importorskip("casadi")
    with pytest.raises(InvalidInputError, match="LaneKeepingNLP"):
        NLPMPC(track)


def test_core_package_runs_without_casadi():
    code = (
        "import sys; sys.modules['casadi'] = None; import torch; torch.set_num_threads(1); "
        "import lmpcil, lmpcil.mpc.nlp; "  # the application: tests/studies/test_without_casadi.py
        "r = lmpcil.QPMPC(lmpcil.load_track())(torch.zeros(1, 6, dtype=torch.float64), "
        "{'W_d': 1., 'dbar': 0., 'W_th': 1., 'W_dd': 1.}); print(r.u0.shape)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "torch.Size([1, 1])" in out.stdout
