"""Compiled kernels of the layer's no-autograd paths (numba, when it is installed).

The layer itself needs only torch, NumPy and SciPy (plus the QP solvers); where numba is
importable (it is a dependency of the full package) these loops replace their NumPy
counterparts, with the same arithmetic. :func:`kernels` returns None without numba. The
kernels themselves are in :mod:`lmpcil.mpc._kernels_jit`, at module level (numba's disk cache
then serves them to every later process), imported on the first call of :func:`kernels`.
"""

from __future__ import annotations

from functools import cache
from typing import Any

#: The kernels :func:`kernels` holds (the names in :mod:`lmpcil.mpc._kernels_jit`).
NAMES = (
    "eliminate",
    "nonlinear_rows",
    "kkt_range_space",
    "round_checks",
    "optimality_error",
    "cost_hg",
    "cost_hg_vjp",
    "cost_g_vjp",
    "cost_h_outer_vjp",
    "warm_qp",
    "warm_plan",
    "daqp_accept",
)


@cache
def kernels() -> Any:
    """The compiled kernels (a namespace), or None where numba cannot be imported."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return None
    from types import SimpleNamespace

    from . import _kernels_jit

    return SimpleNamespace(**{name: getattr(_kernels_jit, name) for name in NAMES})


__all__ = ["NAMES", "kernels"]
