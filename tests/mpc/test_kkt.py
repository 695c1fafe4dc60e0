"""Tests of lmpcil.mpc.kkt: the KKT residual on an active set and the full KKT conditions
(``optimality_error``, its NumPy and torch evaluations)."""

from __future__ import annotations

import torch
from _random_qp import random_qp
from conftest import F64

from lmpcil.mpc.kkt import kkt_residual, optimality_error


def test_kkt_residual_and_optimality_error_detect_errors():
    H, g, C, lo, up, v, y, lo_a, up_a = random_qp(10)
    assert kkt_residual(v, y, H, g, C, lo, up, lo_a, up_a).abs().max() < 1e-12
    bumped = v + 1e-3
    assert (optimality_error(bumped, y, H, g, C, lo, up) > 1e-4).all()
    wrong_sign = y.clone()
    wrong_sign[up_a] *= -1
    assert (optimality_error(v, wrong_sign, H, g, C, lo, up) > 1e-2).all()


def test_optimality_error_numpy_equals_torch():
    """The NumPy evaluation (no autograd) and the torch one (autograd on) agree, including
    rows with infinite bounds and multipliers of the wrong sign."""
    from lmpcil.mpc.kkt import optimality_error as err

    gen = torch.Generator().manual_seed(2)
    for seed in (3, 9, 13):
        H, g, C, lo, up, v, y, _, _ = random_qp(seed)
        v2 = v + 1e-3 * torch.randn(v.shape, generator=gen, dtype=F64)
        y2 = y + 1e-3 * torch.randn(y.shape, generator=gen, dtype=F64)
        fast = err(v2, y2, H, g, C, lo, up)
        slow = err(v2.clone().requires_grad_(), y2, H, g, C, lo, up)
        assert slow.requires_grad and not fast.requires_grad
        torch.testing.assert_close(fast, slow.detach(), rtol=0, atol=1e-14)
