"""Compiled kernels (numba) of the paper's Frenet bicycle: the RK4 step, its Jacobians and a
whole rollout, for the no-autograd paths of the layer (cold rollouts, linearizations of closed
loops and of batches), and the Pacejka plant's step.

Nothing of the models is written again here: the one definition of their formulas
(:mod:`lmpcil.vehicle._formulas`: the bicycle's terms and Jacobian entries, the chain rule of
the RK4 step's Jacobians, the plant's right-hand side, written against the math namespace) is
compiled by numba, with a namespace of compiled ``cos`` / ``sin`` / ...; the helpers those
definitions call by name (``linearize``, ``matmul``, ``matvec``, ``add_identity``,
``tire_forces``, ...) resolve to compiled twins of the same names defined here
(:func:`_here`; the chain rule's, generated entry by entry, work on one point's fixed-size
values). The matrix products sum in index order, so the results equal the NumPy path
to round-off (tested to 1e-13). The curvature is the road's
:class:`~lmpcil.mpc.ops.PiecewiseLinear` table, searched as its ``numpy`` method does.
"""

# ruff: noqa: N806

from __future__ import annotations

import math
import operator
import types
from collections import namedtuple

import numpy as np
from numba import njit
from numba import types as nbtypes
from numba.extending import overload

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
# The chain rule (:func:`~lmpcil.vehicle._formulas.rk4_step_jacobians`) is compiled for one
# point at a time on small fixed-size values, so that nothing is allocated per point and the
# compiler keeps them in registers: a state or a column is a :class:`_Vec` (6 floats), a
# Jacobian a :class:`_Mat` (36 floats, row-major). The formula's ``+`` and ``scalar *`` on
# them and the twins it calls by name (``matmul``, ``matvec``, ``add_identity``) are
# generated entry by entry from one expression each (:func:`_generated`): the operations of
# the array code in its order (sums in index order from 0.0), so the numbers are the same bit
# for bit. The kernels that use them are cached.
_Vec = namedtuple("_Vec", [f"e{i}" for i in range(NX)])  # type: ignore[misc]
_Mat = namedtuple("_Mat", [f"e{i}" for i in range(NX * NX)])  # type: ignore[misc]
_N = NX * NX


def _generated(name: str, args: str, body: list[str]):
    """The plain-Python function ``def name(args): body`` (``body``: its statement lines),
    to be compiled by numba where it is used."""
    src = f"def {name}({args}):\n" + "".join(f"    {line}\n" for line in body)
    namespace = {"_Vec": _Vec, "_Mat": _Mat}
    exec(compile(src, f"<lmpcil.vehicle._frenet_kernels.{name}>", "exec"), namespace)
    return namespace[name]


def _twin(name: str, args: str, cls, entries, compiled: bool = True):
    """The function ``name(args)`` returning the ``cls`` of the expressions ``entries``,
    compiled (plain Python where ``compiled`` is False, as numba's ``overload`` takes it)."""
    fn = _generated(name, args, [f"return {cls.__name__}({', '.join(entries)})"])
    return njit(fn) if compiled else fn


_ENTRIES = {_Vec: range(NX), _Mat: range(_N)}
_add_impl = {
    cls: _twin("add", "a, b", cls, [f"a[{k}] + b[{k}]" for k in ks], compiled=False)
    for cls, ks in _ENTRIES.items()
}
_scale_impl = {
    cls: _twin("scale", "s, a", cls, [f"s * a[{k}]" for k in ks], compiled=False)
    for cls, ks in _ENTRIES.items()
}
# The model's Jacobian ``df/dx`` has fixed zeros: the left factor of every product of the chain
# rule is one (``matmul(j, .)``, ``matvec(j, .)``), so its terms are summed over ``j``'s
# structural nonzeros only, still in index order (a skipped term adds ``0 * b``: the same sum
# for finite ``b``; a NaN or an infinity still reaches the result through the other terms and
# the step's value). The pattern: the dynamic rows' coefficients and the kinematic rows'
# entries, read off their one definition.
_COEFF_KEYS = ((VY, VY), (VY, R), (VY, DELTA), (R, VY), (R, R), (R, DELTA))
_COEFF_FLAT = tuple(i * NX + j for i, j in _COEFF_KEYS)
_JAC_NONZERO = frozenset(_COEFF_KEYS) | {key for key, _ in kinematic_jacobian_items(*[1.0] * 9)}


def _jac_row(a: str, i: int):
    """The structural nonzeros ``(a[i, q], q)`` of row ``i`` of a model Jacobian ``a``."""
    return [(f"{a}[{i * NX + q}]", q) for q in range(NX) if (i, q) in _JAC_NONZERO]


