"""Tests of lmpcil.mpc.polish: the active-set rule, the polish (NumPy and torch, from right,
extra, missing and empty guesses) and the certification by least-squares multipliers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _random_qp import INF, random_qp
from conftest import F64

from lmpcil.mpc.kkt import optimality_error
from lmpcil.mpc.polish import ActiveSetRule
from lmpcil.mpc.qp import kkt_solve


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
    from lmpcil.mpc import polish

    return polish.polish if request.param == "numpy" else polish.polish_torch


def test_polish_implementations_agree_on_every_guess():
    """NumPy and torch polish: the same rounds from right, extra, missing and empty guesses
    (and, from an impossible guess with more active rows than variables, both give up)."""
    from lmpcil.mpc.polish import polish as polish_np
    from lmpcil.mpc.polish import polish_torch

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


def test_an_exact_daqp_answer_is_taken_without_a_polish_round(monkeypatch):
    """DAQP's answer, exact on its working set, passes every test of a polish round to
    round-off and is taken as it is (no LU solve): the same point, duals and set as the polish
    gives to 1e-11; an answer off by 1e-8 is refused (and then polished); the layer's QPs
    through ``kkt_solve`` are unchanged to 1e-12 with the shortcut switched off."""
    import lmpcil.mpc.qp as qp_module
    from lmpcil.mpc.backends.solvers import DAQPBackend
    from lmpcil.mpc.polish import accept_exact_numpy
    from lmpcil.mpc.polish import polish as polish_any

    rule = ActiveSetRule()
    for seed in (3, 9, 13, 21):
        H, g, C, lo, up, v_star, *_ = random_qp(seed)
        arrays = [t.numpy() for t in (H, g, C, lo, up)]
        raw = DAQPBackend().solve(*arrays)
        v0, y0 = torch.as_tensor(raw.x), torch.as_tensor(raw.y)
        glo, gup = rule.classify((C @ v0.unsqueeze(-1)).squeeze(-1), y0, lo, up)
        v, y, a_lo, a_up, ok = accept_exact_numpy(
            *arrays, raw.x, raw.y, glo.numpy(), gup.numpy(), rule
        )
        assert ok.all()
        ref = polish_any(H, g, C, lo, up, glo, gup, rule)
        assert ref[4].all()
        np.testing.assert_allclose(v, ref[0].numpy(), rtol=0, atol=1e-11)
        np.testing.assert_allclose(y, ref[1].numpy(), rtol=0, atol=1e-11)
        assert (a_lo == ref[2].numpy()).all() and (a_up == ref[3].numpy()).all()
        off = accept_exact_numpy(*arrays, raw.x + 1e-8, raw.y, glo.numpy(), gup.numpy(), rule)
        assert not off[4].any()
        fast = kkt_solve(DAQPBackend(), H, g, C, lo, up)
        with monkeypatch.context() as mp:
            refuse = lambda *a: (*a[5:9], np.zeros(a[0].shape[0], dtype=bool))  # noqa: E731
            mp.setattr(qp_module, "accept_exact_numpy", refuse)
            slow = kkt_solve(DAQPBackend(), H, g, C, lo, up)
        torch.testing.assert_close(fast[0], slow[0], rtol=0, atol=1e-12)
        torch.testing.assert_close(fast[1], slow[1], rtol=0, atol=1e-12)
        assert fast[2].solved_by == slow[2].solved_by == ["solver"] * H.shape[0]
