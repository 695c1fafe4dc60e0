"""Tests of lmpcil.mpc.qp: batched dense QPs, active-set polish and the KKT backward pass.

The random QPs are built around a known primal-dual solution with a prescribed active set
(strict complementarity, some infinite bounds), so the exact answer is known.
"""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch
from conftest import F64

from lmpcil.mpc.backends import make_backend
from lmpcil.mpc.diff.osqp_adjoint import osqp_adjoint_solve
from lmpcil.mpc.errors import UnknownOptionError
from lmpcil.mpc.qp import (
    ActiveSetRule,
    kkt_residual,
    kkt_solve,
    optimality_error,
)

INF = float("inf")
# Row kinds: 0 inactive (finite bounds), 1 active upper, 2 active lower, 3 inactive with
# lower = -inf, 4 inactive with upper = +inf, 5 active upper with lower = -inf,
# 6 active lower with upper = +inf.
KINDS = (0, 1, 2, 3, 4, 5, 6, 0, 1, 2, 3, 4)


def random_qp(seed: int, batch: int = 3, n: int = 8, kinds=KINDS):
    """``(H, g, C, l, u, v*, y*, at_lower*, at_upper*)`` with a known solution."""
    gen = torch.Generator().manual_seed(seed)
    m = len(kinds)
    M = torch.randn(batch, n, n, dtype=F64, generator=gen)
    H = M @ M.transpose(-1, -2) / n + 0.5 * torch.eye(n, dtype=F64)
    C = torch.randn(batch, m, n, dtype=F64, generator=gen)
    v = torch.randn(batch, n, dtype=F64, generator=gen)
    cv = (C @ v.unsqueeze(-1)).squeeze(-1)
    gap = 0.2 + torch.rand(batch, m, dtype=F64, generator=gen)
    mag = 0.5 + torch.rand(batch, m, dtype=F64, generator=gen)
    kinds_t = torch.tensor(kinds).expand(batch, m)
    lower, upper = cv - gap, cv + gap
    y = torch.zeros(batch, m, dtype=F64)
    up_act = (kinds_t == 1) | (kinds_t == 5)
    lo_act = (kinds_t == 2) | (kinds_t == 6)
    upper = torch.where(up_act, cv, upper)
    lower = torch.where(lo_act, cv, lower)
    y = torch.where(up_act, mag, torch.where(lo_act, -mag, y))
    lower = torch.where((kinds_t == 3) | (kinds_t == 5), -INF, lower)
    upper = torch.where((kinds_t == 4) | (kinds_t == 6), INF, upper)
    g = -(H @ v.unsqueeze(-1)).squeeze(-1) - (C.transpose(-1, -2) @ y.unsqueeze(-1)).squeeze(-1)
    return H, g, C, lower, upper, v, y, lo_act, up_act


SOLVERS = ["osqp", "daqp", "clarabel"]


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_polished_solution_is_exact(solver, seed):
    H, g, C, lo, up, v_star, y_star, lo_star, up_star = random_qp(seed)
    v, y, info = kkt_solve(make_backend(solver), H, g, C, lo, up)
    assert info.status == ["solved"] * 3
    assert info.polished.all()
    assert (optimality_error(v, y, H, g, C, lo, up) < 1e-10).all()
    assert (info.kkt_error < 1e-10).all()
    torch.testing.assert_close(v, v_star, rtol=0, atol=1e-10)
    torch.testing.assert_close(y, y_star, rtol=0, atol=1e-10)
    assert torch.equal(info.at_upper, up_star) and torch.equal(info.at_lower, lo_star)


