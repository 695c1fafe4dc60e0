"""Tests of lmpcil.mpc.nlp: the NLP-MPC layer (CasADi) against the QP layer and finite differences.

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
* The same on a small generic declaration (:func:`toy_problem`: two states, two inputs, a rate
  term with a previous input, a per-stage runtime reference, a soft box, a parametric box, a
  constant box and a nonlinear row): NLP optimum = converged QP-SQP (daqp) to 1e-8 on ``u``
  with some rows active and some not, and NLP gradients = central differences.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from lmpcil.errors import InfeasibleError, InvalidInputError, SolverError
from lmpcil.model import TH, D, FrenetBicycle, VehicleParams
from lmpcil.mpc import (
    LSQ,
    Box,
    Dynamics,
    LayerConfig,
    LinearizedMPC,
    LinearRows,
    MPCProblem,
    Nonlinear,
    Parameter,
    Soft,
)
from lmpcil.problems.lane_keeping import (
    PARAM_NAMES,
    QPMPC,
    MPCConfig,
    Parametrization,
    lane_keeping_problem,
)
from lmpcil.track import load_track

F64 = torch.float64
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
def track():
    return load_track()


@pytest.fixture(scope="module")
def nlp(track):
    pytest.importorskip("casadi")
    from lmpcil.mpc.nlp import NLPMPC

    return NLPMPC(track, parametrization=ALL)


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
    sqp = QPMPC(track, config=MPCConfig(sqp_iters=50, sqp_tol=1e-10), parametrization=ALL)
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
    eps = 1e-6
    fd = torch.zeros(len(ROWS), 14, dtype=F64)
    with torch.no_grad():
        for j in range(14):
            vals = []
            for sign in (1.0, -1.0):
                x, t = x0.clone(), theta.clone()
                if j < 6:
                    x[:, j] += sign * eps
                else:
                    t[:, j - 6] += sign * eps
                nlp.reset()
                vals.append(_loss(nlp(x, t), weights))
            fd[:, j] = (vals[0] - vals[1]) / (2 * eps)
    grad = torch.cat((gx, gt), dim=1)
    rel = (grad - fd).norm(dim=1) / fd.norm(dim=1)
    assert rel.max() < 1e-6, rel


def test_gradient_close_to_sqp_gauss_newton(track, nlp, weights):
    x0, theta = _batch(ROWS)
    nlp.reset()
    sqp = QPMPC(track, config=MPCConfig(sqp_iters=50, sqp_tol=1e-10), parametrization=ALL)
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
    from lmpcil.mpc.nlp import NLPMPC

    x0, theta = _batch(ROWS[:2])
    a = NLPMPC(track, parametrization=ALL, solver="sqpmethod")
    b = NLPMPC(track, parametrization=ALL)
    ra, rb = a(x0, theta), b(x0, theta)
    assert (ra.u - rb.u).abs().max() < 1e-8
    # warm start along a rollout: the shifted guess takes fewer iterations than a cold start
    model = FrenetBicycle(VehicleParams(), track)
    x1 = model.step(x0, rb.u0, theta[:, -1])
    cold_iters = b.solve_one(x1[0].numpy(), np.array(theta[0].tolist())).iterations
    warm = b(x1, theta)
    assert warm.info.status == ["solved", "solved"]
    assert int(warm.info.iterations[0]) <= cold_iters
    b.reset()
    assert b._prev is None


def test_single_state_and_dict_theta(track):
    pytest.importorskip("casadi")
    from lmpcil.mpc.nlp import NLPMPC

    layer = NLPMPC(track)
    res = layer(torch.zeros(6, dtype=F64), BASIC)
    assert res.u0.shape == (1, 1)
    assert abs(float(res.u0)) < 1e-6


def test_soft_lane_rows_match_qp(track):
    pytest.importorskip("casadi")
    from lmpcil.mpc.nlp import NLPMPC

    x0, theta = _batch(ROWS[:2])
    cfg = MPCConfig(soft=True)
    res = NLPMPC(track, config=cfg, parametrization=ALL)(x0, theta)
    ref = QPMPC(
        track, config=MPCConfig(soft=True, sqp_iters=50, sqp_tol=1e-10), parametrization=ALL
    )(x0, theta)
    assert (res.u - ref.u).abs().max() < 1e-6
    assert res.info.slack.shape == (2, 20)


def test_solver_failure_reports_status(track):
    pytest.importorskip("casadi")
    from lmpcil.mpc.nlp import NLPMPC

    x0 = torch.zeros(1, 6, dtype=F64)
    x0[0, D] = 5.0  # 2.75 m outside the lane: the hard lane rows cannot be met
    with pytest.raises(InfeasibleError, match="Infeasible_Problem_Detected"):
        NLPMPC(track)(x0, BASIC)
    x0[0, D], x0[0, TH] = 2.0, 0.03
    with pytest.raises(SolverError, match="Maximum_Iterations_Exceeded"):
        NLPMPC(track, max_iter=1, polish=False)(x0, BASIC)


def test_missing_casadi_gives_clear_error(track, monkeypatch):
    from lmpcil.mpc.nlp import NLPMPC, MissingDependencyError

    monkeypatch.setitem(sys.modules, "casadi", None)
    with pytest.raises(ImportError, match=r"pip install lmpcil\[nlp\]") as info:
        NLPMPC(track)
    assert isinstance(info.value, MissingDependencyError)
    with pytest.raises(MissingDependencyError, match=r"pip install lmpcil\[nlp\]"):
        NLPMPC(toy_problem())


def test_core_package_runs_without_casadi():
    code = (
        "import sys; sys.modules['casadi'] = None; import torch; torch.set_num_threads(1); "
        "import lmpcil, lmpcil.mpc.nlp, lmpcil.compare; "
        "r = lmpcil.QPMPC(lmpcil.load_track())(torch.zeros(1, 6, dtype=torch.float64), "
        "{'W_d': 1., 'dbar': 0., 'W_th': 1., 'W_dd': 1.}); print(r.u0.shape)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "torch.Size([1, 1])" in out.stdout


# ------------------------------------------------------------------------------ a generic problem
TOY_N = 10


def _toy_ode(x, u, p, mx):
    d, th = mx.unstack(x)
    v, w = mx.unstack(u)
    return mx.stack([v * mx.sin(th), p["gain"] * w])


def _toy_lat_acc(x, u, p, mx):
    v, w = mx.unstack(u)
    return mx.stack([p["gain"] * v * w])


def _toy_radius(x, u, p, mx):
    d, th = mx.unstack(x)
    return mx.stack([d * d + 4.0 * th * th])


def toy_problem(variant: str = "a") -> MPCProblem:
    """A car-like toy: lateral offset ``d`` and heading ``th``, inputs speed ``v`` and turn rate
    ``w`` (``d' = v sin th``, ``th' = gain w``; RK4, two substeps).

    Variant ``"a"``: tracking of a per-stage runtime reference ``d_ref`` (N, 1), a rate term
    on both inputs with the previous input ``u_prev`` (runtime), a soft corridor on ``d``, a
    constant box (variable bounds) on ``w``, a box on ``v`` with a parametric upper bound and a
    nonlinear lateral-acceleration row ``|gain v w| <= a_max``. Variant ``"b"``: the rate term
    without a previous input (k = 0 dropped), general linear rows with constant bounds and a
    nonlinear row of the state only (stages 1..N).
    """
    n = TOY_N
    params = (
        Parameter("W_d", 1.0, kind="learnable"),
        Parameter("v_ref", 1.0, kind="learnable"),
        Parameter("W_rate", [0.5, 0.2], kind="learnable"),
        Parameter("gain", 1.0, kind="learnable"),
        Parameter("d_ref", np.zeros((n, 1)), kind="runtime"),
        Parameter("u_prev", [1.0, 0.0], kind="runtime"),
        Parameter("a_max", 0.8),
        Parameter("v_max", 1.6),
    )
    common = (
        LSQ("track", states=("d",), weight="W_d", reference="d_ref", stages=slice(1, None)),
        LSQ("heading", states=("th",), weight=0.1, stages=slice(1, None)),
        LSQ("speed", inputs=("v",), weight=1.0, reference="v_ref"),
    )
    if variant == "a":
        cost = (
            *common,
            LSQ("smooth", inputs=("v", "w"), weight="W_rate", rate=True, previous="u_prev"),
        )
        constraints = (
            Box(
                "corridor",
                states=("d",),
                lower=-1.0,
                upper=1.0,
                stages=slice(1, None),
                soft=Soft(l1=100.0, l2=1.0),
            ),
            Box("w_box", inputs=("w",), lower=-1.5, upper=1.5),
            Box("v_box", inputs=("v",), lower=0.5, upper="v_max"),
            Nonlinear(
                "lat_acc", h=_toy_lat_acc, rows=1, lower=lambda p: -p["a_max"], upper="a_max"
            ),
        )
    else:
        cost = (
            *common,
            LSQ("smooth", inputs=("v", "w"), weight="W_rate", rate=True),
            LSQ("effort", inputs=("w",), weight=lambda p: 0.05 * p["gain"]),
        )
        constraints = (
            LinearRows(
                "mix",
                Cx=[[1.0, 0.5]],
                Cu=[[0.0, 0.2]],
                lower=-2.0,
                upper=0.9,
                stages=slice(0, None),
            ),
            Box("v_box", inputs=("v",), lower=0.5, upper="v_max"),
            Nonlinear(
                "radius", h=_toy_radius, rows=1, upper=1.2, stages=slice(1, None), uses_inputs=False
            ),
        )
    return MPCProblem(
        name=f"toy_{variant}",
        dynamics=Dynamics(states=("d", "th"), inputs=("v", "w"), ode=_toy_ode, dt=0.2, substeps=2),
        horizon=n,
        cost=cost,
        constraints=constraints,
        parameters=params,
    )


def _toy_inputs():
    # theta: W_d, v_ref, W_rate (2), gain (the declared learnable order)
    x0 = torch.tensor([[0.0, 0.0], [0.3, -0.2]], dtype=F64)
    theta = torch.tensor([[2.0, 1.2, 0.5, 0.2, 1.0], [1.0, 0.8, 0.3, 0.1, 1.1]], dtype=F64)
    d_ref = torch.stack([torch.linspace(0.2, 1.6, TOY_N), torch.linspace(-0.5, -1.4, TOY_N)])
    runtime = {
        "d_ref": d_ref.to(F64).unsqueeze(-1),
        "u_prev": torch.tensor([[1.0, 0.0], [0.9, 0.3]], dtype=F64),
    }
    return x0, theta, runtime


@pytest.fixture(scope="module")
def toy_nlp():
    pytest.importorskip("casadi")
    from lmpcil.mpc.nlp import NLPMPC

    return NLPMPC(toy_problem())


def test_toy_symbolic_model_and_rows_match_torch():
    ca = pytest.importorskip("casadi")
    from lmpcil.mpc.linearize import broadcast_params
    from lmpcil.mpc.ops import TORCH_OPS, casadi_ops

    problem = toy_problem()
    x, u, gain = ca.SX.sym("x", 2), ca.SX.sym("u", 2), ca.SX.sym("gain")
    mx = casadi_ops(ca)
    con = problem.constraints[-1]
    fun = ca.Function(
        "F",
        [x, u, gain],
        [problem.dynamics.symbolic_step(x, u, {"gain": gain}, mx), con.h(x, u, {"gain": gain}, mx)],
    )
    rng = np.random.default_rng(2)
    xs, us, gs = rng.normal(size=(50, 2)), rng.normal(size=(50, 2)), rng.uniform(0.5, 1.5, 50)
    p = broadcast_params({"gain": torch.tensor(gs, dtype=F64)}, ())
    ref = problem.dynamics(torch.tensor(xs), torch.tensor(us), p).numpy()
    ref_h = con.h(torch.tensor(xs), torch.tensor(us), p, TORCH_OPS).numpy()
    got = [fun(xs[i], us[i], gs[i]) for i in range(50)]
    np.testing.assert_allclose(
        np.stack([np.asarray(g[0]).ravel() for g in got]), ref, rtol=0, atol=1e-13
    )
    np.testing.assert_allclose(
        np.stack([np.asarray(g[1]).ravel() for g in got]), ref_h, rtol=0, atol=1e-13
    )


@pytest.mark.parametrize("variant", ["a", "b"])
def test_toy_nlp_equals_converged_sqp(variant, toy_nlp):
    from lmpcil.mpc.nlp import NLPMPC

    problem = toy_problem(variant)
    nlp = toy_nlp if variant == "a" else NLPMPC(problem)
    x0, theta, runtime = _toy_inputs()
    nlp.reset()
    res = nlp(x0, theta, runtime)
    ref = LinearizedMPC(problem, LayerConfig(sqp_iters=50, sqp_tol=1e-10, solver="daqp"))(
        x0, theta, runtime
    )
    assert res.info.status == ["solved", "solved"] == ref.info.status
    assert ref.info.sqp_iterations < 50
    assert float(res.info.kkt_error.max()) < 1e-9
    assert (res.u - ref.u).abs().max() < 1e-8
    assert (res.x - ref.x).abs().max() < 1e-8
    assert res.u0.shape == (2, 2) and res.u.shape == (2, TOY_N, 2)
    assert res.x.shape == (2, TOY_N + 1, 2)
    # the same active sets, under the same names and shapes (B, K, rows)
    assert set(res.info.active) == {c.name for c in problem.constraints}
    for name, mask in ref.info.active.items():
        assert res.info.active[name].shape == mask.shape
        assert torch.equal(res.info.active[name], mask), name
    # some rows active, some not (on each element for the nonlinear row)
    counts = {k: int(v.sum()) for k, v in res.info.active.items()}
    assert any(counts.values()) and not all(counts.values()), counts
    nonlinear = res.info.active[problem.constraints[-1].name].flatten(1).sum(1)
    assert ((nonlinear > 0) & (nonlinear < TOY_N)).all(), nonlinear
    if variant == "a":
        assert counts["corridor"] > 0 and counts["v_box"] == 0
        assert res.info.slacks["corridor"].shape == (2, TOY_N, 1)
        assert res.info.slack.shape == ref.info.slack.shape == (2, TOY_N)
        assert res.info.slack.abs().max() < 1e-9  # exact L1 penalty: no slack needed
        assert res.info.active_lat_acc.shape == (2, TOY_N)
    else:
        assert res.info.slacks == {} and res.info.slack.shape == (2, TOY_N)
    # the trajectory obeys the torch model (multiple-shooting defects closed)
    p = nlp.parametrization.resolve(theta, 2, runtime)
    from lmpcil.mpc.linearize import rollout

    sim = rollout(problem.dynamics, x0, res.u, p)
    assert (sim - res.x).abs().max() < 1e-9


def test_toy_gradient_matches_finite_differences(toy_nlp):
    x0, theta, runtime = _toy_inputs()
    gen = torch.Generator().manual_seed(3)
    cu = torch.randn(2, TOY_N, 2, generator=gen, dtype=F64)
    cx = torch.randn(2, TOY_N + 1, 2, generator=gen, dtype=F64)

    def loss(res):
        return (res.u * cu).sum(dim=(1, 2)) + (res.x * cx).sum(dim=(1, 2))

    toy_nlp.reset()
    xr, tr = x0.clone().requires_grad_(), theta.clone().requires_grad_()
    res = toy_nlp(xr, tr, runtime)
    assert int(res.info.active["lat_acc"].sum()) > 0
    gt, gx = torch.autograd.grad(loss(res).sum(), (tr, xr))
    grad = torch.cat((gt, gx), dim=1)
    eps = 1e-6
    fd = torch.zeros_like(grad)
    with torch.no_grad():
        for j in range(grad.shape[1]):
            vals = []
            for sign in (1.0, -1.0):
                x, t = x0.clone(), theta.clone()
                if j < theta.shape[1]:
                    t[:, j] += sign * eps
                else:
                    x[:, j - theta.shape[1]] += sign * eps
                toy_nlp.reset()
                vals.append(loss(toy_nlp(x, t, runtime)))
            fd[:, j] = (vals[0] - vals[1]) / (2 * eps)
    rel = (grad - fd).norm(dim=1) / fd.norm(dim=1)
    assert rel.max() < 1e-6, rel
    # a dict theta gives the same gradient
    toy_nlp.reset()
    named = {
        "W_d": theta[:, 0].clone().requires_grad_(),
        "v_ref": theta[:, 1].clone(),
        "W_rate": theta[:, 2:4].clone(),
        "gain": theta[:, 4].clone(),
    }
    (g_wd,) = torch.autograd.grad(loss(toy_nlp(x0, named, runtime)).sum(), (named["W_d"],))
    assert torch.allclose(g_wd, gt[:, 0], rtol=1e-9, atol=1e-12)


def test_toy_warm_start_shift_and_sqpmethod(toy_nlp):
    from lmpcil.mpc.nlp import NLPMPC

    x0, theta, runtime = _toy_inputs()
    toy_nlp.reset()
    first = toy_nlp(x0, theta, runtime)
    # one step later along the plan: the shifted solution is the guess
    x1 = first.x[:, 1].detach()
    later = dict(runtime, u_prev=first.u0.detach())
    p = toy_nlp.parametrization.resolve(theta, 2, later)
    flat = torch.cat([p[q.name].reshape(2, -1) for q in toy_nlp.problem.parameters], dim=1)
    cold = toy_nlp.solve_one(x1[0].numpy(), flat[0].numpy())
    warm = toy_nlp(x1, theta, later)
    assert warm.info.status == ["solved", "solved"]
    assert int(warm.info.iterations[0]) < cold.iterations
    assert (
        warm.u[0] - torch.as_tensor(toy_nlp.nlp.unpack(cold.w, x1[0].numpy())[0])
    ).abs().max() < 1e-9
    # the shift tables move every quantity one stage (the last keeps its own)
    nlp = toy_nlp.nlp
    w = np.arange(nlp.nw, dtype=np.float64)
    u, x = nlp.unpack(nlp.shift(w, np.zeros(nlp.ng), np.zeros(nlp.nw))[0], np.zeros(2))
    u0, x0_ = nlp.unpack(w, np.zeros(2))
    assert np.array_equal(u[:-1], u0[1:]) and np.array_equal(u[-1], u0[-1])
    assert np.array_equal(x[1:-1], x0_[2:]) and np.array_equal(x[-1], x0_[-1])
    # CasADi's SQP (exact Hessian, regularized where indefinite) finds the same optimum
    sqp = NLPMPC(
        toy_problem(), solver="sqpmethod", solver_options={"convexify_strategy": "regularize"}
    )
    assert (sqp(x0, theta, runtime).u - first.u).abs().max() < 1e-8


def test_dynamics_without_ode_refused():
    pytest.importorskip("casadi")
    from lmpcil.mpc.nlp import NLPMPC

    base = toy_problem()
    dyn = Dynamics(states=("d", "th"), inputs=("v", "w"), step=lambda x, u, p: x, dt=0.2)
    problem = MPCProblem(
        dynamics=dyn,
        horizon=base.horizon,
        cost=base.cost,
        constraints=base.constraints,
        parameters=base.parameters,
    )
    with pytest.raises(InvalidInputError, match="ode="):
        NLPMPC(problem)
    with pytest.raises(InvalidInputError, match="vehicle"):
        NLPMPC(base, VehicleParams())
