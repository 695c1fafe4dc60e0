"""The warm closed-loop step in NumPy (:func:`lmpcil.mpc.warm_step.warm_step`) against the
layer's general path (``LinearizedMPC._warm_step = False``), step by step along closed loops
of a declared problem (a double integrator with a wall on its position, an acceleration box,
a rate cost with a runtime previous input): the same plans, states, active sets, statuses,
reports and warm starts, to round-off; which calls it serves (warm, no gradient, RTI, hard
rows that gather states or inputs) and which it leaves to the general path (a gradient, SQP,
soft rows, no warm start, a shifted set the solver must correct, a warm start that is not
finite, a changed parameter); the paper's lane keeping: ``tests/problems/test_warm_step_lane.py``.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import pytest
import torch
from _warm_served import served as _served
from conftest import F64
from test_soft_twin import cart

from lmpcil.mpc import (
    LSQ,
    Box,
    Dynamics,
    LayerConfig,
    LinearizedMPC,
    MPCProblem,
    Parameter,
    of_parameters,
)
from lmpcil.mpc.errors import InvalidInputError

pytest.importorskip("numba")

N = 10


def _ode(x, u, p, mx):
    _, v = mx.unstack(x)
    (a,) = mx.unstack(u)
    return mx.stack([v, a - p["drag"] * v])


def problem() -> MPCProblem:
    return MPCProblem(
        name="warm_cart",
        dynamics=Dynamics(states=("p", "v"), inputs=("a",), ode=_ode, dt=0.1),
        horizon=N,
        cost=(
            LSQ("track", states=("p",), weight="w", reference="target", stages=slice(1, None)),
            LSQ("effort", inputs=("a",), weight=0.01),
            LSQ("rate", inputs=("a",), weight=0.1, rate=True, previous="a_prev"),
        ),
        constraints=(
            Box("accel", inputs=("a",), lower=-2.0, upper=2.0),
            Box("wall", states=("p",), upper=1.0, stages=slice(1, None)),
        ),
        parameters=(
            Parameter("target", 0.0, kind="learnable"),
            Parameter("w", 1.0, kind="learnable"),
            Parameter("drag", 0.1, kind="runtime"),
            Parameter("a_prev", 0.0, shape=(1,), kind="runtime"),
        ),
    )


def _loop(mpc, fast: bool, steps: int = 25, targets=None):
    """A closed loop on the model itself (the plan's first step), from a start aimed at the
    wall; each call's result."""
    mpc._warm_step = fast
    x = torch.tensor([[0.0, 0.0], [0.3, 0.8]], dtype=F64)
    theta = torch.tensor([[3.0, 1.0], [0.5, 2.0]], dtype=F64)
    a_prev = torch.zeros(2, 1, dtype=F64)
    warm, out = None, []
    with torch.no_grad():
        for k in range(steps):
            if targets is not None:
                theta = theta.clone()
                theta[:, 0] = targets[k]
            runtime = {"drag": torch.full((2,), 0.1, dtype=F64), "a_prev": a_prev}
            res = mpc(x, theta, runtime, warm=warm)
            out.append(res)
            x, a_prev, warm = res.x[:, 1], res.u0, res
    return out


def _assert_same(a, b):
    torch.testing.assert_close(a.u, b.u, rtol=0, atol=1e-12)
    torch.testing.assert_close(a.x, b.x, rtol=0, atol=1e-12)
    ia, ib = a.info, b.info
    assert ia.status == ib.status and ia.solved_by == ib.solved_by
    assert ia.sqp_status == ib.sqp_status and ia.sqp_iterations == ib.sqp_iterations
    for name in ib.active:
        assert torch.equal(ia.active[name], ib.active[name]), name
    assert torch.equal(ia.iterations, ib.iterations)
    assert torch.equal(ia.sqp_iterations_each, ib.sqp_iterations_each)
    assert torch.equal(ia.sqp_converged, ib.sqp_converged)
    torch.testing.assert_close(ia.kkt_error, ib.kkt_error, rtol=0, atol=1e-12)
    torch.testing.assert_close(ia.sqp_step, ib.sqp_step, rtol=0, atol=1e-12)
    torch.testing.assert_close(ia.slack, ib.slack, rtol=0, atol=0)
    for s, t in zip(ia.linearization, ib.linearization, strict=True):
        torch.testing.assert_close(s, t, rtol=0, atol=1e-12)
    for s, t in zip(a.warm.active, b.warm.active, strict=True):
        assert torch.equal(s, t)


def _one():
    """One element's ``(x0, theta, runtime)`` for ``problem()``."""
    runtime = {"drag": torch.full((1,), 0.1, dtype=F64), "a_prev": torch.zeros(1, 1, dtype=F64)}
    return torch.tensor([[0.0, 0.5]], dtype=F64), torch.tensor([[2.0, 1.0]], dtype=F64), runtime


def test_a_closed_loop_is_the_general_paths_step_by_step(monkeypatch):
    mpc = LinearizedMPC(problem(), LayerConfig())
    served = _served(monkeypatch)
    fast = _loop(mpc, True)
    assert served[0] is False and sum(served) >= 20  # the first call is cold
    slow = _loop(mpc, False)
    assert any(bool(r.info.active["wall"].any()) for r in slow)  # the wall is met
    assert any(bool(r.info.active["accel"].any()) for r in slow)
    for res, answered in zip(fast, served, strict=True):
        assert not answered or res.info.solved_by == ["warm_active_set"] * 2
    for a, b in zip(fast, slow, strict=True):
        _assert_same(a, b)


def test_parameters_that_take_a_gradient_under_no_grad(monkeypatch):
    """Under ``torch.no_grad()`` a policy's parameters keep ``requires_grad``: the step is
    served all the same, with the general path's answers."""
    mpc = LinearizedMPC(problem(), LayerConfig())
    x0 = torch.tensor([[0.0, 0.5]], dtype=F64, requires_grad=True)
    theta = {  # leaves of the call's shape: the layer's parameter values are these tensors
        "target": torch.tensor([2.0], dtype=F64, requires_grad=True),
        "w": torch.tensor([1.0], dtype=F64, requires_grad=True),
    }
    runtime = {"drag": torch.full((1,), 0.1, dtype=F64), "a_prev": torch.zeros(1, 1, dtype=F64)}
    served = _served(monkeypatch)
    with torch.no_grad():
        first = mpc(x0, theta, runtime)
        fast = mpc(x0, theta, runtime, warm=first)
        mpc._warm_step = False
        slow = mpc(x0, theta, runtime, warm=first)
    assert served == [False, True]
    _assert_same(fast, slow)


def test_a_changed_parameter_is_read_again(monkeypatch):
    """The values the QP takes from the parameters are kept between calls only while they
    are the same: a target that moves every step is followed as the general path does."""
    mpc = LinearizedMPC(problem(), LayerConfig())
    targets = torch.linspace(0.0, 2.5, 25, dtype=F64)
    served = _served(monkeypatch)
    fast = _loop(mpc, True, targets=targets)
    assert sum(served) >= 18
    slow = _loop(mpc, False, targets=targets)
    for a, b in zip(fast, slow, strict=True):
        _assert_same(a, b)


def test_what_it_leaves_to_the_general_path(monkeypatch):
    mpc = LinearizedMPC(problem(), LayerConfig())
    x0, theta, runtime = _one()
    with torch.no_grad():
        first = mpc(x0, theta, runtime)
    served = _served(monkeypatch)
    th = theta.clone().requires_grad_(True)
    res = mpc(x0, th, runtime, warm=first)  # a gradient is needed
    res.u.sum().backward()
    assert th.grad is not None and served == [False]
    with torch.no_grad():
        mpc(x0, theta, runtime, warm=first)  # the same call without one
    assert served == [False, True]
    for cfg in (LayerConfig(sqp_iters=3), LayerConfig(warm_active_set=False)):
        other = LinearizedMPC(problem(), cfg)
        with torch.no_grad():
            other(x0, theta, runtime, warm=first)
    soft = LinearizedMPC(cart(), LayerConfig())
    with torch.no_grad():
        r = soft(x0, theta[:, :1])
        soft(x0, theta[:, :1], warm=r)
    assert served == [False, True, False, False, False, False]


def test_a_warm_start_that_is_not_finite_is_refused_as_before():
    """A NaN in the part of the warm states the shift drops is still refused, by the general
    path's check (the warm step does not answer)."""
    mpc = LinearizedMPC(problem(), LayerConfig())
    x0, theta, runtime = _one()
    with torch.no_grad():
        warm = mpc(x0, theta, runtime).warm
        warm.x[0, 1, 0] = float("nan")
        with pytest.raises(InvalidInputError, match="warm start x"):
            mpc(x0, theta, runtime, warm=warm)


def test_a_set_the_polish_cannot_certify_goes_to_the_solver(monkeypatch):
    """A shifted active set far from the new one (the start moved across the wall) is not
    certified within ``warm_rounds``: the general path solves, as it would have."""
    mpc = LinearizedMPC(problem(), LayerConfig(warm_rounds=1))
    theta = torch.tensor([[3.0, 1.0]], dtype=F64)
    runtime = {"drag": torch.full((1,), 0.1, dtype=F64), "a_prev": torch.zeros(1, 1, dtype=F64)}
    with torch.no_grad():
        warm = mpc(torch.tensor([[0.2, 1.0]], dtype=F64), theta, runtime)
        assert warm.info.active["wall"].any()
        served = _served(monkeypatch)
        res = mpc(torch.tensor([[-2.0, -1.0]], dtype=F64), theta, runtime, warm=warm)
        mpc._warm_step = False
        ref = mpc(torch.tensor([[-2.0, -1.0]], dtype=F64), theta, runtime, warm=warm)
    assert served == [False] and res.info.solved_by == ["solver"]
    _assert_same(res, ref)


def _wall_problem(upper, weight=1.0, extra=()) -> MPCProblem:
    """``problem()`` with the wall's bound and the tracking weight as given."""
    return MPCProblem(
        name="warm_cart_wall",
        dynamics=Dynamics(states=("p", "v"), inputs=("a",), ode=_ode, dt=0.1),
        horizon=N,
        cost=(
            LSQ("track", states=("p",), weight=weight, reference="target", stages=slice(1, None)),
            LSQ("effort", inputs=("a",), weight=0.01),
        ),
        constraints=(
            Box("accel", inputs=("a",), lower=-2.0, upper=2.0),
            Box("wall", states=("p",), upper=upper, stages=slice(1, None)),
        ),
        parameters=(
            Parameter("target", 3.0, kind="learnable"),
            Parameter("drag", 0.1, kind="runtime"),
            *extra,
        ),
    )


def _pair(mpc, calls, monkeypatch):
    """Along a closed loop, each call's answer by the warm step and by the general path from
    the same warm start (``calls``: functions giving a step's ``(theta, runtime)``, run in
    order, each for three steps); asserts that the warm step served a call of every phase."""
    x = torch.tensor([[0.0, 0.0]], dtype=F64)
    out = []
    with torch.no_grad():
        warm = mpc(x, *calls[0]())
        x = warm.x[:, 1]
        served = _served(monkeypatch)
        for make in calls:
            for _ in range(3):
                args = make()
                mpc._warm_step = True
                fast = mpc(x, *args, warm=warm)
                mpc._warm_step = False
                out.append((fast, mpc(x, *args, warm=warm)))
                x, warm = fast.x[:, 1], fast
    assert all(any(served[k : k + 3]) for k in range(0, len(served), 3)), served
    return out


def test_what_may_change_between_calls_is_read_again(monkeypatch):
    """A bound declared as a function is evaluated at every call (it may read more than the
    parameters); a bound given by a runtime tensor that is changed in place after a call is
    read again (the kept values are copies)."""
    wall = {"at": 1.0}
    mpc = LinearizedMPC(_wall_problem(lambda p: wall["at"]), LayerConfig())
    theta = torch.tensor([[1.5]], dtype=F64)
    runtime = {"drag": torch.full((1,), 0.1, dtype=F64)}

    def moved():
        wall["at"] = 0.97
        return theta, runtime

    for fast, slow in _pair(mpc, [lambda: (theta, runtime), moved], monkeypatch):
        _assert_same(fast, slow)
    assert slow.info.active["wall"].any()  # at the moved wall
    assert float(slow.x[0, 1:, 0].max()) <= 0.97 + 1e-9
    par = Parameter("p_max", 1.0, kind="runtime")
    mpc = LinearizedMPC(_wall_problem("p_max", extra=(par,)), LayerConfig())
    a = {"drag": torch.full((1,), 0.1, dtype=F64), "p_max": torch.full((1,), 1.0, dtype=F64)}
    b = {k: v.clone() for k, v in a.items()}

    def changed():
        a["p_max"].fill_(0.97)  # the first call's tensor; the call itself passes b
        return theta, b

    pairs = _pair(mpc, [lambda: (theta, a), lambda: (theta, b), changed], monkeypatch)
    for fast, slow in pairs:
        _assert_same(fast, slow)
    assert pairs[-1][1].info.active["wall"].any()


def test_a_declared_value_holding_a_learnable_tensor_goes_to_the_general_path(monkeypatch):
    gain = torch.nn.Parameter(torch.tensor(1.5, dtype=F64))
    mpc = LinearizedMPC(_wall_problem(1.0, weight=lambda p: gain * torch.ones(1, 1)), LayerConfig())
    theta = torch.tensor([[3.0]], dtype=F64)
    runtime = {"drag": torch.full((1,), 0.1, dtype=F64)}
    x0 = torch.tensor([[0.2, 0.8]], dtype=F64)
    with torch.no_grad():
        warm = mpc(x0, theta, runtime)
    served = _served(monkeypatch)
    res = mpc(x0, theta, runtime, warm=warm)  # grad mode on: the weight takes a gradient
    (g,) = torch.autograd.grad(res.u.sum(), gain)
    assert served == [False] and bool(torch.isfinite(g))


def test_a_warm_start_of_arrays_is_refused_as_before():
    mpc = LinearizedMPC(problem(), LayerConfig())
    x0, theta, runtime = _one()
    with torch.no_grad():
        warm = mpc(x0, theta, runtime).warm
        warm = dataclasses.replace(warm, u=warm.u.numpy())
        with pytest.raises(InvalidInputError, match="warm start u must be a tensor"):
            mpc(x0, theta, runtime, warm=warm)


def test_a_bound_of_the_parameters_alone_is_kept_and_read_again_when_they_change(monkeypatch):
    """A bound marked :func:`of_parameters` is evaluated once while the parameters' values are
    the same (counted), again when a runtime value changes, and gives the general path's
    answers; a plain function is evaluated at every call (the test above)."""
    calls = []

    def upper(p):
        calls.append(1)
        return p["p_max"]

    par = Parameter("p_max", 1.0, kind="runtime")
    mpc = LinearizedMPC(_wall_problem(of_parameters(upper), extra=(par,)), LayerConfig())
    theta = torch.tensor([[1.5]], dtype=F64)
    same = {"drag": torch.full((1,), 0.1, dtype=F64), "p_max": torch.full((1,), 1.0, dtype=F64)}
    moved = {"drag": torch.full((1,), 0.1, dtype=F64), "p_max": torch.full((1,), 1.05, dtype=F64)}
    monkeypatch.setattr(LinearizedMPC, "_warm_step", True)
    x = torch.tensor([[0.0, 0.0]], dtype=F64)
    with torch.no_grad():
        warm = mpc(x, theta, same)
        for _ in range(20):  # at the wall: from here on the warm step serves every call
            warm = mpc(warm.x[:, 1], theta, same, warm=warm)
        served = _served(monkeypatch)
        before = len(calls)
        for _ in range(3):
            warm = mpc(warm.x[:, 1], theta, same, warm=warm)
        kept = len(calls) - before
        for _ in range(20):  # the wall moved: read again, then at the new wall
            warm = mpc(warm.x[:, 1], theta, moved, warm=warm)
        moved_reads = len(calls) - before
        for _ in range(3):
            warm = mpc(warm.x[:, 1], theta, moved, warm=warm)
    assert served[:3] == [True] * 3 and served[-3:] == [True] * 3
    assert kept == 0  # the same values: the kept bound
    assert moved_reads >= 1  # p_max changed: evaluated again
    assert len(calls) - before == moved_reads  # then kept again
    assert warm.info.active["wall"].any() and float(warm.x[0, 1:, 0].max()) <= 1.05 + 1e-9
    for fast, slow in _pair(mpc, [lambda: (theta, same), lambda: (theta, moved)], monkeypatch):
        _assert_same(fast, slow)


def test_of_parameters_needs_a_function():
    with pytest.raises(InvalidInputError, match="of_parameters needs a function"):
        of_parameters("p_max")
    f = of_parameters(lambda p: 2.0 * p["a"])
    assert of_parameters(f).fn is f.fn and f({"a": 1.5}) == 3.0
    assert "of_parameters(" in repr(f)


@pytest.mark.parametrize("status", [1, 2, 3])
def test_the_fused_kernels_other_answers_go_on_as_before(monkeypatch, status):
    """The fused kernel (``_kernels_jit.warm_qp``) made to say that its trace bound does not
    certify ``H`` (1) or that the model's step is not finite (3: the general path answers), or
    that its first polish round does not certify every element (2: the rounds go on in NumPy
    from its shifted set): along the closed loop, the general path's answers either way."""
    import lmpcil.mpc.warm_step as warm_module

    kernel = warm_module.kernels().warm_qp
    said = []

    def told(*args):
        out = kernel(*args)
        said.append(out[0])
        return (status if out[0] == 0 else out[0], *out[1:])

    fake = SimpleNamespace(**{**vars(warm_module.kernels()), "warm_qp": told})
    monkeypatch.setattr(warm_module, "kernels", lambda: fake)
    mpc = LinearizedMPC(problem(), LayerConfig())
    served = _served(monkeypatch)
    fast = _loop(mpc, fast=True)
    slow = _loop(LinearizedMPC(problem(), LayerConfig()), fast=False)
    for a, b in zip(fast, slow, strict=True):
        _assert_same(a, b)
    assert len(served) == 25 and len(said) == 24  # the first call has no warm start
    own = [ok for ok, k in zip(served[1:], said, strict=True) if k == 0]
    assert len(own) >= 3  # the kernel certified these calls itself
    assert all(own) if status == 2 else not any(own)
