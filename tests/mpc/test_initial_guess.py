"""A declared cold start: ``MPCProblem(initial_guess=...)``.

A call without a warm start linearizes along the rollout of the problem's initial guess (zero
input by default): a nominal input held or given per stage, or a function of ``x0`` and the
parameters. Checked here: the first linearization point is the rollout along the guess; a warm
call does not use it; the guess and a function's answers are checked; on a falling pole the
real-time iteration from a stabilizing guess plans as the NLP does (zero input plans far off),
and its gradient is the NLP's; under ``grad="map"`` the whole call's derivative, the guess's
dependence on the parameters included, matches central differences.
"""

from __future__ import annotations

import pytest
import torch
from _gradcheck import central_difference
from conftest import F64

from lmpcil.mpc import LSQ, Box, Dynamics, LayerConfig, LinearizedMPC, MPCProblem, Parameter
from lmpcil.mpc.errors import InvalidInputError
from lmpcil.mpc.linearize import rollout

N = 25


def _pole(x, u, p, mx):
    th, om = mx.unstack(x)
    (tau,) = mx.unstack(u)
    return mx.stack([om, p["g_l"] * mx.sin(th) - 0.1 * om + tau])


DYN = Dynamics(states=("th", "om"), inputs=("tau",), ode=_pole, dt=0.1)


def stabilizing(x0, p):
    """A PD law's inputs along its own rollout of the declared model, ``(B, N, 1)``."""
    x, inputs = x0, []
    for _ in range(N):
        u = (-20.0 * x[:, :1] - 6.0 * x[:, 1:]).clamp(-8.0, 8.0)
        inputs.append(u)
        x = DYN(x, u, p)
    return torch.stack(inputs, dim=1)


def pole(initial_guess=None, horizon: int = N) -> MPCProblem:
    return MPCProblem(
        name="falling_pole",
        dynamics=DYN,
        horizon=horizon,
        cost=(
            LSQ("upright", states=("th",), weight=1.0, stages=slice(1, None)),
            LSQ("rate", states=("om",), weight=0.1, stages=slice(1, None)),
            LSQ("effort", inputs=("tau",), weight=0.01),
        ),
        constraints=(Box("torque", inputs=("tau",), lower=-8.0, upper=8.0),),
        parameters=(Parameter("g_l", 9.81, kind="learnable"),),
        initial_guess=initial_guess,
    )


X0 = torch.tensor([[0.3, 0.0], [-0.2, 0.3], [0.15, -0.2]], dtype=F64)
G_L = torch.full((3,), 9.81, dtype=F64)


def _point(problem, **config):
    mpc = LinearizedMPC(problem, LayerConfig(**config))
    x0, p = mpc.resolve(X0, {"g_l": G_L})
    return mpc, mpc.linearization_point(x0, p), p


@pytest.mark.parametrize(
    "guess",
    [torch.tensor([0.5], dtype=F64), [0.5], 0.5, torch.linspace(-1.0, 1.0, N).reshape(N, 1)],
)
def test_a_nominal_input_is_the_first_point(guess):
    mpc, (xbar, ubar), p = _point(pole(guess))
    want = torch.as_tensor(guess, dtype=F64).reshape(-1, 1).expand(N, 1)
    torch.testing.assert_close(ubar, want.expand(3, N, 1), rtol=0, atol=0)
    torch.testing.assert_close(xbar, rollout(DYN, X0, ubar[:, :-1], p), rtol=0, atol=1e-12)


def test_a_function_of_the_state_and_parameters_is_the_first_point():
    calls = []

    def guess(x0, p):
        calls.append((x0.shape, tuple(p)))
        return stabilizing(x0, p)

    mpc, (xbar, ubar), p = _point(pole(guess))
    assert calls == [((3, 2), ("g_l",))]
    torch.testing.assert_close(ubar, stabilizing(X0, p), rtol=0, atol=0)
    assert xbar[:, :, 0].abs().max() < 0.31  # held upright, where zero input lets it fall
    _, (fallen, _), _ = _point(pole())
    assert fallen[:, -1, 0].abs().max() > 1.0
    # a warm call linearizes along the previous solution, not the guess
    res = mpc(X0, {"g_l": G_L})
    calls.clear()
    mpc(X0, {"g_l": G_L}, warm=res)
    assert calls == []
    # one input for all elements, broadcast
    _, (_, ubar), _ = _point(pole(lambda x0, p: torch.full((N, 1), 0.25, dtype=F64)))
    assert ubar.shape == (3, N, 1) and bool((ubar == 0.25).all())