def _sparse_dot(terms) -> str:
    """``0.0 + r_0 * c_0 + ...`` over ``terms`` ``(r, c)``: the array kernels' order."""
    return "0.0" + "".join(f" + {r} * {c}" for r, c in terms)


matmul = _twin(
    "matmul",
    "a, b",
    _Mat,
    [
        _sparse_dot([(r, f"b[{q * NX + c}]") for r, q in _jac_row("a", i)])
        for i in range(NX)
        for c in range(NX)
    ],
)
matvec = _twin(
    "matvec",
    "a, v",
    _Vec,
    [_sparse_dot([(r, f"v[{q}]") for r, q in _jac_row("a", i)]) for i in range(NX)],
)
add_identity = _twin(
    "add_identity",
    "a",
    _Mat,
    [f"a[{k}] + 1.0" if k % (NX + 1) == 0 else f"a[{k}]" for k in range(_N)],
)
_vec_of = _twin("vec_of", "x", _Vec, [f"x[{k}]" for k in range(NX)])
_mat_of = _twin("mat_of", "x", _Mat, [f"x[{k}]" for k in range(_N)])
_vec_at = _twin("vec_at", "x, e", _Vec, [f"x[e, {k}]" for k in range(NX)])
_put_vec = njit(inline="always")(
    _generated("put_vec", "out, e, v", [f"out[e, {k}] = v[{k}]" for k in range(NX)])
)
_put_mat = njit(inline="always")(
    _generated("put_mat", "out, e, a", [f"out[e, {k // NX}, {k % NX}] = a[{k}]" for k in range(_N)])
)


def _cls_of(typ):
    """The :class:`_Vec` / :class:`_Mat` a numba type stands for, or None."""
    if isinstance(typ, nbtypes.NamedUniTuple) and typ.instance_class in _ENTRIES:
        return typ.instance_class
    return None


@overload(operator.add, inline="always")
def _add(a, b):
    """``a + b`` entry by entry for two :class:`_Vec` or two :class:`_Mat`."""
    cls = _cls_of(a)
    return _add_impl[cls] if cls is not None and _cls_of(b) is cls else None


@overload(operator.mul, inline="always")
def _mul(s, a):
    """``s * a`` entry by entry for a float ``s`` and a :class:`_Vec` or :class:`_Mat`."""
    cls = _cls_of(a)
    return _scale_impl[cls] if cls is not None and isinstance(s, nbtypes.Float) else None


@njit(cache=True, inline="always")
def linearize(z, ctx):
    """``(f, df/dx)`` at one point ``z``: a :class:`_Vec` and a :class:`_Mat`; ``ctx``:
    ``(rate, coeffs (6,), vx, table, jac)``, ``jac`` a scratch ``(36,)`` array."""
    rate, c, vx, table, jac = ctx
    vy, d = z[VY], z[D]
    kappa, dkappa = _curvature(z[S], table[0], table[1], table[2], table[3][0])
    parts, s_dot, den, cth, sth = _terms(vy, z[R], d, z[TH], z[DELTA], rate, kappa, c, vx, _OPS)
    jac[:] = 0.0
    for i in range(6):  # the dynamic rows: the bicycle's coefficients, in _COEFF_KEYS' order
        jac[_COEFF_FLAT[i]] = c[i]
    for key, v in _items(vy, d, kappa, dkappa, s_dot, den, cth, sth, vx):
        jac[key[0] * NX + key[1]] = v
    return _vec_of(parts), _mat_of(jac)


rk4_step_jacobians = _here(_formulas.rk4_step_jacobians)


@njit(cache=True)
def step_jacobians_many(x, rate, coeffs, vx, h, table):
    """``(x_next, A, B)`` of the RK4 step at ``x`` ``(M, 6)``: ``(M, 6)``, ``(M, 6, 6)``,
    ``(M, 6)`` (``B``'s one column), by :func:`~lmpcil.vehicle._formulas.rk4_step_jacobians`
    point by point; ``coeffs`` as in :func:`step_many`."""
    m = x.shape[0]
    xn = np.empty((m, NX))
    A = np.empty((m, NX, NX))
    Bm = np.empty((m, NX))
    jac = np.empty(_N)  # linearize's scratch
    unit = np.zeros(NX)
    unit[DELTA] = 1.0
    ju = _vec_of(unit)  # df/du = e_delta
    for e in range(m):
        q = e if coeffs.shape[0] > 1 else 0
        c = (coeffs[q, 0], coeffs[q, 1], coeffs[q, 2], coeffs[q, 3], coeffs[q, 4], coeffs[q, 5])
        xe, ae, be = rk4_step_jacobians(_vec_at(x, e), h, (rate[e], c, vx, table, jac), ju)
        _put_vec(xn, e, xe)
        _put_mat(A, e, ae)
        _put_vec(Bm, e, be)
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
