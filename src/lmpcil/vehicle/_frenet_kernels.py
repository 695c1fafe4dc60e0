"""Compiled kernels (numba) of the paper's Frenet bicycle: the RK4 step, its Jacobians and a
whole rollout, for the no-autograd paths of the layer (cold rollouts, linearizations of closed
loops and of batches), and the Pacejka plant's step.

Nothing of the models is written again here: the one definition of their formulas
(:mod:`lmpcil.vehicle._formulas`: the bicycle's terms and Jacobian entries, the chain rule of
the RK4 step's Jacobians, the plant's right-hand side, written against the math namespace) is
compiled by numba, with a namespace of compiled ``cos`` / ``sin`` / ...; the helpers those
definitions call by name (``linearize``, ``matmul``, ``matvec``, ``add_identity``,
``tire_forces``, ...) resolve to compiled twins of the same names defined here
(:func:`_here`). The matrix products sum in index order, so the results equal the NumPy path
to round-off (tested to 1e-13). The curvature is the road's
:class:`~lmpcil.mpc.ops.PiecewiseLinear` table, searched as its ``numpy`` method does.
"""

# ruff: noqa: N806

from __future__ import annotations

import math
import types
from collections import namedtuple

import numpy as np
from numba import njit

from ..paper import DELTA, NX, TH, VY, D, R, S
from . import _formulas
from ._formulas import frenet_bicycle_terms, kinematic_jacobian_items


@njit(cache=True)
def _cos(x):
    return math.cos(x)


@njit(cache=True)
def _sin(x):
    return math.sin(x)


@njit(cache=True)
def _atan(x):
    return math.atan(x)


@njit(cache=True)
def _atan2(y, x):
    return math.atan2(y, x)


@njit(cache=True)
def _where(cond, a, b):
    return a if cond else b


@njit(cache=True)
def _minimum(a, b):
    return min(a, b)


@njit(cache=True)
def _maximum(a, b):
    return max(a, b)


_Ops = namedtuple("_Ops", "cos sin atan atan2 where minimum maximum")
_OPS = _Ops(_cos, _sin, _atan, _atan2, _where, _minimum, _maximum)
_terms = njit(cache=True)(frenet_bicycle_terms)
_items = njit(cache=True)(kinematic_jacobian_items)


@njit(cache=True)
def _curvature(s, breaks, intercept, slope, period):
    """``(kappa(s), dkappa/ds)``: the piece right of ``s`` (``np.searchsorted(side="right")``)."""
    sm = s - period * math.floor(s / period) if period > 0.0 else s
    if period > 0.0 and sm >= period:  # round-off of the floor at the upper end
        sm -= period
    i = np.searchsorted(breaks, sm, side="right")
    return intercept[i] + slope[i] * sm, slope[i]


@njit(cache=True)
def _f(z, rate, coeffs, vx, table, out):
    """``out = f(z)``."""
    kappa, _ = _curvature(z[S], table[0], table[1], table[2], table[3][0])
    parts = _terms(z[VY], z[R], z[D], z[TH], z[DELTA], rate, kappa, coeffs, vx, _OPS)[0]
    for i in range(NX):
        out[i] = parts[i]


