"""What a result says of itself, per element: the QP's status, whether the successive
linearization converged (and its last step), and elements that converged stop iterating while
the others go on."""

from __future__ import annotations

import pytest
import torch
from conftest import F64

from lmpcil.mpc import LSQ, Dynamics, LayerConfig, LinearizedMPC, MPCProblem


def cubic_problem() -> MPCProblem:
    """``x' = u - x^3``: the further from 0, the more linearizations SQP needs."""
    dyn = Dynamics(
        states=("x",),
        inputs=("u",),
        ode=lambda x, u, p, mx: mx.stack([mx.unstack(u)[0] - mx.unstack(x)[0] ** 3]),
        dt=0.1,
    )
    return MPCProblem(
        dynamics=dyn,
        horizon=10,
        cost=(LSQ("x", states=("x",), stages=slice(1, None)), LSQ("u", inputs=("u",), weight=0.1)),
    )


def test_sqp_status_per_element_and_converged_elements_stop():
    mpc = LinearizedMPC(cubic_problem(), LayerConfig(sqp_iters=3, sqp_tol=1e-10))
    x0 = torch.tensor([[0.0], [1.5], [0.3]], dtype=F64, requires_grad=True)
    res = mpc(x0)
    info = res.info
    assert info.status == ["solved"] * 3  # each QP is certified ...
    assert info.sqp_status == ["converged", "not_converged", "not_converged"]  # ... SQP is not
    assert info.sqp_converged.tolist() == [True, False, False]
    assert info.sqp_iterations_each.tolist() == [1, 3, 3] and info.sqp_iterations == 3
    assert float(info.sqp_step[0]) <= 1e-10 < float(info.sqp_step[1])
    # each element's answer is its own: the same as solving it alone
    for b in range(3):
        alone = mpc(x0[b : b + 1].detach())
        torch.testing.assert_close(res.u[b], alone.u[0], rtol=0, atol=1e-12)
        assert alone.info.sqp_status == [info.sqp_status[b]]
    # and gradients reach every element, converged early or not
    (g,) = torch.autograd.grad(res.u[:, 0, 0].sum(), x0)
    assert bool((g != 0).all())
    longer = LinearizedMPC(cubic_problem(), LayerConfig(sqp_iters=30, sqp_tol=1e-10))
    assert longer(x0.detach()).info.sqp_status == ["converged"] * 3


def test_rti_says_so():
    res = LinearizedMPC(cubic_problem())(torch.tensor([[0.0], [1.5]], dtype=F64))
    assert res.info.sqp_status == ["rti", "rti"]
    assert res.info.sqp_iterations_each.tolist() == [1, 1]
    assert res.info.sqp_converged.tolist() == [True, False]


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_errors_of_a_resolved_subset_name_the_calls_elements(solver):
    """From x0 = 3 the plan to x <= -5 needs a huge input; the next linearization there is
    wild and its QP ill-posed. Only the unconverged elements (1 and 2) are solved again, and
    the error says which elements of the call they are."""
    from lmpcil.mpc import Box, Parameter
    from lmpcil.mpc.errors import LmpcilError

    pb = cubic_problem()
    pb = MPCProblem(
        dynamics=pb.dynamics,
        horizon=pb.horizon,
        cost=pb.cost,
        constraints=(Box("cap", states=("x",), upper="cap", stages=slice(1, None)),),
        parameters=(Parameter("cap", 10.0, kind="runtime"),),
    )
    mpc = LinearizedMPC(pb, LayerConfig(solver=solver, sqp_iters=3, sqp_tol=1e-10))
    x0 = torch.tensor([[0.0], [0.5], [3.0]], dtype=F64)
    cap = torch.tensor([10.0, 10.0, -5.0], dtype=F64)
    with pytest.raises(LmpcilError) as err:
        mpc(x0, None, {"cap": cap})
    assert "element [1, 2][j] of the call" in " ".join(getattr(err.value, "__notes__", []))