def test_the_real_time_iteration_from_a_stabilizing_guess_is_the_nlps_plan():
    pytest.importorskip("casadi")
    from lmpcil.mpc import NLPMPC

    theta = {"g_l": G_L.clone().requires_grad_(True)}
    best = NLPMPC(pole())(X0, theta)
    (g_nlp,) = torch.autograd.grad(best.u0.sum(), theta["g_l"])
    gaps, grads = {}, {}
    for name, guess in (("zero", None), ("pd", stabilizing)):
        theta = {"g_l": G_L.clone().requires_grad_(True)}
        res = LinearizedMPC(pole(guess), LayerConfig(sqp_iters=1))(X0, theta)
        gaps[name] = float((res.u - best.u).abs().max())
        (grads[name],) = torch.autograd.grad(res.u0.sum(), theta["g_l"])
    assert gaps["zero"] > 1.0 and gaps["pd"] < 1e-2, gaps  # measured 8.0 and 6.4e-4
    torch.testing.assert_close(grads["pd"], g_nlp, rtol=2e-3, atol=0)  # measured 5e-4
    assert ((grads["zero"] - g_nlp).abs() / g_nlp.abs()).max() > 0.5
    # the NLP starts from the guess too, and finds the same answer
    start = NLPMPC(pole(stabilizing))(X0, {"g_l": G_L})
    assert start.info.status == ["solved"] * 3
    torch.testing.assert_close(start.u, best.u, rtol=0, atol=1e-6)


def test_the_whole_map_gradient_includes_the_guess():
    """``grad="map"``: the first point depends on ``g_l`` through the guess and the rollout."""
    mpc = LinearizedMPC(pole(stabilizing), LayerConfig(sqp_iters=1, grad="map"))
    g = G_L.clone().requires_grad_(True)
    res = mpc(X0, {"g_l": g})
    (an,) = torch.autograd.grad(res.u0.sum(), g)

    def fn(z):
        return mpc(X0, {"g_l": z[:, 0]}).u0[:, 0]

    # h = 1e-2, fourth order: measured 3.4e-8 relative; below h = 1e-3 the forward's round-off
    # over h dominates (1.3e-6 at 1e-3, 8e-6 at 1e-4)
    fd = central_difference(fn, G_L.reshape(3, 1), 1e-2, batched=True, stencil=4)[:, 0]
    torch.testing.assert_close(an, fd, rtol=1e-6, atol=0)
    (plain,) = torch.autograd.grad(
        LinearizedMPC(pole(stabilizing), LayerConfig(sqp_iters=1))(X0, {"g_l": g}).u0.sum(), g
    )
    assert (plain - an).abs().max() > 1e-4  # the point's dependence is what "map" adds


@pytest.mark.parametrize(
    ("guess", "words"),
    [
        ("zero", "initial_guess must be None, a function"),
        (True, "initial_guess must be None, a function"),
        ([0.1, 0.2], r"got shape \(2,\)"),
        (torch.zeros(N + 1, 1), r"got shape \(26, 1\)"),
        ([float("nan")], "initial_guess must be finite"),
        ([True], "initial_guess must be None, a function"),
        ([1 + 2j], "initial_guess"),
    ],
)
def test_a_bad_guess_is_refused_when_declared(guess, words):
    with pytest.raises(InvalidInputError, match=words):
        pole(guess)


@pytest.mark.parametrize(
    ("answer", "words"),
    [
        (lambda x0, p: [[0.0]] * N, "must return a real tensor"),
        (lambda x0, p: torch.zeros(3, N + 1, 1, dtype=F64), r"got \(3, 26, 1\)"),
        (lambda x0, p: torch.zeros(2, N, 1, dtype=F64), r"got \(2, 25, 1\)"),
        (lambda x0, p: torch.zeros(3, N, 1, dtype=torch.bool), "must return a real tensor"),
        (
            lambda x0, p: torch.zeros(3, N, 1, dtype=F64).index_fill_(0, torch.tensor([1]), 1e400),
            "NaN or an infinity \\(batch element 1\\)",
        ),
    ],
)
def test_a_bad_answer_of_the_guess_is_refused_at_the_call(answer, words):
    mpc = LinearizedMPC(pole(answer))
    with pytest.raises(InvalidInputError, match=words):
        mpc(X0, {"g_l": G_L})


def test_a_nominal_input_is_held_over_any_horizon_and_never_shared():
    from dataclasses import replace

    problem = pole([0.5])
    short = replace(problem, horizon=10)  # (nu,): held over the new horizon
    mpc = LinearizedMPC(short)
    x0, p = mpc.resolve(X0, {"g_l": G_L})
    _, ubar = mpc.linearization_point(x0, p)
    assert ubar.shape == (3, 10, 1) and bool((ubar == 0.5).all())
    ubar[0, 0, 0] = 5.0  # the caller's copy: the problem's guess is untouched
    assert float(short.initial_guess[0]) == 0.5
    res = mpc(X0, {"g_l": G_L})
    res.info.linearization[1][0, 0, 0] = 7.0
    assert float(short.initial_guess[0]) == 0.5
    # a function may answer one number for a one-input system
    _, ubar = LinearizedMPC(pole(lambda x0, p: torch.tensor(0.25, dtype=F64))).linearization_point(
        x0, p
    )
    assert ubar.shape == (3, N, 1) and bool((ubar == 0.25).all())
