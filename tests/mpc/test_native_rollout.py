"""A declared model's cold-start rollout in one native call
(:meth:`~lmpcil.mpc.native.NativeJacobians.rollout`: CasADi's ``mapaccum`` of the RK4 step):
the numbers of one native step per stage (bit for bit) and of the torch model (to round-off),
in the virtual machine and compiled; the layer's linearization point takes it; where autograd
is needed, or there is nothing to roll, it gives way to the step-by-step rollout."""

from __future__ import annotations

import pytest
import torch
from conftest import F64

import lmpcil.mpc.native as native_module
from lmpcil.mpc import LSQ, Box, Dynamics, LayerConfig, LinearizedMPC, MPCProblem, Parameter
from lmpcil.mpc.linearize import rollout

pytest.importorskip("casadi")


def _ode(x, u, p, mx):
    px, py, th, v = mx.unstack(x)
    a, om = mx.unstack(u)
    return mx.stack([v * mx.cos(th), v * mx.sin(th), om, a - p["drag"] * v * v])


def _problem(name: str = "rollout_car", horizon: int = 9) -> MPCProblem:
    return MPCProblem(
        name=name,
        dynamics=Dynamics(
            states=("px", "py", "th", "v"), inputs=("a", "om"), ode=_ode, dt=0.1, substeps=2
        ),
        horizon=horizon,
        cost=(
            LSQ("lateral", states=("py",), weight=1.0, stages=slice(1, None)),
            LSQ("effort", inputs=("a", "om"), weight=0.1),
        ),
        constraints=(Box("yaw", inputs=("om",), lower=-1.0, upper=1.0),),
        parameters=(Parameter("drag", 0.05, kind="runtime"),),
    )


class _StepOnly:
    """The native functions without the one-call rollout: the step-by-step loop."""

    def __init__(self, native):
        self.step = native.step

    def rollout(self, *args):
        return None


def _case(batch: int, steps: int, requires_grad: bool = False):
    gen = torch.Generator().manual_seed(batch + steps)
    x0 = torch.randn(batch, 4, generator=gen, dtype=F64)
    x0[:, 3] = 2.0 + x0[:, 3].abs()
    u = 0.3 * torch.randn(batch, steps, 2, generator=gen, dtype=F64)
    drag = (0.05 + 0.02 * torch.rand(batch, generator=gen, dtype=F64)).requires_grad_(requires_grad)
    return x0, u, {"drag": drag}


@pytest.mark.parametrize("jacobians", ["casadi", "compiled"])
def test_one_call_gives_the_step_by_steps_numbers(jacobians, tmp_path, monkeypatch):
    if jacobians == "compiled":
        if native_module.c_compiler() is None:
            pytest.skip("no C compiler")
        monkeypatch.setenv("LMPCIL_CACHE_DIR", str(tmp_path / "cache"))
    mpc = LinearizedMPC(_problem(), LayerConfig(jacobians=jacobians))
    native = mpc.compiled.native
    assert 8 in native._rollouts  # the cold start's N - 1 steps, built with the layer
    dyn = mpc.problem.dynamics
    for batch, steps in ((1, 8), (5, 8), (17, 3)):  # another length is built when asked
        x0, u, p = _case(batch, steps)
        whole = native.rollout(x0, u, p)
        assert whole is not None and whole.shape == (batch, steps, 4)
        got = rollout(dyn, x0, u, p, native)
        by_step = rollout(dyn, x0, u, p, _StepOnly(native))
        by_torch = rollout(dyn, x0, u, p)
        assert torch.equal(got, by_step)
        assert torch.equal(got[:, 1:], whole) and torch.equal(got[:, 0], x0)
        torch.testing.assert_close(got, by_torch, rtol=0, atol=1e-12)
    assert 3 in native._rollouts


def test_autograd_or_nothing_to_roll_gives_way():
    mpc = LinearizedMPC(_problem("rollout_grad"), LayerConfig(jacobians="casadi"))
    native, dyn = mpc.compiled.native, mpc.problem.dynamics
    x0, u, p = _case(3, 8, requires_grad=True)
    assert native.rollout(x0, u, p) is None  # the drag takes a gradient: torch's rollout
    xs = rollout(dyn, x0, u, p, native)
    (g,) = torch.autograd.grad(xs[:, -1, 3].sum(), p["drag"])
    assert bool((g != 0).all())
    x0, u, p = _case(3, 0)
    assert native.rollout(x0, u, p) is None
    assert rollout(dyn, x0, u, p, native).shape == (3, 1, 4)


def test_the_layers_cold_start_is_one_call(monkeypatch):
    mpc = LinearizedMPC(_problem("rollout_layer"), LayerConfig(jacobians="casadi"))
    native = mpc.compiled.native
    calls = {"rollout": 0, "step": 0}
    for name in calls:
        inner = getattr(native, name)

        def counted(*args, _inner=inner, _name=name):
            calls[_name] += 1
            return _inner(*args)

        monkeypatch.setattr(native, name, counted)
    x0, _, p = _case(4, 8)
    res = mpc(x0, runtime=p)
    assert calls == {"rollout": 1, "step": 0}
    monkeypatch.setattr(native, "rollout", lambda *a: None)
    ref = mpc(x0, runtime=p)
    assert calls["step"] == 8
    torch.testing.assert_close(res.u, ref.u, rtol=0, atol=1e-13)
