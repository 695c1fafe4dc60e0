"""CasADi-evaluated Jacobians of a declared model (:mod:`lmpcil.mpc.native`), with the layer
alone: the same numbers as :func:`torch.func.jacfwd`, the same answers, torch.func wherever a
call needs autograd through the Jacobians. The kinematic car's (a road's curvature table, a
nonlinear row): ``tests/problems/test_native_jacobians.py``."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("casadi")

from conftest import F64

from lmpcil.mpc import (  # noqa: E402
    LSQ,
    Box,
    Dynamics,
    LayerConfig,
    LinearizedMPC,
    MPCProblem,
    Nonlinear,
    Parameter,
)
from lmpcil.mpc.linearize import constraint_jacobians, dynamics_jacobians  # noqa: E402


def _problem():
    def ode(x, u, p, mx):
        th, om = mx.unstack(x)
        (tau,) = mx.unstack(u)
        return mx.stack([om, -p["g"] * mx.sin(th) - 0.2 * om + tau])

    return MPCProblem(
        dynamics=Dynamics(states=("th", "om"), inputs=("tau",), ode=ode, dt=0.1, substeps=2),
        horizon=12,
        cost=(
            LSQ("angle", states=("th",), weight="W", stages=slice(1, None)),
            LSQ("torque", inputs=("tau",), weight=0.1),
        ),
        constraints=(
            Box("limit", inputs=("tau",), lower=-1.0, upper=1.0),
            Nonlinear(
                "energy",
                h=lambda x, u, p, mx: mx.stack([mx.unstack(x)[1] ** 2 - mx.cos(mx.unstack(x)[0])]),
                rows=1,
                upper=2.0,
                stages=slice(1, None),
                uses_inputs=False,
            ),
        ),
        parameters=(Parameter("W", 1.0, kind="learnable"), Parameter("g", 2.0)),
    )


def test_native_equals_torch_func_and_reads_only_the_models_parameters():
    mpc = LinearizedMPC(_problem(), LayerConfig(jacobians="casadi"))
    native = mpc.compiled.native
    assert native.names == ["g"]  # the learnable cost weight is not read by the model
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(3, 12, 2, generator=gen, dtype=F64)
    u = torch.randn(3, 12, 1, generator=gen, dtype=F64)
    p = mpc.parametrization.resolve(torch.ones(3, 1, dtype=F64, requires_grad=True), 3)
    dyn = mpc.problem.dynamics
    for got, ref in zip(native.dynamics(x, u, p), dynamics_jacobians(dyn, x, u, p), strict=True):
        assert float((got - ref.detach()).abs().max()) < 1e-13
    con = mpc.problem.constraints[-1]
    for got, ref in zip(
        native.constraint(con, x, u, p), constraint_jacobians(con, x, u, p), strict=True
    ):
        assert float((got - ref.detach()).abs().max()) < 1e-13
    step = native.step(x[:, 0], u[:, 0], p)
    assert float((step - dyn(x[:, 0], u[:, 0], p)).abs().max()) < 1e-14


def test_answers_and_gradients_do_not_depend_on_the_jacobians():
    x0 = torch.tensor([[1.0, 0.0], [0.3, -0.4], [2.0, 1.0]], dtype=F64)
    res = {}
    for jac in ("auto", "torch"):
        mpc = LinearizedMPC(_problem(), LayerConfig(jacobians=jac))
        w = torch.tensor([[1.0], [2.0], [0.5]], dtype=F64, requires_grad=True)
        r = mpc(x0, w)
        (g,) = torch.autograd.grad(r.u.pow(2).sum(), w)
        res[jac] = (r.u.detach(), g)
    assert float((res["auto"][0] - res["torch"][0]).abs().max()) < 1e-12
    assert torch.allclose(res["auto"][1], res["torch"][1], rtol=1e-10, atol=1e-12)


def test_batches_of_any_size_share_a_few_mapped_functions():
    """Sizes 1..40 (as SQP's shrinking subsets give) are served by mapped functions of 8, 16,
    32, 64 points per call site, with the same numbers as torch.func at each size."""
    from lmpcil.mpc.native import map_size

    assert [map_size(c) for c in (1, 8, 9, 16, 17, 240, 241)] == [8, 8, 16, 16, 32, 256, 256]
    mpc = LinearizedMPC(_problem(), LayerConfig(jacobians="casadi"))
    native = mpc.compiled.native
    dyn = mpc.problem.dynamics
    gen = torch.Generator().manual_seed(3)
    for batch in (1, 2, 3, 5):
        x = torch.randn(batch, 12, 2, generator=gen, dtype=F64)
        u = torch.randn(batch, 12, 1, generator=gen, dtype=F64)
        p = mpc.parametrization.resolve(torch.ones(batch, 1, dtype=F64), batch)
        got, ref = native.dynamics(x, u, p), dynamics_jacobians(dyn, x, u, p)
        for a, b in zip(got, ref, strict=True):
            assert a.shape == b.shape and float((a - b).abs().max()) < 1e-13
    assert sorted(size for key, size in native._mapped if key == "dynamics") == [16, 32, 64]
