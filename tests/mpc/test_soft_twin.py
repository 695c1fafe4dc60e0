"""A soft problem's cold call, solved hard rows first (``LinearizedMPC._solve_by_twin``).

The twin is the QP without slack columns, every soft row held hard. Where it is solved and
every soft row's multiplier is at most ``l1``, the soft answer is the twin's with every slack at
zero (the exact penalty), and the soft QP is never built; elsewhere (a start the rows cannot
hold, or a multiplier above ``l1``: a slack that pays) the soft QP is built for those elements
alone. Checked on a declared double integrator with a soft position limit: which elements take
which path, answers and gradients (in ``x0`` and a learnable reference) equal to the soft QP
solved whole (``warm_active_set=False``) to 1e-10, the gradient against central differences
where the limit is active, and that a batch the twin answers never builds the soft QP.
"""

from __future__ import annotations

import pytest
import torch
from _gradcheck import fd_gradient, gradient, rel_error
from conftest import F64

import lmpcil.mpc.layer as layer_module
from lmpcil.mpc import (
    LSQ,
    Box,
    Dynamics,
    LayerConfig,
    LinearizedMPC,
    MPCProblem,
    Parameter,
    Soft,
)

N = 12


def _cart(x, u, p, mx):
    _, v = mx.unstack(x)
    (a,) = mx.unstack(u)
    return mx.stack([v, a])


def cart(l1: float = 1e3, learnable_weights: bool = False) -> MPCProblem:
    """A double integrator tracking a learnable position ``target``, its position held below
    1 by a soft row (stages 1..N), its acceleration in [-2, 2] (hard). ``learnable_weights``:
    the tracking and effort weights learnable too (``w_track``, ``w_effort``)."""
    track, effort = ("w_track", "w_effort") if learnable_weights else (1.0, 0.01)
    extra = (
        (Parameter("w_track", 1.0, kind="learnable"), Parameter("w_effort", 0.01, kind="learnable"))
        if learnable_weights
        else ()
    )
    return MPCProblem(
        name="soft_cart",
        dynamics=Dynamics(states=("p", "v"), inputs=("a",), ode=_cart, dt=0.1),
        horizon=N,
        cost=(
            LSQ("track", states=("p",), weight=track, reference="target", stages=slice(1, None)),
            LSQ("effort", inputs=("a",), weight=effort),
        ),
        constraints=(
            Box("accel", inputs=("a",), lower=-2.0, upper=2.0),
            Box("wall", states=("p",), upper=1.0, stages=slice(1, None), soft=Soft(l1, 10.0)),
        ),
        parameters=(Parameter("target", 0.0, kind="learnable"), *extra),
    )


#: inside and far from the wall; aimed past it (the wall active); starting past it, moving
#: out (no input brings p_1 back below 1: the twin is infeasible)
X0 = torch.tensor([[0.0, 0.0], [0.2, 0.5], [1.3, 1.0]], dtype=F64)
TARGET = torch.tensor([[0.3], [3.0], [0.0]], dtype=F64)


def _loss(res):
    return res.u.sum(dim=(1, 2)) + 0.5 * res.x[..., 0].sum(-1)


def _pair(problem):
    first = LinearizedMPC(problem, LayerConfig())
    whole = LinearizedMPC(problem, LayerConfig(warm_active_set=False))
    return first, whole


@pytest.mark.parametrize("l1", [1e3, 0.05])
def test_the_twin_answers_where_the_penalty_is_exact(l1):
    first, whole = _pair(cart(l1))
    grad, res = gradient(first, _loss, X0, TARGET)
    ref_grad, ref = gradient(whole, _loss, X0, TARGET)
    assert ref.info.solved_by == ["solver"] * 3
    if l1 > 1.0:  # the wall's multiplier is far below l1: exact
        assert res.info.solved_by == ["hard_rows_first", "hard_rows_first", "solver"]
        assert res.info.active["wall"][1].any()  # the limit holds, its slack at zero
        assert res.info.slack[:2].abs().max() == 0.0
    else:  # a slack worth paying for where the wall is pushed
        assert res.info.solved_by == ["hard_rows_first", "solver", "solver"]
        assert res.info.slack[1].max() > 1e-3
    assert res.info.slack[2].max() > 0.1  # the start past the wall
    torch.testing.assert_close(res.u, ref.u, rtol=0, atol=1e-10)
    torch.testing.assert_close(res.info.slack, ref.info.slack, rtol=0, atol=1e-10)
    torch.testing.assert_close(grad, ref_grad, rtol=0, atol=1e-10)
    assert res.info.kkt_error.max() < 1e-9


def test_the_twins_gradient_matches_central_differences_at_the_wall():
    first, _ = _pair(cart())
    x0, target = X0[1:2], TARGET[1:2]
    grad, res = gradient(first, _loss, x0, target)
    assert res.info.solved_by == ["hard_rows_first"] and res.info.active["wall"].any()
    fd = fd_gradient(first, _loss, x0, target)
    assert rel_error(grad, fd) < 1e-6


def test_a_batch_the_twin_answers_never_builds_the_soft_qp(monkeypatch):
    first, whole = _pair(cart())

    def refuse(*args, **kwargs):
        raise AssertionError("the soft QP was built")

    monkeypatch.setattr(layer_module, "add_slacks", refuse)
    res = first(X0[:2], TARGET[:2])
    assert res.info.solved_by == ["hard_rows_first"] * 2
    # a warm call starts the twin from the twin's rows of the shifted active set: certified
    # there ("warm_active_set") or solved by the twin's solver, the soft QP still not built
    warm = first(X0[:2], TARGET[:2], warm=res.warm)
    assert "warm_active_set" in warm.info.solved_by
    assert set(warm.info.solved_by) <= {"warm_active_set", "hard_rows_first"}
    monkeypatch.undo()
    ref = whole(X0[:2], TARGET[:2])
    torch.testing.assert_close(res.u, ref.u, rtol=0, atol=1e-10)
    ref_warm = whole(X0[:2], TARGET[:2], warm=ref.warm)
    torch.testing.assert_close(warm.u, ref_warm.u, rtol=0, atol=1e-9)
    torch.testing.assert_close(warm.u, ref.u, rtol=0, atol=1e-9)


def test_the_exact_penalty_is_tested_to_round_off():
    """With ``l1`` just below the twin's largest soft multiplier the twin is not the soft
    answer (its slack pays, by a hair) and the soft QP is solved; just above, it is."""
    from lmpcil.mpc.qp import solve_batch

    probe = LinearizedMPC(cart(), LayerConfig())
    x0, target = X0[1:2], TARGET[1:2]
    xr, p = probe.resolve(x0, target)
    xbar, ubar = probe.linearization_point(xr, p, None)
    twin = probe.condense(xr, xbar, ubar, p, slacks=False)
    _, y, info = solve_batch(
        probe.backend, twin.H, twin.g, twin.C, twin.lower, twin.upper, LayerConfig().active_set
    )
    assert info.status == ["solved"]
    wall = probe.compiled.row_slices["wall"]  # (upper copies, lower copies)
    top = float(y[0, wall[0]].abs().max() + y[0, wall[1]].abs().max())
    assert top > 1.0  # the wall holds the plan back
    for factor, by in ((1.0 - 1e-7, "solver"), (1.0 + 1e-7, "hard_rows_first")):
        first, whole = _pair(cart(l1=top * factor))
        res, ref = first(x0, target), whole(x0, target)
        assert res.info.solved_by == [by], factor
        torch.testing.assert_close(res.u, ref.u, rtol=0, atol=1e-10)
