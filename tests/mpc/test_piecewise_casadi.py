"""A lookup table on CasADi symbols (:meth:`lmpcil.mpc.ops.CasadiOps.piecewise_linear`, the
route of a declared model's road into the NLP and the CasADi-evaluated Jacobians) equals the
torch evaluation, value and derivative, to 1e-12: on random tables with jumps, periodic and
not, at random points, at every break (which belongs to the piece on its right) and beyond
the ends."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lmpcil.mpc.ops import CasadiOps, PiecewiseLinear


@pytest.mark.parametrize(("seed", "period"), [(0, None), (1, 50.0), (2, None), (3, 30.0)])
def test_the_casadi_table_is_the_torch_table(seed, period):
    ca = pytest.importorskip("casadi")
    rng = np.random.default_rng(seed)
    n = 28
    top = period if period is not None else 100.0
    breaks = np.sort(rng.uniform(0.0, top, n - 1))
    base = np.concatenate(([0.0], breaks))
    table = PiecewiseLinear(
        breaks, base, rng.normal(size=n) * 0.02, rng.normal(size=n) * 1e-3, period
    )
    sym = ca.SX.sym("s")
    kappa = CasadiOps(ca).piecewise_linear(table, sym)
    f = ca.Function("k", [sym], [kappa, ca.jacobian(kappa, sym)])
    s = np.concatenate((rng.uniform(-2 * top, 3 * top, 300), breaks, [-1e-9, top + 5.0]))
    got = np.array([[float(v) for v in f(x)] for x in s])
    value, slope = table.torch(torch.as_tensor(s, dtype=torch.float64))
    np.testing.assert_allclose(got[:, 0], value.numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[:, 1], slope.numpy(), rtol=0, atol=1e-12)