def test_forward_solvers_agree_on_solution_and_gradients():
    H, g, C, lo, up, *_ = random_qp(3)
    w = torch.linspace(-1.0, 2.0, g.shape[1], dtype=F64)
    out = {}
    for solver in SOLVERS:
        ins = [t.clone().requires_grad_(True) for t in (H, g, C, lo, up)]
        v, _, _ = kkt_solve(make_backend(solver), *ins)
        grads = torch.autograd.grad((v * w).sum(), ins)
        out[solver] = (v.detach(), *grads)
    for solver in SOLVERS[1:]:
        for a, b in zip(out["osqp"], out[solver], strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


def _sym(t):
    return 0.5 * (t + t.transpose(-1, -2))


@pytest.mark.parametrize("which", ["H", "g", "C", "l", "u"])
def test_kkt_gradient_matches_finite_differences(which):
    """Directional derivative along a random direction (symmetric for H, finite bounds only)."""
    H, g, C, lo, up, *_ = random_qp(4)
    data = {"H": H, "g": g, "C": C, "l": lo, "u": up}
    gen = torch.Generator().manual_seed(5)
    direction = torch.randn(data[which].shape, dtype=F64, generator=gen)
    if which == "H":
        direction = _sym(direction)
    if which in ("l", "u"):
        direction = torch.where(torch.isfinite(data[which]), direction, 0.0)
    w = torch.randn(g.shape, dtype=F64, generator=gen)
    backend = make_backend("osqp")

    def loss(ins):
        v, _, _ = kkt_solve(backend, *(ins[k] for k in ("H", "g", "C", "l", "u")))
        return (v * w).sum(-1)

    ins = {k: t.clone().requires_grad_(k == which) for k, t in data.items()}
    (grad,) = torch.autograd.grad(loss(ins).sum(), [ins[which]])
    assert torch.isfinite(grad).all()
    an = (grad * direction).flatten(1).sum(-1)
    h = 1e-6
    with torch.no_grad():
        plus = loss({**data, which: data[which] + h * direction})
        minus = loss({**data, which: data[which] - h * direction})
    fd = (plus - minus) / (2 * h)
    torch.testing.assert_close(an, fd, rtol=1e-6, atol=1e-8)


def test_gradient_of_infinite_and_inactive_bounds_is_zero():
    H, g, C, lo, up, _, _, lo_star, up_star = random_qp(6)
    lo_r, up_r = lo.clone().requires_grad_(True), up.clone().requires_grad_(True)
    v, _, _ = kkt_solve(make_backend("daqp"), H, g, C, lo_r, up_r)
    glo, gup = torch.autograd.grad(v.sum(), (lo_r, up_r))
    assert (glo[~lo_star] == 0).all() and (gup[~up_star] == 0).all()
    assert glo[lo_star].abs().min() > 0 and gup[up_star].abs().min() > 0


def test_gradcheck_kkt_solve():
    """Small instance, finite bounds (gradcheck cannot perturb infinities), H symmetrized."""
    kinds = (0, 1, 2, 0, 1, 2)
    H, g, C, lo, up, *_ = random_qp(7, batch=2, n=4, kinds=kinds)
    backend = make_backend("osqp")

    def fun(h, g_, c, l_, u_):
        v, _, _ = kkt_solve(backend, _sym(h), g_, c, l_, u_)
        return v

    ins = tuple(t.clone().requires_grad_(True) for t in (H, g, C, lo, up))
    assert torch.autograd.gradcheck(fun, ins, eps=1e-6, atol=1e-7, rtol=1e-5)


def test_osqp_adjoint_agrees_with_kkt_on_random_qps():
    """OSQP's own adjoint (lmpcil.mpc.backends.osqp_adjoint) vs ours on random QPs."""
    H, g, C, lo, up, *_ = random_qp(8)
    w = torch.linspace(-1.0, 1.0, g.shape[1], dtype=F64)
    ins = [t.clone().requires_grad_(True) for t in (H, g, C, lo, up)]
    v_k, _, _ = kkt_solve(make_backend("osqp"), *ins)
    grads_k = torch.autograd.grad((v_k * w).sum(), ins)
    ins2 = [t.clone().requires_grad_(True) for t in (H, g, C, lo, up)]
    qp = types.SimpleNamespace(H=ins2[0], g=ins2[1], C=ins2[2], lower=ins2[3], upper=ins2[4])
    backend = make_backend("osqp", eps_abs=1e-10, eps_rel=1e-10, max_iter=400000)
    v_o, info = osqp_adjoint_solve(backend, qp, ActiveSetRule())
    assert info.status == ["solved"] * 3
    torch.testing.assert_close(v_o, v_k, rtol=0, atol=1e-8)
    grads_o = torch.autograd.grad((v_o * w).sum(), ins2)
    for name, a, b in zip("HgClu", grads_k, grads_o, strict=True):
        if name == "H":  # OSQP reads the upper triangle: compare symmetric parts
            a, b = _sym(a), _sym(b)
        a = torch.where(torch.isfinite(a), a, 0.0)
        b = torch.where(torch.isfinite(b), b, 0.0)
        scale = a.abs().max().clamp(min=1.0)
        assert (a - b).abs().max() / scale < 1e-6, name


def test_active_set_rule_classifies_hand_made_case():
    rule = ActiveSetRule(dual_tol=1e-6, primal_tol=1e-5)
    # Rows: 0 upper active; 1 lower active; 2 at upper bound, dual below threshold (weakly
    # active -> inactive); 3 positive dual but far from the bound; 4 dual of wrong sign for the
    # bound it sits at; 5 at upper within primal_tol * |u|; 6 infinite bound; 7 interior.
    cv = torch.tensor([[1.0, -2.0, 3.0, 0.0, 1.0, 100.0 - 5e-4, 1.0, 0.5]], dtype=F64)
    lower = torch.tensor([[-1.0, -2.0, -5.0, -1.0, -1.0, -100.0, -INF, 0.0]], dtype=F64)
    upper = torch.tensor([[1.0, 2.0, 3.0, 1.0, 1.0, 100.0, INF, 1.0]], dtype=F64)
    y = torch.tensor([[2.0, -3.0, 1e-7, 1.0, -1.0, 0.5, 1.0, 0.0]], dtype=F64)
    at_lo, at_up = rule.classify(cv, y, lower, upper)
    assert at_up.tolist() == [[True, False, False, False, False, True, False, False]]
    assert at_lo.tolist() == [[False, True, False, False, False, False, False, False]]
    # The dual threshold is relative to max(1, max |y|).
    at_lo, at_up = rule.classify(cv, y * 1e7, lower, upper)
    assert not at_up[0, 2]
    at_lo, at_up = ActiveSetRule(dual_tol=1e-8).classify(cv, y, lower, upper)
    assert at_up[0, 2]


@pytest.fixture(params=["numpy", "torch"])
def polish_impl(request):
    """Both implementations of the polish: NumPy (float64 CPU) and torch (any device)."""
    from lmpcil.mpc import qp

    return qp.polish if request.param == "numpy" else qp.polish_torch


def test_polish_implementations_agree_on_every_guess():
    """NumPy and torch polish: the same rounds from right, extra, missing and empty guesses
    (and, from an impossible guess with more active rows than variables, both give up)."""
    from lmpcil.mpc.qp import polish as polish_np
    from lmpcil.mpc.qp import polish_torch

    rule = ActiveSetRule()
    for seed in (3, 9, 13, 21):
        H, g, C, lo, up, v_star, y_star, lo_star, up_star = random_qp(seed)
        extra, missing = up_star.clone(), up_star.clone()
        extra[:, 0], missing[:, 1] = True, False
        guesses = [(lo_star, up_star), (lo_star, extra), (lo_star, missing)]
        guesses.append((lo_star & False, up_star & False))
        for glo, gup in guesses:
            a = polish_np(H, g, C, lo, up, glo, gup, rule)
            b = polish_torch(H, g, C, lo, up, glo, gup, rule)
            assert a[4].all() and torch.equal(a[4], b[4])
            for x, z in zip(a[:4], b[:4], strict=True):
                if x.dtype == torch.bool:
                    assert torch.equal(x, z)
                else:
                    torch.testing.assert_close(x, z, rtol=0, atol=1e-11)
        every = torch.isfinite(up)  # 12 rows on 8 variables: dependent
        assert not polish_np(H, g, C, lo, up, lo_star & False, every, rule)[4].any()
        assert not polish_torch(H, g, C, lo, up, lo_star & False, every, rule)[4].any()


def test_polish_drops_an_extra_row_from_the_guess(polish_impl):
    """A solver's guess with one inactive row wrongly marked active."""
    H, g, C, lo, up, v_star, y_star, lo_star, up_star = random_qp(9)
    extra = up_star.clone()
    extra[:, 0] = True  # row 0 is inactive
    v, y, at_lo, at_up, ok = polish_impl(H, g, C, lo, up, lo_star, extra, ActiveSetRule())
    assert ok.all()
    torch.testing.assert_close(v, v_star, rtol=0, atol=1e-10)
    torch.testing.assert_close(y, y_star, rtol=0, atol=1e-10)
    assert torch.equal(at_lo, lo_star) and torch.equal(at_up, up_star)
    assert (optimality_error(v, y, H, g, C, lo, up) < 1e-10).all()


def test_polish_adds_a_missing_row_to_the_guess(polish_impl):
    """One active row missing from the guess: the polish adds it back (one row per round)."""
    H, g, C, lo, up, v_star, y_star, lo_star, up_star = random_qp(9)
    missing = up_star.clone()
    missing[:, 1] = False  # row 1 is active at its upper bound
    v, y, at_lo, at_up, ok = polish_impl(H, g, C, lo, up, lo_star, missing, ActiveSetRule())
    assert ok.all()
    torch.testing.assert_close(v, v_star, rtol=0, atol=1e-10)
    assert torch.equal(at_lo, lo_star) and torch.equal(at_up, up_star)


def test_duplicated_active_row_does_not_crash_kkt_solve():
    """LICQ fails (a duplicated active row): no crash, the solver's answer is kept, flagged."""
    H, g, C, lo, up, v_star, y_star, lo_star, up_star = random_qp(13)
    C, lo, up = C.clone(), lo.clone(), up.clone()
    C[:, 7], lo[:, 7], up[:, 7] = C[:, 1], lo[:, 1], up[:, 1]  # copy of an active row
    # (the dual of row 1 is now shared between rows 1 and 7; v* is unchanged)
    v, _, info = kkt_solve(make_backend("osqp"), H, g, C, lo, up)
    assert all(s in ("solved", "solved_inaccurate") for s in info.status)
    torch.testing.assert_close(v, v_star, rtol=0, atol=1e-5)


def test_kkt_residual_and_optimality_error_detect_errors():
    H, g, C, lo, up, v, y, lo_a, up_a = random_qp(10)
    assert kkt_residual(v, y, H, g, C, lo, up, lo_a, up_a).abs().max() < 1e-12
    bumped = v + 1e-3
    assert (optimality_error(bumped, y, H, g, C, lo, up) > 1e-4).all()
    wrong_sign = y.clone()
    wrong_sign[up_a] *= -1
    assert (optimality_error(v, wrong_sign, H, g, C, lo, up) > 1e-2).all()


def test_infeasible_qp_is_reported():
    H, g, C, lo, up, *_ = random_qp(11, batch=2)
    # Element 1: the same row asked to be >= 1 and <= -1 (rows 0 and 7 are both kind 0).
    C[1, 7] = C[1, 0]
    lo[1, 0], up[1, 0] = 1.0, 2.0
    lo[1, 7], up[1, 7] = -2.0, -1.0
    v, _, info = kkt_solve(make_backend("osqp"), H, g, C, lo, up)
    assert info.status[0] == "solved" and info.status[1] == "infeasible"
    assert torch.isnan(v[1]).all() and torch.isfinite(v[0]).all()
    assert set(info.raw.infeasible_rows[1].tolist()) >= {0, 7}


def test_unknown_backend_raises():
    with pytest.raises(UnknownOptionError, match="'nosuch'.*available"):
        make_backend("nosuch")


def test_osqp_backend_warm_start_is_reused():
    H, g, C, lo, up, v_star, *_ = random_qp(12)
    backend = make_backend("osqp")
    kkt_solve(backend, H, g, C, lo, up)
    first = backend.solver(0)
    v, _, info = kkt_solve(backend, H, g * (1 + 1e-9), C, lo, up)
    assert backend.solver(0) is first
    assert np.all(info.iterations.numpy() <= 50)
    torch.testing.assert_close(v, v_star, rtol=0, atol=1e-8)


def test_a_degenerate_optimum_the_polish_cannot_factor_is_certified_by_lsq_multipliers():
    """Two copies of the active row, both reported active with half the dual each: the
    reduced KKT system is singular (LICQ fails) and the polish gives up; the least-squares
    multipliers certify the (right) point, and a wrong point is still refused."""
    from lmpcil.mpc.backends.base import RawSolution

    H = torch.eye(2, dtype=torch.float64).unsqueeze(0)
    g = torch.tensor([[-2.0, -1.0]], dtype=torch.float64)
    C = torch.tensor([[[1.0, 0.0], [1.0, 0.0]]], dtype=torch.float64)
    lo = torch.full((1, 2), -np.inf, dtype=torch.float64)
    up = torch.ones(1, 2, dtype=torch.float64)  # optimum (1, 1), dual 1 split over the copies

    class Degenerate:
        name = "daqp"  # (so that no DAQP retry rescues it: the certification must)

        def __init__(self, v):
            self.v = v

        def solve(self, H, g, C, lower, upper):
            return RawSolution(np.array([self.v]), np.array([[0.5, 0.5]]), ["solved"], np.ones(1))

        def reset(self):
            pass

    v, y, info = kkt_solve(Degenerate([1.0, 1.0]), H, g, C, lo, up)
    assert info.status == ["solved"] and info.solved_by == ["solver+lsq"]
    assert torch.allclose(v, torch.tensor([[1.0, 1.0]], dtype=torch.float64))
    assert float(y.sum()) == pytest.approx(1.0) and bool((y >= 0).all())
    _, _, wrong = kkt_solve(Degenerate([1.0, 0.9]), H, g, C, lo, up)
    assert wrong.status != ["solved"]


def test_optimality_error_numpy_equals_torch():
    """The NumPy evaluation (no autograd) and the torch one (autograd on) agree, including
    rows with infinite bounds and multipliers of the wrong sign."""
    from lmpcil.mpc.qp import optimality_error as err

    gen = torch.Generator().manual_seed(2)
    for seed in (3, 9, 13):
        H, g, C, lo, up, v, y, _, _ = random_qp(seed)
        v2 = v + 1e-3 * torch.randn(v.shape, generator=gen, dtype=F64)
        y2 = y + 1e-3 * torch.randn(y.shape, generator=gen, dtype=F64)
        fast = err(v2, y2, H, g, C, lo, up)
        slow = err(v2.clone().requires_grad_(), y2, H, g, C, lo, up)
        assert slow.requires_grad and not fast.requires_grad
        torch.testing.assert_close(fast, slow.detach(), rtol=0, atol=1e-14)
