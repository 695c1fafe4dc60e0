"""Tests of the problem declaration (lmpcil.mpc.problem) and the generic layer's pieces.

* Jacobians: the model's analytic ones and torch.func's (vmap over batch and horizon) against
  central finite differences, and against each other.
* Declarations: per-stage and per-component values, input-rate terms with a previous input,
  general linear rows, nonlinear rows, soft groups, parameter kinds; each checked against a
  direct evaluation of the declared cost / constraints on the QP's solution.
* Bad declarations raise clear errors.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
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
    Parametrization,
    Soft,
)
from lmpcil.mpc.errors import InfeasibleError, InvalidInputError, UnknownOptionError


# ------------------------------------------------------------------------------ a toy problem
def double_integrator(horizon=8, **kw):
    """pos, vel; inputs acc and a second (useless but penalized) input; features under test."""

    def ode(x, u, p, mx):
        pos, vel = mx.unstack(x)
        acc, push = mx.unstack(u)
        return mx.stack([vel, acc + 0.1 * push - p["drag"] * vel])

    cost = kw.pop(
        "cost",
        (
            LSQ("pos", states=("pos",), weight="W_pos", reference="target", stages=slice(1, None)),
            LSQ("vel", states=("vel",), weight=0.1, stages=slice(1, None)),
            LSQ("effort", inputs=("acc", "push"), weight="W_u"),
            LSQ("jerk", inputs=("acc",), weight=0.5, rate=True, previous="acc_prev"),
        ),
    )
    cons = kw.pop(
        "constraints",
        (
            Box("acc", inputs=("acc",), lower=-1.0, upper=1.0),
            LinearRows("mix", Cx=[[1.0, 0.5]], lower=None, upper="pos_max", stages=slice(1, None)),
            Nonlinear(
                "energy",
                h=lambda x, u, p, mx: mx.stack([mx.unstack(x)[1] ** 2]),
                rows=1,
                upper=0.64,
                stages=slice(1, None),
                uses_inputs=False,
            ),
        ),
    )
    params = (
        Parameter("W_pos", 1.0, kind="learnable"),
        Parameter("target", 1.0, shape=(horizon, 1), kind="learnable"),
        Parameter("W_u", [0.2, 1.0], kind="fixed"),
        Parameter("drag", 0.1),
        Parameter("acc_prev", 0.0, shape=(1,), kind="runtime"),
        Parameter("pos_max", 1.5),
    )
    return MPCProblem(
        dynamics=Dynamics(("pos", "vel"), ("acc", "push"), ode=ode, dt=0.2),
        horizon=horizon,
        cost=cost,
        constraints=cons,
        parameters=params,
        **kw,
    )


def declared_objective(x, u, p, acc_prev):
    """The toy problem's cost evaluated directly from its definition (B,)."""
    w_pos, target, w_u = p["W_pos"], p["target"][..., 0], p["W_u"]
    c = (w_pos.unsqueeze(-1) * (x[:, 1:, 0] - target) ** 2).sum(-1)
    c = c + 0.1 * (x[:, 1:, 1] ** 2).sum(-1)
    c = c + (w_u.unsqueeze(1) * u**2).sum((-1, -2))
    prev = torch.cat((acc_prev, u[:, :-1, 0]), dim=1)
    return c + 0.5 * ((u[:, :, 0] - prev) ** 2).sum(-1)


