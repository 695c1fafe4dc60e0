"""A batch of 0 on every path of the generic layer, and the horizon's checks.

A call with ``x0`` of shape ``(0, nx)`` has nothing to solve: it returns answers and reports
of the shapes and types a batch of ``B`` gets, with ``B = 0``, and a backward pass through them
gives empty gradients (RTI and SQP, ``grad="qp"`` and ``grad="map"``, every forward solver,
the OSQP and cvxpylayers backward passes, and the NLP layer where CasADi is installed).
Imports nothing outside :mod:`lmpcil.mpc` (the isolation test runs this file).
"""

from __future__ import annotations

import re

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
    Parameter,
    WarmStart,
)
from lmpcil.mpc.errors import InvalidInputError

N = 6


def _ode(x, u, p, mx):
    pos, vel = mx.unstack(x)
    (acc,) = mx.unstack(u)
    return mx.stack([vel, acc - p["drag"] * vel])


def _dynamics() -> Dynamics:
    return Dynamics(("pos", "vel"), ("acc",), ode=_ode, dt=0.2)


def double_integrator(horizon=N) -> MPCProblem:
    """Tracks a learnable target under an input box and a state row (one of them soft-free)."""
    return MPCProblem(
        dynamics=_dynamics(),
        horizon=horizon,
        cost=(
            LSQ("pos", states=("pos",), weight="W_pos", reference="target", stages=slice(1, None)),
            LSQ("effort", inputs=("acc",), weight=0.1),
        ),
        constraints=(
            Box("acc", inputs=("acc",), lower=-1.0, upper=1.0),
            LinearRows("mix", Cx=[[1.0, 0.5]], upper=1.5, stages=slice(1, None)),
        ),
        parameters=(
            Parameter("W_pos", 1.0, kind="learnable"),
            Parameter("target", 1.0, kind="learnable"),
            Parameter("drag", 0.1),
        ),
    )


def _call(mpc, batch: int):
    x0 = torch.full((batch, 2), 0.1, dtype=F64, requires_grad=True)
    theta = {
        "W_pos": torch.ones(batch, dtype=F64, requires_grad=True),
        "target": torch.full((batch,), 0.8, dtype=F64, requires_grad=True),
    }
    res = mpc(x0, theta)
    (res.u.sum() + res.x.sum() + res.u0.sum()).backward()
    return res, x0, theta


def _layout(value):
    """What a report's field looks like apart from its batch size."""
    if isinstance(value, torch.Tensor):
        return ("tensor", tuple(value.shape[1:]), value.dtype)
    if isinstance(value, dict):
        return {k: _layout(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return tuple(_layout(v) for v in value)
    return type(value).__name__


def _check_empty(res, x0, theta, like) -> None:
    assert res.u.shape == (0, N, 1) and res.x.shape == (0, N + 1, 2) and res.u0.shape == (0, 1)
    assert x0.grad is not None and x0.grad.shape == (0, 2)
    for name in ("W_pos", "target"):
        assert theta[name].grad is not None and theta[name].grad.shape == (0,)
    empty, full = vars(res.info), vars(like.info)
    assert set(empty) == set(full)
    for key in full:
        assert _layout(empty[key]) == _layout(full[key]), key
    assert res.info.status == [] and res.info.sqp_status == []
    assert res.info.active_acc.shape == (0, N)
    assert res.warm is not None and res.warm.u.shape == (0, N, 1)
    assert res.warm.x is not None and res.warm.x.shape == (0, N + 1, 2)


CONFIGS = {
    "rti-qp": {},
    "sqp-qp": {"sqp_iters": 5},
    "rti-map": {"grad": "map"},
    "sqp-map": {"grad": "map", "sqp_iters": 5},
    "osqp-solver": {"solver": "osqp"},
    "torch-solver": {"solver": "torch"},
    "osqp-adjoint": {"diff": "osqp"},
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_batch_zero_forward_and_backward(name):
    mpc = LinearizedMPC(double_integrator(), LayerConfig(**CONFIGS[name]))
    one, _, _ = _call(mpc, 1)
    res, x0, theta = _call(mpc, 0)
    _check_empty(res, x0, theta, one)
    # along a closed loop: the empty answer is a valid start for the next empty call
    again = mpc(
        torch.zeros(0, 2, dtype=F64), {"W_pos": torch.ones(0), "target": torch.ones(0)}, warm=res
    )
    assert again.u.shape == (0, N, 1)


def test_batch_zero_with_cvxpylayers_backward():
    pytest.importorskip("cvxpylayers")
    mpc = LinearizedMPC(double_integrator(), LayerConfig(diff="cvxpylayers"))
    res, x0, theta = _call(mpc, 0)
    assert res.u.shape == (0, N, 1) and x0.grad.shape == (0, 2)
    assert theta["target"].grad.shape == (0,)


def test_batch_zero_theta_as_one_tensor_and_a_wrong_warm_start():
    mpc = LinearizedMPC(double_integrator())
    theta = torch.zeros(0, 2, dtype=F64, requires_grad=True)
    res = mpc(torch.zeros(0, 2, dtype=F64), theta)
    res.u.sum().backward()
    assert res.u.shape == (0, N, 1) and theta.grad.shape == (0, 2)
    with pytest.raises(InvalidInputError, match=r"warm start has inputs of shape \(1, 6, 1\)"):
        mpc(torch.zeros(0, 2, dtype=F64), theta, warm=WarmStart.from_inputs(torch.zeros(1, N, 1)))


def test_nlp_layer_batch_zero():
    pytest.importorskip("casadi")
    from lmpcil.mpc import NLPMPC

    mpc = NLPMPC(double_integrator())
    one, _, _ = _call(mpc, 1)
    res, x0, theta = _call(mpc, 0)
    assert res.u.shape == (0, N, 1) and res.x.shape == (0, N + 1, 2)
    assert x0.grad.shape == (0, 2) and theta["W_pos"].grad.shape == (0,)
    empty, full = vars(res.info), vars(one.info)
    for key in full:
        assert _layout(empty[key]) == _layout(full[key]), key


@pytest.mark.parametrize(
    ("horizon", "shown"),
    [
        (2.5, "2.5 (float)"),
        (True, "True (bool)"),
        (2.0, "2.0 (float)"),
        ("3", "'3' (str)"),
        (0, "0"),
        (-4, "-4"),
    ],
)
def test_horizon_must_be_an_integer_of_at_least_one(horizon, shown):
    with pytest.raises(
        InvalidInputError, match=r"horizon must be an integer >= 1 .*got " + re.escape(shown)
    ):
        MPCProblem(dynamics=_dynamics(), horizon=horizon, cost=(LSQ("e", inputs=("acc",)),))


def test_horizon_of_one_and_numpy_integers_are_accepted():
    pb = double_integrator(horizon=np.int64(1))
    assert pb.horizon == 1 and type(pb.horizon) is int
    res = LinearizedMPC(pb)(torch.tensor([[0.5, 0.0]], dtype=F64), {"W_pos": 1.0, "target": 0.8})
    assert res.u.shape == (1, 1, 1) and res.info.status == ["solved"]
