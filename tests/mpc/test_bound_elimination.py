"""The reduced KKT solve's LU path with the active variable bounds eliminated
(``kkt._lu_kkt_solve_numpy``, where :func:`lmpcil.mpc.kkt.reduced_kkt_solve_numpy` sends what
the range-space kernel does not certify: ``tests/mpc/test_range_space_kkt.py``) against the
plain reduced solve that keeps every active row (``_grouped_kkt_solve_numpy``), to 1e-10: on
random systems with bound rows (one nonzero entry) among general rows, active and inactive,
some on the same variable in every element, with elements whose two active rows bound the same
variable (dependent rows: those keep every row and are reported singular as before). Through
the whole layer:
``tests/problems/test_bound_elimination_layer.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from lmpcil.mpc import kkt


def _system(seed: int, batch: int = 12, n: int = 9, m: int = 14, dup: bool = False):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(batch, n, n))
    H = M @ M.transpose(0, 2, 1) / n + 0.5 * np.eye(n)
    C = rng.normal(size=(batch, m, n))
    bound_rows = rng.choice(m, size=m // 2, replace=False)
    for r in bound_rows:  # a bound: one entry, on a variable drawn per element
        C[:, r, :] = 0.0
        C[np.arange(batch), r, rng.integers(0, n, size=batch)] = rng.uniform(0.2, 2.0, batch)
    # two bounds on the same variable in every element, active in every element (a soft
    # row's slack at zero): these variables leave the system
    for r, col in zip(bound_rows[:2], rng.choice(n, size=2, replace=False), strict=True):
        C[:, r, :] = 0.0
        C[:, r, col] = rng.uniform(0.2, 2.0, batch)
    active = rng.random((batch, m)) < 0.45
    active[:, bound_rows[:2]] = True
    # at most n - 1 active rows per element (a general system stays solvable)
    for b in range(batch):
        on = np.nonzero(active[b])[0]
        active[b, on[n - 1 :]] = False
    if not dup:  # no two active bounds on one variable
        for b in range(batch):
            seen = set()
            for r in bound_rows:  # the two common ones first: they stay active
                if active[b, r]:
                    j = int(np.nonzero(C[b, r])[0][0])
                    if j in seen:
                        active[b, r] = False
                    seen.add(j)
    top = rng.normal(size=(batch, n))
    bottom = rng.normal(size=(batch, m)) * active
    return H, C, active, top, bottom


@pytest.mark.parametrize("seed", range(12))
def test_eliminated_bounds_equal_the_plain_reduced_solve(seed):
    sys_ = _system(seed)
    assert kkt._eliminate_bounds(*sys_) is not None  # some variables are eliminated
    x, y, info = kkt._lu_kkt_solve_numpy(*sys_)
    x0, y0, info0 = kkt._grouped_kkt_solve_numpy(*sys_)
    assert (info == 0).all() and (info0 == 0).all()
    scale = max(1.0, np.abs(x0).max(), np.abs(y0).max())
    np.testing.assert_allclose(x, x0, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(y, y0, rtol=0, atol=1e-10 * scale)


def test_dependent_bounds_keep_every_row_and_are_reported_as_before():
    H, C, active, top, bottom = _system(3, batch=4, n=4, m=6, dup=True)
    C[:] = 0.0
    C[:, :, :] = np.random.default_rng(0).normal(size=C.shape)
    C[:, 0, :] = 0.0
    C[:, 1, :] = 0.0
    C[:, 0, 2], C[:, 1, 2] = 1.0, -0.5  # rows 0 and 1 bound variable 2
    active[:] = False
    active[:2, 0] = active[:2, 1] = True  # elements 0, 1: dependent (singular)
    active[2:, 0] = True  # elements 2, 3: one bound, eliminated
    active[:, 3] = True
    x, y, info = kkt._lu_kkt_solve_numpy(H, C, active, top, bottom)
    x0, y0, info0 = kkt._grouped_kkt_solve_numpy(H, C, active, top, bottom)
    np.testing.assert_array_equal(info != 0, info0 != 0)
    assert (info[:2] != 0).all() and (info[2:] == 0).all()
    np.testing.assert_allclose(x[2:], x0[2:], rtol=0, atol=1e-11)
    np.testing.assert_allclose(y[2:], y0[2:], rtol=0, atol=1e-11)


def test_a_system_whose_active_rows_are_all_bounds():
    H, C, active, top, bottom = _system(5)
    bounds = (C != 0).sum(-1) == 1
    common = bounds.all(0) & (C != 0).any(0).sum(-1).__eq__(1)  # same variable everywhere
    active = np.broadcast_to(common, active.shape).copy()
    assert active.any() and kkt._eliminate_bounds(H, C, active, top, bottom) is not None
    x, y, info = kkt._lu_kkt_solve_numpy(H, C, active, top, bottom * active)
    x0, y0, info0 = kkt._grouped_kkt_solve_numpy(H, C, active, top, bottom * active)
    assert (info == 0).all()
    np.testing.assert_allclose(x, x0, rtol=0, atol=1e-10)
    np.testing.assert_allclose(y, y0, rtol=0, atol=1e-10)


def test_nan_data_is_passed_on_not_called_singular():
    """The singular test (a round-off pivot's huge answer) applies to finite systems only: a
    NaN right-hand side (an upstream NaN gradient) gives NaN, not a singular-matrix report,
    while the finite elements beside it are solved as before."""
    rng = np.random.default_rng(4)
    M = rng.normal(size=(3, 4, 4))
    kkt_m = M @ M.transpose(0, 2, 1) + np.eye(4)
    rhs = rng.normal(size=(3, 4))
    rhs[1, 2] = np.nan
    z, info = kkt._lu_solve_batch(kkt_m, rhs)
    assert (info == 0).all()
    assert np.isnan(z[1]).any() and np.isfinite(z[[0, 2]]).all()
    np.testing.assert_allclose(z[0], np.linalg.solve(kkt_m[0], rhs[0]), rtol=0, atol=1e-12)