def test_generic_layer_solves_the_declared_problem():
    pb = double_integrator()
    mpc = LinearizedMPC(pb, LayerConfig(solver="daqp", sqp_iters=30, sqp_tol=1e-12))
    x0 = torch.tensor([[0.0, 0.0], [1.2, 0.7], [-0.5, 0.2]], dtype=F64)
    target = torch.linspace(0.5, 2.5, 8, dtype=F64).view(1, 8, 1).expand(3, 8, 1)
    theta = {"W_pos": torch.tensor([1.0, 5.0, 0.5], dtype=F64), "target": target}
    runtime = {"acc_prev": torch.tensor([[0.0], [0.5], [-0.5]], dtype=F64)}
    res = mpc(x0, theta, runtime)
    assert res.info.status == ["solved"] * 3
    assert res.u.shape == (3, 8, 2) and res.x.shape == (3, 9, 2) and res.u0.shape == (3, 2)
    # the prediction is the model's rollout at the converged SQP point
    p = mpc.parametrization.resolve(theta, 3, runtime)
    xs = [x0]
    for k in range(8):
        xs.append(pb.dynamics(xs[-1], res.u[:, k], p))
    torch.testing.assert_close(res.x, torch.stack(xs, 1), rtol=0, atol=1e-9)
    # constraints hold, some are active, some not
    assert (res.u[..., 0].abs() <= 1 + 1e-9).all()
    mix = res.x[:, 1:, 0] + 0.5 * res.x[:, 1:, 1]
    assert (mix <= 1.5 + 1e-9).all()
    assert (res.x[:, 1:, 1] ** 2 <= 0.64 + 1e-8).all()
    act = res.info.active
    assert set(act) == {"acc", "mix", "energy"}
    assert act["mix"].shape == (3, 8, 1) and act["acc"].shape == (3, 8, 1)
    assert any(bool(a.any()) for a in act.values())
    assert not all(bool(a.all()) for a in act.values())
    # optimality: no feasible perturbation of the inputs lowers the declared objective
    base = declared_objective(res.x, res.u, p, runtime["acc_prev"])
    g = torch.Generator().manual_seed(0)
    for _ in range(30):
        du = 1e-3 * torch.randn(res.u.shape, generator=g, dtype=F64)
        u2 = res.u.detach() + du
        xs = [x0]
        for k in range(8):
            xs.append(pb.dynamics(xs[-1], u2[:, k], p))
        x2 = torch.stack(xs, 1)
        ok = (
            (u2[..., 0].abs() <= 1)
            & ((x2[:, 1:, 0] + 0.5 * x2[:, 1:, 1]) <= 1.5).all(-1).unsqueeze(-1)
            & (x2[:, 1:, 1] ** 2 <= 0.64).all(-1).unsqueeze(-1)
        ).all(-1)
        c2 = declared_objective(x2, u2, p, runtime["acc_prev"])
        assert (c2[ok] >= base.detach()[ok] - 1e-9).all()


@pytest.mark.parametrize("previous", [None, "acc_prev"])
def test_rate_terms_couple_consecutive_inputs(previous):
    cost = (
        LSQ("effort", inputs=("acc", "push"), weight=0.1),
        LSQ("jerk", inputs=("acc",), weight=2.0, rate=True, previous=previous),
    )
    pb = double_integrator(cost=cost, constraints=())
    mpc = LinearizedMPC(pb, LayerConfig(solver="daqp"))
    run = {"acc_prev": torch.tensor([[0.7]], dtype=F64)}
    theta = {"W_pos": 1.0, "target": torch.zeros(8, 1, dtype=F64)}
    qp = mpc.condense(*_cold(mpc, torch.zeros(1, 2, dtype=F64), theta, run))
    h, g = qp.H[0], qp.g[0]  # U = (acc_0, push_0, acc_1, push_1, ...): H = 2 (0.1 I + 2 D'D)
    first = 0.2 + (8.0 if previous else 4.0)  # acc_0 in the k=1 row (and the k=0 one)
    assert float(h[0, 0]) == pytest.approx(first, rel=1e-12)
    assert float(h[2, 2]) == pytest.approx(0.2 + 8.0, rel=1e-12)
    assert float(h[14, 14]) == pytest.approx(0.2 + 4.0, rel=1e-12)
    assert float(h[0, 2]) == pytest.approx(-4.0, rel=1e-12)
    assert float(h[1, 1]) == pytest.approx(0.2, rel=1e-12)
    assert float(h[1, 3]) == 0.0
    assert float(g[0]) == pytest.approx(-4.0 * 0.7 if previous else 0.0, abs=1e-12)


def _cold(mpc, x0, theta=None, runtime=None):
    x0, p = mpc.resolve(x0, theta, runtime)
    xbar, ubar = mpc.linearization_point(x0, p)
    return x0, xbar, ubar, p


