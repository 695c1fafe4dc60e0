"""Tests of lmpcil.mpc.qp: the batched solve (backends, DAQP retry, infeasibility, warm starts)
and its implicit KKT backward pass.

The random QPs (``_random_qp``) are built around a known primal-dual solution with a prescribed
active set, so the exact answer is known. The KKT system itself is tested in ``test_kkt.py``,
the active-set rule, the polish and the certification in ``test_polish.py``.
"""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch
from _gradcheck import central_difference
from _random_qp import random_qp
from conftest import F64

from lmpcil.mpc.backends import make_backend
from lmpcil.mpc.diff.osqp_adjoint import osqp_adjoint_solve
from lmpcil.mpc.errors import UnknownOptionError
from lmpcil.mpc.qp import (
    ActiveSetRule,
    kkt_solve,
    optimality_error,
)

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
    along = torch.zeros((), dtype=F64)  # the step along `direction`
    fd = central_difference(lambda a: loss({**data, which: data[which] + a * direction}), along)
    fd = fd[..., 0]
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


def test_duplicated_active_row_does_not_crash_kkt_solve():
    """LICQ fails (a duplicated active row): no crash, the solver's answer is kept, flagged."""
    H, g, C, lo, up, v_star, y_star, lo_star, up_star = random_qp(13)
    C, lo, up = C.clone(), lo.clone(), up.clone()
    C[:, 7], lo[:, 7], up[:, 7] = C[:, 1], lo[:, 1], up[:, 1]  # copy of an active row
    # (the dual of row 1 is now shared between rows 1 and 7; v* is unchanged)
    v, _, info = kkt_solve(make_backend("osqp"), H, g, C, lo, up)
    assert all(s in ("solved", "solved_inaccurate") for s in info.status)
    torch.testing.assert_close(v, v_star, rtol=0, atol=1e-5)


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


def test_names_of_the_kkt_and_polish_modules_are_still_importable_from_qp():
    """The KKT system and the polish moved to their own modules; ``lmpcil.mpc.qp`` re-exports
    every name it had, so callers need not change."""
    from lmpcil.mpc import kkt, polish, qp

    for name in kkt.__all__:
        assert getattr(qp, name) is getattr(kkt, name), name
    for name in polish.__all__:
        assert getattr(qp, name) is getattr(polish, name), name
    assert set(kkt.__all__) | set(polish.__all__) <= set(qp.__all__)
