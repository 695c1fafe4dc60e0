"""Compiled kernels of the layer's no-autograd paths (numba, when it is installed).

The layer itself needs only torch, NumPy and SciPy (plus the QP solvers); where numba is
importable (it is a dependency of the full package) these loops replace their NumPy
counterparts, with the same arithmetic. :func:`kernels` returns None without numba.
"""

# ruff: noqa: N803, N806

from __future__ import annotations

from functools import cache
from typing import Any


@cache
def kernels() -> Any:
    """The compiled kernels (a namespace), or None where numba cannot be imported."""
    try:
        from numba import njit
    except ImportError:
        return None
    import numpy as np

    @njit(cache=True)
    def eliminate(x0, a, bm, c, lead):
        """``x_k = z_k + G_k U`` (with ``lead`` leading columns of ``G`` for ``x0`` when
        ``lead = nx``: ``G_0 = [I | 0]``): the recursion of
        :func:`lmpcil.mpc.condense.eliminate_states_numpy`, on the nonzero columns only."""
        batch, n, nx, nu = a.shape[0], a.shape[1], a.shape[3], bm.shape[3]
        z = np.empty((batch, n + 1, nx))
        G = np.zeros((batch, n + 1, nx, lead + n * nu))
        for b in range(batch):
            for i in range(nx):
                z[b, 0, i] = x0[b, i]
            if lead:
                for i in range(nx):
                    G[b, 0, i, i] = 1.0
            for k in range(n):
                width = lead + k * nu
                for i in range(nx):
                    acc = c[b, k, i]
                    for j in range(nx):
                        acc += a[b, k, i, j] * z[b, k, j]
                    z[b, k + 1, i] = acc
                    for j in range(nx):
                        aij = a[b, k, i, j]
                        for col in range(width):
                            G[b, k + 1, i, col] += aij * G[b, k, j, col]
                    for q in range(nu):
                        G[b, k + 1, i, width + q] = bm[b, k, i, q]
        return z, G

    from types import SimpleNamespace

    return SimpleNamespace(eliminate=eliminate)


__all__ = ["kernels"]