def test_per_stage_and_per_component_values_reach_the_qp():
    pb = double_integrator(constraints=())
    mpc = LinearizedMPC(pb, LayerConfig(solver="daqp"))
    x0 = torch.zeros(2, 2, dtype=F64)
    target = torch.arange(8, dtype=F64).view(1, 8, 1).expand(2, 8, 1)
    theta = {"W_pos": torch.tensor([1.0, 2.0], dtype=F64), "target": target}
    qp = mpc.condense(*_cold(mpc, x0, theta, {"acc_prev": torch.zeros(2, 1, dtype=F64)}))
    # g = 2 M'W(z - ref): with z = 0 along zero input (x0 = 0), g's pos part is -2 W G' target
    G = qp.G[:, 1:, 0, :]  # (B, N, n_u)
    want = -2.0 * theta["W_pos"].view(2, 1) * (G.transpose(1, 2) @ target).squeeze(-1)
    torch.testing.assert_close(qp.g, want, rtol=1e-12, atol=1e-12)
    # per-component input weights (0.2, 1.0) on (acc, push) and the jerk term
    diag = torch.diagonal(qp.H[0])
    pos_part = torch.diagonal(2 * G[0].T @ G[0] + 2 * 0.1 * qp.G[0, 1:, 1].T @ qp.G[0, 1:, 1])
    extra = diag - pos_part
    assert float(extra[1]) == pytest.approx(2 * 1.0, rel=1e-10)  # push_0
    assert float(extra[0]) == pytest.approx(2 * (0.2 + 0.5 + 0.5), rel=1e-10)  # acc_0


def test_parametrization_changes_kinds_and_checks_names():
    pb = double_integrator()
    mpc = LinearizedMPC(
        pb,
        parametrization=Parametrization(
            learnable=("drag",), runtime=("acc_prev",), fixed={"target": 0.5}
        ),
    )
    assert mpc.parametrization.learnable == ("drag",)
    assert mpc.parametrization.theta_size == 1
    with pytest.raises(UnknownOptionError, match="'nope'.*expected one of.*W_pos"):
        LinearizedMPC(pb, parametrization=Parametrization(learnable=("nope",)))
    with pytest.raises(InvalidInputError, match="both learnable and fixed"):
        Parametrization(learnable=("drag",), fixed={"drag": 1.0})
    with pytest.raises(InvalidInputError, match="tuple of names"):
        Parametrization(learnable="drag")
    # the dynamics parameter is differentiated
    drag = torch.tensor([0.2], dtype=F64, requires_grad=True)
    res = mpc(
        torch.tensor([[0.0, 1.0]], dtype=F64),
        {"drag": drag},
        {"acc_prev": torch.zeros(1, 1, dtype=F64)},
    )
    (gd,) = torch.autograd.grad(res.x[:, -1, 0].sum(), drag)
    assert torch.isfinite(gd).all() and float(gd.abs()) > 0


def test_theta_as_one_tensor_in_declared_order():
    pb = double_integrator(constraints=())
    mpc = LinearizedMPC(pb, LayerConfig(solver="daqp"))
    target = torch.linspace(0, 1, 8, dtype=F64)
    flat = torch.cat((torch.tensor([2.0], dtype=F64), target)).view(1, 9)
    run = {"acc_prev": torch.zeros(1, 1, dtype=F64)}
    a = mpc(torch.zeros(1, 2, dtype=F64), flat, run)
    mpc.reset()
    b = mpc(torch.zeros(1, 2, dtype=F64), {"W_pos": 2.0, "target": target.view(8, 1)}, run)
    torch.testing.assert_close(a.u, b.u, rtol=0, atol=1e-12)
    # the same values and shapes, and the gradient through the views of the one tensor
    pz = mpc.parametrization
    pa = pz.resolve(flat, 1, run)
    pb_ = pz.resolve({"W_pos": 2.0, "target": target.view(8, 1)}, 1, run)
    for name in pb_:
        assert pa[name].shape == pb_[name].shape, name
        torch.testing.assert_close(pa[name], pb_[name], rtol=0, atol=0)
    leaf = flat.clone().requires_grad_(True)
    w_pos, tgt = torch.tensor([2.0], dtype=F64, requires_grad=True), target.clone().view(8, 1)
    tgt.requires_grad_(True)
    (ga,) = torch.autograd.grad(mpc(torch.zeros(1, 2, dtype=F64), leaf, run).u.sum(), leaf)
    gb = torch.autograd.grad(
        mpc(torch.zeros(1, 2, dtype=F64), {"W_pos": w_pos, "target": tgt}, run).u.sum(),
        (w_pos, tgt),
    )
    torch.testing.assert_close(ga, torch.cat([g.reshape(1, -1) for g in gb], dim=1))
    assert float(ga.abs().sum()) > 0
    with pytest.raises(InvalidInputError, match=r"\(batch=1, 9\)"):
        mpc(torch.zeros(1, 2, dtype=F64), torch.zeros(1, 3, dtype=F64), run)
    with pytest.raises(InvalidInputError, match="missing runtime"):
        mpc(torch.zeros(1, 2, dtype=F64), flat)
    with pytest.raises(InvalidInputError, match=r"x0 must have shape \(\.\.\., 2\)"):
        mpc(torch.zeros(1, 3, dtype=F64), flat, run)