@njit(cache=True)
def step_many(x, rate, coeffs, vx, h, table):
    """RK4 steps of ``x`` ``(M, 6)`` under ``rate`` ``(M,)``; ``coeffs`` ``(M, 6)`` or ``(1, 6)``
    (the same for all)."""
    m = x.shape[0]
    out = np.empty((m, NX))
    k1, k2, k3, k4, z = np.empty(NX), np.empty(NX), np.empty(NX), np.empty(NX), np.empty(NX)
    for e in range(m):
        q = e if coeffs.shape[0] > 1 else 0
        c = (coeffs[q, 0], coeffs[q, 1], coeffs[q, 2], coeffs[q, 3], coeffs[q, 4], coeffs[q, 5])
        xe = x[e]
        _f(xe, rate[e], c, vx, table, k1)
        for i in range(NX):
            z[i] = xe[i] + 0.5 * h * k1[i]
        _f(z, rate[e], c, vx, table, k2)
        for i in range(NX):
            z[i] = xe[i] + 0.5 * h * k2[i]
        _f(z, rate[e], c, vx, table, k3)
        for i in range(NX):
            z[i] = xe[i] + h * k3[i]
        _f(z, rate[e], c, vx, table, k4)
        for i in range(NX):
            out[e, i] = xe[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    return out


@njit(cache=True)
def rollout(x0, rates, coeffs, vx, h, table):
    """States ``(B, T+1, 6)`` from ``x0`` ``(B, 6)`` under ``rates`` ``(B, T)``; ``coeffs``
    as in :func:`step_many` (per element, or one row for all), the same at every step."""
    b, t = rates.shape
    out = np.empty((b, t + 1, NX))
    out[:, 0] = x0
    for k in range(t):
        out[:, k + 1] = step_many(
            np.ascontiguousarray(out[:, k]), np.ascontiguousarray(rates[:, k]), coeffs, vx, h, table
        )
    return out


def _here(fn):
    """``fn``'s code with this module's globals, compiled: the plain-Python helpers it calls
    by name resolve to their compiled twins defined here under the same names (the function's
    code stays the one definition). Each twin must be bound here under ``fn``'s own name, so
    that numba can cache the kernels that call it."""
    return njit(cache=True)(types.FunctionType(fn.__code__, globals(), fn.__name__))


# ------------------------------------------------------------------ RK4 step sensitivities
@njit(cache=True)
def linearize(z, ctx):
    """``(f, df/dx)`` ``(M, 6)``, ``(M, 6, 6)`` at the points ``z`` ``(M, 6)``; ``ctx``:
    ``(rate (M,), coeffs (M or 1, 6), vx, table)``."""
    rate, coeffs, vx, table = ctx
    m = z.shape[0]
    k = np.empty((m, NX))
    jac = np.zeros((m, NX, NX))
    for e in range(m):
        q = e if coeffs.shape[0] > 1 else 0
        c = (coeffs[q, 0], coeffs[q, 1], coeffs[q, 2], coeffs[q, 3], coeffs[q, 4], coeffs[q, 5])
        vy, d = z[e, VY], z[e, D]
        kappa, dkappa = _curvature(z[e, S], table[0], table[1], table[2], table[3][0])
        parts, s_dot, den, cth, sth = _terms(
            vy, z[e, R], d, z[e, TH], z[e, DELTA], rate[e], kappa, c, vx, _OPS
        )
        for i in range(NX):
            k[e, i] = parts[i]
        jac[e, VY, VY], jac[e, VY, R], jac[e, VY, DELTA] = c[0], c[1], c[2]
        jac[e, R, VY], jac[e, R, R], jac[e, R, DELTA] = c[3], c[4], c[5]
        for key, v in _items(vy, d, kappa, dkappa, s_dot, den, cth, sth, vx):
            jac[e, key[0], key[1]] = v
    return k, jac


@njit(cache=True)
def matmul(a, b):
    """``a @ b`` for ``(M, 6, 6)`` stacks, summed in index order."""
    out = np.empty((a.shape[0], NX, NX))
    for e in range(a.shape[0]):
        for i in range(NX):
            for c in range(NX):
                acc = 0.0
                for q in range(NX):
                    acc += a[e, i, q] * b[e, q, c]
                out[e, i, c] = acc
    return out


@njit(cache=True)
def matvec(a, v):
    """``a @ v`` for a ``(M, 6, 6)`` and a ``(M, 6)`` stack, summed in index order."""
    out = np.empty((a.shape[0], NX))
    for e in range(a.shape[0]):
        for i in range(NX):
            acc = 0.0
            for q in range(NX):
                acc += a[e, i, q] * v[e, q]
            out[e, i] = acc
    return out


@njit(cache=True)
def add_identity(a):
    """``a + I`` in place for a ``(M, 6, 6)`` stack."""
    for e in range(a.shape[0]):
        for i in range(NX):
            a[e, i, i] += 1.0
    return a


rk4_step_jacobians = _here(_formulas.rk4_step_jacobians)
_CHUNK = 32  # points per call of the chain rule: its temporaries stay in the cache


@njit(cache=True)
def step_jacobians_many(x, rate, coeffs, vx, h, table):
    """``(x_next, A, B)`` of the RK4 step at ``x`` ``(M, 6)``: ``(M, 6)``, ``(M, 6, 6)``,
    ``(M, 6)`` (``B``'s one column), by :func:`~lmpcil.vehicle._formulas.rk4_step_jacobians`;
    ``coeffs`` as in :func:`step_many`."""
    m = x.shape[0]
    xn = np.empty((m, NX))
    A = np.empty((m, NX, NX))
    Bm = np.empty((m, NX))
    for lo in range(0, m, _CHUNK):
        hi = min(m, lo + _CHUNK)
        co = coeffs[lo:hi] if coeffs.shape[0] > 1 else coeffs
        ju = np.zeros((hi - lo, NX))  # df/du = e_delta
        ju[:, DELTA] = 1.0
        out = rk4_step_jacobians(x[lo:hi], h, (rate[lo:hi], co, vx, table), ju)
        xn[lo:hi], A[lo:hi], Bm[lo:hi] = out
    return xn, A, Bm


# ------------------------------------------------------------------ the Pacejka plant
_pacejka = _here(_formulas._pacejka)
tire_forces = _here(_formulas.tire_forces)
steering_actuator = _here(_formulas.steering_actuator)
wheel_angle = _here(_formulas.wheel_angle)
plant_rhs = _here(_formulas.plant_rhs)
saturated_rate = _here(_formulas.saturated_rate)


@njit(cache=True)
def _plant_f(z, rate_cmd, c, table, out):
    kappa, _ = _curvature(z[S], table[0], table[1], table[2], table[3][0])
    comps = (z[0], z[1], z[2], z[3], z[4], z[5], z[6])
    rate = saturated_rate(rate_cmd, z[5], c, _OPS)
    parts = plant_rhs(comps, rate, kappa, c.vx, c, _OPS)
    for i in range(7):
        out[i] = parts[i]


@njit(cache=True)
def plant_step_many(xp, rate_cmd, c, dt, substeps, table):
    """``substeps`` RK4 substeps of the Pacejka plant (:func:`~lmpcil.vehicle._formulas.plant_rhs`,
    ``c`` its :class:`~lmpcil.vehicle._formulas.PlantConstants`) over ``dt`` for ``xp``
    ``(M, 7)`` under ``rate_cmd`` ``(M,)``."""
    m = xp.shape[0]
    out = np.empty((m, 7))
    h = dt / substeps
    k1, k2, k3, k4, z, x = (
        np.empty(7),
        np.empty(7),
        np.empty(7),
        np.empty(7),
        np.empty(7),
        np.empty(7),
    )
    for e in range(m):
        x[:] = xp[e]
        for _ in range(substeps):
            _plant_f(x, rate_cmd[e], c, table, k1)
            for i in range(7):
                z[i] = x[i] + 0.5 * h * k1[i]
            _plant_f(z, rate_cmd[e], c, table, k2)
            for i in range(7):
                z[i] = x[i] + 0.5 * h * k2[i]
            _plant_f(z, rate_cmd[e], c, table, k3)
            for i in range(7):
                z[i] = x[i] + h * k3[i]
            _plant_f(z, rate_cmd[e], c, table, k4)
            for i in range(7):
                x[i] = x[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        x[6] = wheel_angle(x[5], x[6], c)  # an ideal actuator reports delta_cmd
        out[e] = x
    return out


def table_arrays(table) -> tuple:
    """A :class:`~lmpcil.mpc.ops.PiecewiseLinear` as the kernels' ``table`` argument."""
    period = np.array([table.period if table.period is not None else -1.0])
    return (
        np.ascontiguousarray(table.breaks),
        np.ascontiguousarray(table.intercept),
        np.ascontiguousarray(table.slope),
        period,
    )


__all__ = ["plant_step_many", "rollout", "step_jacobians_many", "step_many", "table_arrays"]
