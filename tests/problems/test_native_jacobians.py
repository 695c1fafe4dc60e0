"""CasADi-evaluated Jacobians of declared models (:mod:`lmpcil.mpc.native`).

The same declared functions, evaluated on CasADi symbols and differentiated symbolically, give
the numbers of :func:`torch.func.jacfwd` to round-off; the layer's answers do not depend on
which computed them; calls that need autograd through the Jacobians use torch.func.
"""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("casadi")

from conftest import F64

from lmpcil.mpc import LSQ, Box, Dynamics, LayerConfig, LinearizedMPC, MPCProblem  # noqa: E402
from lmpcil.mpc.errors import InvalidInputError  # noqa: E402
from lmpcil.mpc.linearize import constraint_jacobians, dynamics_jacobians  # noqa: E402
from lmpcil.mpc.native import NativeJacobians  # noqa: E402
from lmpcil.problems.kinematic_car import kinematic_car_problem  # noqa: E402
from lmpcil.road import paper_track  # noqa: E402


@pytest.fixture(scope="module")
def car():
    return kinematic_car_problem(paper_track(), horizon=20)


def _points(batch=7, n=20):
    g = torch.Generator().manual_seed(0)
    scale = torch.tensor([300.0, 1.0, 0.1, 3.0, 0.05], dtype=F64)
    x = torch.randn(batch, n, 5, generator=g, dtype=F64) * scale
    x = x + torch.tensor([400.0, 0.0, 0.0, 12.0, 0.0], dtype=F64)
    u = 0.3 * torch.randn(batch, n, 2, generator=g, dtype=F64)
    return x, u


def _params(mpc, batch=7):
    rt = {
        "v_ref": torch.full((batch, 20, 1), 12.0, dtype=F64),
        "a_prev": torch.zeros(batch, 1, dtype=F64),
    }
    return mpc.parametrization.resolve(torch.ones(batch, 2, dtype=F64), batch, rt), rt


def test_native_jacobians_equal_torch_func(car):
    mpc = LinearizedMPC(car, LayerConfig(jacobians="casadi"))
    native = mpc.compiled.native
    # the cold start's rollout of N - 1 = 19 steps in one call: tests/mpc/test_native_rollout.py
    assert set(native.functions) == {"dynamics", "step", "row:comfort", "rollout:19"}
    assert native.names == []  # the model reads no parameter
    x, u = _points()
    p, _ = _params(mpc)
    for got, ref in zip(
        native.dynamics(x, u, p), dynamics_jacobians(car.dynamics, x, u, p), strict=True
    ):
        assert got.shape == ref.shape
        assert float((got - ref).abs().max()) <= 1e-12 * max(1.0, float(ref.abs().max()))
    comfort = car.constraints[-1]
    for got, ref in zip(
        native.constraint(comfort, x, u, p), constraint_jacobians(comfort, x, u, p), strict=True
    ):
        assert got.shape == ref.shape
        assert float((got - ref).abs().max()) <= 1e-12 * max(1.0, float(ref.abs().max()))


def test_layer_answers_do_not_depend_on_the_jacobians(car):
    fast = LinearizedMPC(car, LayerConfig(jacobians="auto"))
    slow = LinearizedMPC(car, LayerConfig(jacobians="torch"))
    assert fast.compiled.native is not None and slow.compiled.native is None
    x0 = torch.tensor([[300.0, 1.8, 0.04, 12.0, 0.0], [600.0, -0.5, 0.02, 16.0, 0.026]], dtype=F64)
    theta = torch.tensor([[2.0, 2.6], [1.0, -1.0]], dtype=F64)
    _, rt = _params(fast, 2)
    warm_a = warm_b = None
    with torch.no_grad():
        for _ in range(8):  # a short closed loop, warm started
            a = fast(x0, theta, rt, warm=warm_a)
            b = slow(x0, theta, rt, warm=warm_b)
            assert float((a.u - b.u).abs().max()) < 1e-12
            warm_a, warm_b = a, b
            p = fast.parametrization.resolve(theta, 2, rt)
            x0 = car.dynamics(x0, a.u0, p)
    assert a.info.active["comfort"].any() or a.info.active["lane"].any()


def test_autograd_calls_use_torch_func():
    """A learnable parameter inside the model needs d(A, B)/dtheta: torch.func, same answer."""

    def ode(x, u, p, mx):
        th, om = mx.unstack(x)
        (tau,) = mx.unstack(u)
        return mx.stack([om, -2.0 * mx.sin(th) - p["damping"] * om + tau])

    from lmpcil.mpc import Parameter

    problem = MPCProblem(
        dynamics=Dynamics(states=("th", "om"), inputs=("tau",), ode=ode, dt=0.1),
        horizon=10,
        cost=(LSQ("angle", states=("th",), weight=1.0), LSQ("torque", inputs=("tau",), weight=0.1)),
        constraints=(Box("limit", inputs=("tau",), lower=-1.0, upper=1.0),),
        parameters=(Parameter("damping", 0.2, kind="learnable"),),
    )
    mpc = LinearizedMPC(problem)
    native = mpc.compiled.native
    x = torch.zeros(2, 10, 2, dtype=F64)
    u = torch.zeros(2, 10, 1, dtype=F64)
    d = torch.full((2,), 0.3, dtype=F64, requires_grad=True)
    assert native.dynamics(x, u, {"damping": d}) is None  # autograd needed: no native answer
    assert native.dynamics(x, u, {"damping": d.detach()}) is not None
    x0 = torch.tensor([[1.0, 0.0], [0.2, 0.1]], dtype=F64)
    res = mpc(x0, {"damping": d})
    (g,) = torch.autograd.grad(res.u.sum(), d)
    ref = LinearizedMPC(problem, LayerConfig(jacobians="torch"))(x0, {"damping": d})
    (g_ref,) = torch.autograd.grad(ref.u.sum(), d)
    assert torch.allclose(g, g_ref, rtol=1e-10, atol=1e-12)