def test_soft_group_reports_slack_and_is_exact_when_feasible():
    hard = double_integrator(
        constraints=(
            Box("acc", inputs=("acc", "push"), lower=-1.0, upper=1.0),
            Box("posbox", states=("pos",), lower=-0.2, upper=0.3, stages=slice(1, None)),
        )
    )
    soft = double_integrator(
        constraints=(
            Box("acc", inputs=("acc", "push"), lower=-1.0, upper=1.0),
            Box(
                "posbox",
                states=("pos",),
                lower=-0.2,
                upper=0.3,
                stages=slice(1, None),
                soft=Soft(l1=1e3, l2=10.0),
            ),
        )
    )
    run = {"acc_prev": torch.zeros(1, 1, dtype=F64)}
    theta = {"W_pos": 1.0, "target": torch.zeros(8, 1, dtype=F64)}
    inside = torch.tensor([[0.0, 0.0]], dtype=F64)
    r_h = LinearizedMPC(hard, LayerConfig(solver="daqp"))(inside, theta, run)
    r_s = LinearizedMPC(soft, LayerConfig(solver="daqp"))(inside, theta, run)
    torch.testing.assert_close(r_s.u, r_h.u, rtol=0, atol=1e-9)
    assert r_s.info.slacks["posbox"].abs().max() < 1e-10
    fast = torch.tensor([[0.25, 1.5]], dtype=F64)  # cannot stop before pos = 0.3
    with pytest.raises(InfeasibleError, match="posbox"):
        LinearizedMPC(hard, LayerConfig(solver="daqp"))(fast, theta, run)
    r = LinearizedMPC(soft, LayerConfig(solver="daqp"))(fast, theta, run)
    assert r.info.status == ["solved"]
    assert r.info.slacks["posbox"].shape == (1, 8, 1)
    assert r.info.slacks["posbox"].max() > 1e-3
    viol = (r.x[0, 1:, 0] - 0.3).clamp(min=0)
    torch.testing.assert_close(r.info.slacks["posbox"][0, :, 0], viol, rtol=0, atol=1e-8)


@pytest.mark.parametrize(
    ("kwargs", "exc", "words"),
    [
        ({"cost": ()}, InvalidInputError, ["at least one cost term"]),
        ({"cost": (LSQ("x", states=("nope",)),)}, InvalidInputError, ["unknown state", "'nope'"]),
        (
            {"cost": (LSQ("x", states=("pos",), weight="W_missing"),)},
            InvalidInputError,
            ["undeclared parameter", "'W_missing'"],
        ),
        (
            {"constraints": (Box("b", states=("pos",), upper=1.0),)},
            InvalidInputError,
            ["stage 0", "start its stages at 1"],
        ),
        (
            {"constraints": (Box("b", states=("pos",), upper=1.0, stages=slice(20, None)),)},
            InvalidInputError,
            ["reach stage 20", "outside 0..8", "not clipped"],
        ),
        (
            {
                "constraints": (
                    Box("b", inputs=("acc",), upper=1.0),
                    Box("b", inputs=("acc",), lower=0.0),
                )
            },
            InvalidInputError,
            ["distinct names"],
        ),
        (
            {
                "constraints": (
                    LinearRows("m", Cx=[[1.0, 2.0, 3.0]], upper=1.0, stages=slice(1, None)),
                )
            },
            InvalidInputError,
            ["Cx needs 2 columns"],
        ),
    ],
)
def test_bad_declarations_raise(kwargs, exc, words):
    with pytest.raises(exc) as info:
        double_integrator(**kwargs)
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_bad_pieces_raise():
    with pytest.raises(InvalidInputError, match="neither a lower nor an upper"):
        Box("b", states=("pos",))
    with pytest.raises(InvalidInputError, match="rate=True applies to inputs only"):
        LSQ("r", states=("pos",), rate=True)
    with pytest.raises(InvalidInputError, match="ode= .* or step="):
        Dynamics(("a",), ("b",))
    with pytest.raises(InvalidInputError, match="tuple of names"):
        LSQ("r", states="pos")
    with pytest.raises(InvalidInputError, match="does not fit the declared shape"):
        Parameter("w", default=[1.0, 2.0], shape=(3,))
    with pytest.raises(InvalidInputError, match="NLP layer needs them"):
        Dynamics(("a",), ("b",), step=lambda x, u, p: x).symbolic_step(None, None, None, None)


