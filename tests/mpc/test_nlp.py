"""Tests of lmpcil.mpc.nlp, the NLP-MPC layer (CasADi), on a small generic declaration.

:func:`toy_problem`: two states, two inputs, a rate term with a previous input, a per-stage
runtime reference, a soft box, a parametric box, a constant box and a nonlinear row. The NLP's
optimum is the converged QP-SQP's (daqp) to 1e-8 on ``u`` with some rows active and some not
(at the SQP's fixed point the QP's KKT conditions are the NLP's), and the NLP gradients
(implicit function theorem on the exact KKT system) equal central differences. The paper's
problem is tested in ``tests/problems/test_lane_keeping_nlp.py``.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch
from _gradcheck import central_difference
from conftest import F64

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
from lmpcil.mpc.errors import InvalidInputError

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
    nt = theta.shape[1]

    def cold(z):
        toy_nlp.reset()
        return loss(toy_nlp(z[:, nt:].contiguous(), z[:, :nt].contiguous(), runtime))

    fd = central_difference(cold, torch.cat((theta, x0), dim=1), 1e-6, batched=True)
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
    again = toy_nlp(x1, theta, later)  # a bare call starts cold: as many iterations
    assert int(again.info.iterations[0]) == cold.iterations
    warm = toy_nlp(x1, theta, later, warm=first)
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
    with pytest.raises(InvalidInputError, match="config must be an NLPConfig"):
        NLPMPC(base, {"warm_start": True})


def test_nlp_takes_its_own_config_and_refuses_the_qp_layers():
    """``NLPMPC`` reads an :class:`NLPConfig` (warm start, active-set rule); a ``LayerConfig``
    is refused, never half read, with the fields that carry over named."""
    pytest.importorskip("casadi")
    from lmpcil.mpc import ActiveSetRule, NLPConfig
    from lmpcil.mpc.nlp import NLPMPC

    base = toy_problem()
    with pytest.raises(InvalidInputError, match="NLPMPC takes an NLPConfig") as info:
        NLPMPC(base, LayerConfig(warm_start=False))
    assert "warm_start, active_set carry over" in str(info.value)
    assert "sqp_iters" in str(info.value) and "NLPConfig.from_layer" in str(info.value)
    rule = ActiveSetRule(dual_tol=1e-7)
    layer = NLPMPC(base, NLPConfig.from_layer(LayerConfig(warm_start=False, active_set=rule)))
    assert layer.nlp_config == NLPConfig(warm_start=False, active_set=rule)
    assert NLPMPC(base).nlp_config == NLPConfig()
    # the warm start is read from the NLPConfig: off, a warm start given is not used
    x0, theta, runtime = _toy_inputs()
    cold = NLPMPC(base, NLPConfig(warm_start=False))
    first = cold(x0, theta, runtime)
    again = cold(x0, theta, runtime, warm=first)
    assert again.info.iterations.tolist() == first.info.iterations.tolist()
    assert torch.equal(again.u, first.u)
    with pytest.raises(InvalidInputError, match="warm_start must be True or False"):
        NLPConfig(warm_start=1)
    with pytest.raises(InvalidInputError, match="active_set must be an ActiveSetRule"):
        NLPConfig(active_set={"dual_tol": 1e-7})
    with pytest.raises(InvalidInputError, match="from_layer needs a LayerConfig"):
        NLPConfig.from_layer(NLPConfig())


def test_missing_casadi_gives_clear_error(monkeypatch):
    from lmpcil.mpc import NLPMPC
    from lmpcil.mpc.nlp import MissingDependencyError

    monkeypatch.setitem(sys.modules, "casadi", None)
    with pytest.raises(MissingDependencyError, match=r"pip install 'lmpcil\[nlp\]'"):
        NLPMPC(toy_problem())


def test_indexing_a_vector_parameter_names_the_way_that_works():
    """``p["c"][..., 0]`` works on torch tensors but not on CasADi symbols: the NLP layer says
    so and what to write (``mx.unstack``), which works in both layers."""
    pytest.importorskip("casadi")
    from lmpcil.mpc import NLPMPC

    def declare(ode):
        return MPCProblem(
            dynamics=Dynamics(states=("d", "th"), inputs=("v", "w"), ode=ode, dt=0.1),
            horizon=5,
            cost=(LSQ("d", states=("d",), stages=slice(1, None)), LSQ("u", inputs=("v", "w"))),
            parameters=(Parameter("c", [1.0, 2.0]),),
        )

    def indexed(x, u, p, mx):
        d, th = mx.unstack(x)
        v, w = mx.unstack(u)
        return mx.stack([v * mx.sin(th), p["c"][..., 0] * w])

    def unstacked(x, u, p, mx):
        d, th = mx.unstack(x)
        v, w = mx.unstack(u)
        return mx.stack([v * mx.sin(th), mx.unstack(p["c"])[0] * w])

    with pytest.raises(InvalidInputError, match=r"Dynamics ode .* mx\.unstack\(v\)"):
        NLPMPC(declare(indexed))
    x0 = torch.tensor([[0.5, 0.1]], dtype=F64)
    a = NLPMPC(declare(unstacked))(x0)
    b = LinearizedMPC(declare(indexed), LayerConfig(sqp_iters=30, sqp_tol=1e-12))(x0)
    assert float((a.u - b.u).abs().max()) < 1e-8