def test_jacobian_mode_errors():
    with pytest.raises(Exception, match="Jacobian mode"):
        LayerConfig(jacobians="numba")

    def step(x, u, p):
        return x + 0.1 * torch.cat((x[..., 1:], u), dim=-1)

    problem = MPCProblem(
        dynamics=Dynamics(states=("a", "b"), inputs=("c",), step=step),
        horizon=5,
        cost=(LSQ("a", states=("a",), weight=1.0), LSQ("c", inputs=("c",), weight=1.0)),
    )
    assert NativeJacobians.build(problem) is None  # a torch step: nothing CasADi can read
    assert LinearizedMPC(problem).compiled.native is None  # auto: torch.func
    with pytest.raises(InvalidInputError, match="jacobians='casadi'"):
        LinearizedMPC(problem, LayerConfig(jacobians="casadi"))


def test_without_casadi_auto_falls_back(monkeypatch, car):
    import lmpcil.mpc.native as native

    monkeypatch.setattr(native, "casadi_available", lambda: False)
    assert LinearizedMPC(car).compiled.native is None


def test_a_torch_step_is_the_model_even_with_an_ode():
    """Given step= and ode= (the ode serving the NLP), the layer solves the step: CasADi's RK4
    of the ode must not stand in for it."""

    def ode(x, u, p, mx):
        th, om = mx.unstack(x)
        (tau,) = mx.unstack(u)
        return mx.stack([om, -2.0 * mx.sin(th) + tau])

    def euler(x, u, p):
        return x + 0.1 * torch.stack((x[..., 1], -2.0 * torch.sin(x[..., 0]) + u[..., 0]), -1)

    problem = MPCProblem(
        dynamics=Dynamics(states=("th", "om"), inputs=("tau",), ode=ode, step=euler, dt=0.1),
        horizon=10,
        cost=(LSQ("th", states=("th",), weight=1.0), LSQ("tau", inputs=("tau",), weight=0.1)),
        constraints=(Box("limit", inputs=("tau",), lower=-1.0, upper=1.0),),
    )
    x0 = torch.tensor([[1.0, 0.0]], dtype=F64)
    cfg = {"sqp_iters": 5}
    a = LinearizedMPC(problem, LayerConfig(jacobians="auto", **cfg))
    b = LinearizedMPC(problem, LayerConfig(jacobians="torch", **cfg))
    with torch.no_grad():
        assert float((a(x0).u - b(x0).u).abs().max()) < 1e-12


def test_layers_with_native_functions_copy_and_pickle(car):
    """CasADi's buffers do not pickle or copy: the state is the declaration alone, and the
    functions are rebuilt from it (a layer whose model functions pickle pickles too)."""
    import copy

    mpc = LinearizedMPC(car)
    x0 = torch.tensor([[300.0, 0.5, 0.0, 12.0, 0.0]], dtype=F64)
    theta = torch.tensor([[1.0, 0.0]], dtype=F64)
    rt = {"v_ref": torch.full((1, 20, 1), 12.0, dtype=F64), "a_prev": torch.zeros(1, 1, dtype=F64)}
    with torch.no_grad():
        ref = mpc(x0, theta, rt).u
        twin = copy.deepcopy(mpc)
        assert twin.compiled.native is not None
        assert torch.equal(twin(x0, theta, rt).u, ref)
    assert set(mpc.compiled.native.__getstate__()) == {"problem", "compiled"}
    assert set(twin.compiled.native.functions) == set(mpc.compiled.native.functions)


def test_casadi_mode_names_why_it_cannot_be_used():
    def ode(x, u, p, mx):
        return torch.stack((x[..., 1], u[..., 0]), -1)  # torch-only: not the mx namespace

    problem = MPCProblem(
        dynamics=Dynamics(states=("a", "b"), inputs=("c",), ode=ode),
        horizon=5,
        cost=(LSQ("a", states=("a",), weight=1.0), LSQ("c", inputs=("c",), weight=1.0)),
    )
    assert LinearizedMPC(problem).compiled.native is None  # auto: torch.func
    with pytest.raises(InvalidInputError, match="cannot be evaluated on CasADi symbols"):
        LinearizedMPC(problem, LayerConfig(jacobians="casadi"))