def test_linear_rows_equal_the_same_box():
    a = double_integrator(
        constraints=(Box("b", states=("pos",), upper=0.4, stages=slice(1, None)),)
    )
    b = double_integrator(
        constraints=(LinearRows("b", Cx=np.array([[1.0, 0.0]]), upper=0.4, stages=slice(1, None)),)
    )
    run = {"acc_prev": torch.zeros(2, 1, dtype=F64)}
    x0 = torch.tensor([[0.0, 0.5], [0.3, 0.0]], dtype=F64)
    theta = {"W_pos": 1.0, "target": torch.ones(8, 1, dtype=F64)}
    ra = LinearizedMPC(a, LayerConfig(solver="daqp"))(x0, theta, run)
    rb = LinearizedMPC(b, LayerConfig(solver="daqp"))(x0, theta, run)
    assert ra.info.active["b"].any()
    torch.testing.assert_close(ra.u, rb.u, rtol=0, atol=1e-12)


def test_rate_term_previous_enters_stage_zero_wherever_it_is_listed():
    def g_of(stages):
        cost = (
            LSQ("effort", inputs=("acc", "push"), weight=0.1),
            LSQ("jerk", inputs=("acc",), weight=1.0, rate=True, previous="acc_prev", stages=stages),
        )
        mpc = LinearizedMPC(
            double_integrator(cost=cost, constraints=()), LayerConfig(solver="daqp")
        )
        theta = {"W_pos": 1.0, "target": torch.zeros(8, 1, dtype=F64)}
        run = {"acc_prev": torch.tensor([[5.0]], dtype=F64)}
        return mpc.condense(*_cold(mpc, torch.zeros(1, 2, dtype=F64), theta, run)).g[0]

    torch.testing.assert_close(g_of([2, 1, 0]), g_of([0, 1, 2]), rtol=0, atol=1e-12)
    assert float(g_of([0, 1, 2])[0]) == pytest.approx(-2 * 1.0 * 5.0)


def test_value_shapes_are_checked_with_the_owner_named():
    cost = (
        LSQ(
            "pos", states=("pos",), weight=np.array([1.0]), reference=(0.5,), stages=slice(1, None)
        ),
        LSQ("effort", inputs=("acc", "push"), weight=np.array([0.2, 1.0])),
    )
    pb = double_integrator(cost=cost, constraints=())
    mpc = LinearizedMPC(pb, LayerConfig(solver="daqp"))
    run = {"acc_prev": torch.zeros(1, 1, dtype=F64)}
    theta = {"W_pos": 1.0, "target": torch.zeros(8, 1, dtype=F64)}
    assert mpc(torch.zeros(1, 2, dtype=F64), theta, run).info.status == ["solved"]
    bad = (LSQ("effort", inputs=("acc", "push"), weight=np.array([0.2, 1.0, 3.0])),)
    mpc = LinearizedMPC(double_integrator(cost=bad, constraints=()), LayerConfig(solver="daqp"))
    with pytest.raises(InvalidInputError, match="'effort': weight.*does not broadcast"):
        mpc(torch.zeros(1, 2, dtype=F64), theta, run)


def test_rate_term_declarations_are_checked():
    with pytest.raises(InvalidInputError, match="stage 0 alone needs previous="):
        double_integrator(cost=(LSQ("j", inputs=("acc",), rate=True, stages=0),))
    with pytest.raises(InvalidInputError, match="one per selected input"):
        double_integrator(cost=(LSQ("j", inputs=("acc", "push"), rate=True, previous="acc_prev"),))
