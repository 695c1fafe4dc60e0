"""Compiled kernels (numba) of the paper's Frenet bicycle: the RK4 step, its Jacobians and a
whole rollout, for the no-autograd paths of the layer (cold rollouts, linearizations of closed
loops and of batches).

Nothing of the model is written again here: :func:`~lmpcil.vehicle.model.frenet_bicycle_terms`
and :func:`~lmpcil.vehicle.model.kinematic_jacobian_items`, the one definition of its
formulas (written against the math namespace), are compiled by numba with a namespace of
compiled ``cos`` / ``sin``; the RK4 stages and their chain rule follow
``FrenetBicycle._step_jacobians_numpy`` operation for operation, so the results equal the NumPy
path to round-off (tested to 1e-13). The curvature is the road's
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
from ._formulas import frenet_bicycle_terms, kinematic_jacobian_items, saturated_rate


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
    """``out = f(z)`` and the terms its Jacobian needs."""
    kappa, dkappa = _curvature(z[S], table[0], table[1], table[2], table[3][0])
    parts, s_dot, den, cth, sth = _terms(
        z[VY], z[R], z[D], z[TH], z[DELTA], rate, kappa, coeffs, vx, _OPS
    )
    for i in range(NX):
        out[i] = parts[i]
    return z[VY], z[D], kappa, dkappa, s_dot, den, cth, sth


@njit(cache=True)
def _stage_jacobian(terms, coeffs, vx, jac):
    a11, a12, b1, a21, a22, b2 = coeffs
    jac[:, :] = 0.0
    jac[VY, VY], jac[VY, R], jac[VY, DELTA] = a11, a12, b1
    jac[R, VY], jac[R, R], jac[R, DELTA] = a21, a22, b2
    items = _items(
        terms[0], terms[1], terms[2], terms[3], terms[4], terms[5], terms[6], terms[7], vx
    )
    for key, v in items:
        jac[key[0], key[1]] = v


@njit(cache=True)
def _chain(out, j, alpha, dk):
    """``out = j + alpha j @ dk`` (6 x 6, no temporaries)."""
    for i in range(NX):
        for c in range(NX):
            acc = 0.0
            for q in range(NX):
                acc += j[i, q] * dk[q, c]
            out[i, c] = j[i, c] + alpha * acc


@njit(cache=True)
def _chain_u(out, j, alpha, du):
    """``out = alpha j @ du + e_delta``."""
    for i in range(NX):
        acc = 0.0
        for q in range(NX):
            acc += j[i, q] * du[q]
        out[i] = alpha * acc
    out[DELTA] += 1.0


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


@njit(cache=True)
def step_jacobians_many(x, rate, coeffs, vx, h, table):
    """``(x_next, A, B)`` of the RK4 step at ``x`` ``(M, 6)``: ``(M, 6)``, ``(M, 6, 6)``,
    ``(M, 6)`` (``B``'s one column), by the chain rule through the four stages; ``coeffs`` as in
    :func:`step_many`."""
    m = x.shape[0]
    xn = np.empty((m, NX))
    A = np.empty((m, NX, NX))
    Bm = np.empty((m, NX))
    k1, k2, k3, k4, z = np.empty(NX), np.empty(NX), np.empty(NX), np.empty(NX), np.empty(NX)
    j1, j2, j3, j4 = np.empty((NX, NX)), np.empty((NX, NX)), np.empty((NX, NX)), np.empty((NX, NX))
    dk1x, dk2x, dk3x, dk4x = (
        np.empty((NX, NX)),
        np.empty((NX, NX)),
        np.empty((NX, NX)),
        np.empty((NX, NX)),
    )
    dk1u, dk2u, dk3u, dk4u = np.zeros(NX), np.zeros(NX), np.zeros(NX), np.zeros(NX)
    for e in range(m):
        q = e if coeffs.shape[0] > 1 else 0
        c = (coeffs[q, 0], coeffs[q, 1], coeffs[q, 2], coeffs[q, 3], coeffs[q, 4], coeffs[q, 5])
        xe = x[e]
        r = rate[e]
        t1 = _f(xe, r, c, vx, table, k1)
        _stage_jacobian(t1, c, vx, j1)
        for i in range(NX):
            z[i] = xe[i] + 0.5 * h * k1[i]
        t2 = _f(z, r, c, vx, table, k2)
        _stage_jacobian(t2, c, vx, j2)
        for i in range(NX):
            z[i] = xe[i] + 0.5 * h * k2[i]
        t3 = _f(z, r, c, vx, table, k3)
        _stage_jacobian(t3, c, vx, j3)
        for i in range(NX):
            z[i] = xe[i] + h * k3[i]
        t4 = _f(z, r, c, vx, table, k4)
        _stage_jacobian(t4, c, vx, j4)
        dk1x[:, :] = j1
        _chain(dk2x, j2, 0.5 * h, dk1x)
        _chain(dk3x, j3, 0.5 * h, dk2x)
        _chain(dk4x, j4, h, dk3x)
        dk1u[:] = 0.0
        dk1u[DELTA] = 1.0
        _chain_u(dk2u, j2, 0.5 * h, dk1u)
        _chain_u(dk3u, j3, 0.5 * h, dk2u)
        _chain_u(dk4u, j4, h, dk3u)
        for i in range(NX):
            xn[e, i] = xe[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            Bm[e, i] = (h / 6.0) * (dk1u[i] + 2.0 * dk2u[i] + 2.0 * dk3u[i] + dk4u[i])
            for j in range(NX):
                A[e, i, j] = (h / 6.0) * (
                    dk1x[i, j] + 2.0 * dk2x[i, j] + 2.0 * dk3x[i, j] + dk4x[i, j]
                )
            A[e, i, i] += 1.0
    return xn, A, Bm


def _here(fn):
    """``fn``'s code with this module's globals, compiled: the plain-Python helpers it calls
    by name resolve to their compiled twins defined here under the same names (the function's
    code stays the one definition). Each twin must be bound here under ``fn``'s own name, so
    that numba can cache the kernels that call it."""
    return njit(cache=True)(types.FunctionType(fn.__code__, globals(), fn.__name__))


_pacejka = _here(_formulas._pacejka)
tire_forces = _here(_formulas.tire_forces)
plant_rhs = _here(_formulas.plant_rhs)
_saturated = njit(cache=True)(saturated_rate)


@njit(cache=True)
def _plant_f(z, rate_cmd, c, table, out):
    kappa, _ = _curvature(z[S], table[0], table[1], table[2], table[3][0])
    comps = (z[0], z[1], z[2], z[3], z[4], z[5], z[6])
    rate = _saturated(rate_cmd, z[5], c, _OPS)
    delta = z[6] if c[11] > 0 else z[5]
    forces = tire_forces(z[0], z[1], delta, c[6], c, _OPS)
    parts = plant_rhs(comps, rate, kappa, forces, c, _OPS)
    for i in range(7):
        out[i] = parts[i]


@njit(cache=True)
def plant_step_many(xp, rate_cmd, c, dt, substeps, table):
    """``substeps`` RK4 substeps of the Pacejka plant (:func:`~lmpcil.vehicle._formulas.plant_rhs`,
    ``c`` its constants) over ``dt`` for ``xp`` ``(M, 7)`` under ``rate_cmd`` ``(M,)``."""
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
        if c[11] <= 0.0:
            x[6] = x[5]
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
