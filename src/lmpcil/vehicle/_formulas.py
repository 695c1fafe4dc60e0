"""The formulas of the paper's car models, written once against the math namespace ``mx``.

The Frenet bicycle's derivative terms and the entries of its Jacobian
(:class:`~lmpcil.vehicle.model.FrenetBicycle`), the chain rule of its RK4 step's Jacobians,
and the Pacejka plant's tire forces, actuator and right-hand side
(:class:`~lmpcil.vehicle.pacejka.NonlinearPlant`, its numbers by name in
:class:`PlantConstants`): plain arithmetic, ``mx`` functions and the few helpers defined
here, so that torch, NumPy, CasADi and numba (the compiled kernels of
:mod:`lmpcil.vehicle._frenet_kernels`, where each helper called by name has a compiled twin
of the same name) all evaluate the same definitions.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from ..paper import TH, VY, D, R, S


class PlantConstants(NamedTuple):
    """The Pacejka plant's numbers by name (:attr:`NonlinearPlant.constants`), as the formulas
    read them; a tuple of floats, so that numba compiles the formulas that take it."""

    m: float
    iz: float
    lf: float
    lr: float
    cf: float
    cr: float
    vx: float
    peak_f: float
    peak_r: float
    shape: float  # the magic formula's C
    curvature: float  # the magic formula's E
    steer_lag_s: float
    delta_max: float
    delta_rate_max: float
    saturate: float  # 1.0: apply the actuator limits, 0.0: not


def frenet_bicycle_terms(vy, r, d, th, delta, delta_dot, kappa, coeffs, vx, mx):
    """The six components of ``x_dot`` and ``(s_dot, 1 - kappa d, cos th, sin th)``.

    The one definition of the model's formulas: written against the math namespace ``mx``
    (:mod:`lmpcil.mpc.ops`), so the torch model, its analytic Jacobians and the NLP layer's
    CasADi transcription all evaluate this same function.
    """
    a11, a12, b1, a21, a22, b2 = coeffs
    cth, sth = mx.cos(th), mx.sin(th)
    den = 1.0 - kappa * d
    s_dot = (vx * cth - vy * sth) / den
    parts = (
        a11 * vy + a12 * r + b1 * delta,
        a21 * vy + a22 * r + b2 * delta,
        s_dot,
        vx * sth + vy * cth,
        r - kappa * s_dot,
        delta_dot,
    )
    return parts, s_dot, den, cth, sth


def kinematic_jacobian_items(vy, d, kappa, dkappa, s_dot, den, cth, sth, vx):
    """The nonzero entries of the ``s``, ``d``, ``th`` rows of ``df/dx``, as ``((row, col),
    value)`` pairs.

    Plain arithmetic on the terms of :func:`frenet_bicycle_terms` (``dkappa`` is the slope of
    the piecewise-linear curvature); the torch and NumPy Jacobians and the compiled kernels
    (:mod:`lmpcil.vehicle._frenet_kernels`) all assemble these.
    """
    ds_dvy = -sth / den
    ds_dth = (-vx * sth - vy * cth) / den
    ds_dd = s_dot * kappa / den
    ds_ds = s_dot * d * dkappa / den
    return (
        ((S, VY), ds_dvy),
        ((S, S), ds_ds),
        ((S, D), ds_dd),
        ((S, TH), ds_dth),
        ((D, VY), cth),
        ((D, TH), vx * cth - vy * sth),
        ((TH, VY), -kappa * ds_dvy),
        ((TH, R), 1.0),
        ((TH, S), -dkappa * s_dot - kappa * ds_ds),
        ((TH, D), -kappa * ds_dd),
        ((TH, TH), -kappa * ds_dth),
    )


def kinematic_jacobian_entries(vy, d, kappa, dkappa, s_dot, den, cth, sth, vx):
    """:func:`kinematic_jacobian_items` as a dict ``{(row, col): value}``."""
    return dict(kinematic_jacobian_items(vy, d, kappa, dkappa, s_dot, den, cth, sth, vx))


def _pacejka(alpha, stiffness, peak, shape, curvature, mx):
    b = stiffness / (shape * peak)
    ba = b * alpha
    return peak * mx.sin(shape * mx.atan(ba - curvature * (ba - mx.atan(ba))))


def tire_forces(vy, r, delta, vx, c, mx):
    """Front and rear axle forces from components at the wheel angle ``delta``; ``c``:
    :class:`PlantConstants`, ``vx`` its speed as the namespace needs it (a tensor in torch)."""
    alpha_f = delta - mx.atan2(vy + c.lf * r, vx)
    alpha_r = -mx.atan2(vy - c.lr * r, vx)
    fyf = _pacejka(alpha_f, c.cf, c.peak_f, c.shape, c.curvature, mx)
    fyr = _pacejka(alpha_r, c.cr, c.peak_r, c.shape, c.curvature, mx)
    return fyf, fyr


def steering_actuator(cmd, act, rate, c):
    """The steer-lag rule, the one place it is written: ``(wheel angle, d act / dt)``.

    With a lag (``c.steer_lag_s > 0``) the wheel follows the command ``cmd`` by a first-order
    lag and the tires see ``act``; with an ideal actuator they see ``cmd`` and ``act`` only
    follows it at the commanded ``rate`` (a step reports it as ``cmd``, :func:`wheel_angle`).
    """
    if c.steer_lag_s > 0:
        return act, (cmd - act) / c.steer_lag_s
    return cmd, rate


def wheel_angle(cmd, act, c):
    """The wheel angle the tires see (:func:`steering_actuator`)."""
    return steering_actuator(cmd, act, cmd, c)[0]


def saturated_rate(rate, cmd, c, mx):
    """The actuator's steering-rate limits (when ``c.saturate`` is set): clamped to
    ``+-delta_rate_max`` and to 0 in the direction beyond ``+-delta_max``."""
    if c.saturate == 0.0:
        return rate
    zero = cmd * 0.0
    hi = mx.where(cmd >= c.delta_max, zero, zero + c.delta_rate_max)
    lo = mx.where(cmd <= -c.delta_max, zero, zero - c.delta_rate_max)
    return mx.maximum(mx.minimum(rate, hi), lo)


def plant_rhs(comps, rate, kappa, vx_tire, c, mx):
    """The seven derivative components from the state's components, in namespace ``mx``: the
    one definition of the plant's equations (torch and NumPy evaluate it, and numba compiles
    it for the plant's no-grad step). ``c``: :class:`PlantConstants`; ``vx_tire``: its speed
    as :func:`tire_forces` takes it."""
    m, iz, lf, lr, vx = c.m, c.iz, c.lf, c.lr, c.vx
    vy, r, _s, d, th, cmd, act = comps
    delta = wheel_angle(cmd, act, c)
    fyf, fyr = tire_forces(vy, r, delta, vx_tire, c, mx)
    cos_delta = mx.cos(delta)
    cth, sth = mx.cos(th), mx.sin(th)
    s_dot = (vx * cth - vy * sth) / (1.0 - kappa * d)
    delta_dot = steering_actuator(cmd, act, rate, c)[1]  # (after the forces: autograd's order)
    return (
        (fyf * cos_delta + fyr) / m - vx * r,
        (lf * fyf * cos_delta - lr * fyr) / iz,
        s_dot,
        vx * sth + vy * cth,
        r - kappa * s_dot,
        rate,
        delta_dot,
    )


# ------------------------------------------------------------------ RK4 step sensitivities
def linearize(z, ctx):
    """The model's ``(f(z), df/dz)`` at a stage point ``z`` (batched): in torch and NumPy the
    callable ``ctx[0]`` (given ``ctx``); the compiled kernels define their own twin."""
    return ctx[0](z, ctx)


def matmul(a, b):
    """Batched matrix product ``a @ b`` (torch or NumPy)."""
    return a @ b


def matvec(a, v):
    """Batched matrix-vector product: ``(..., n, m) x (..., m) -> (..., n)``."""
    if isinstance(a, np.ndarray):
        return np.einsum("...ij,...j->...i", a, v)
    return (a @ v.unsqueeze(-1)).squeeze(-1)


def add_identity(a):
    """``a + I`` for batched square matrices (a NumPy ``a``, a temporary, is changed in place)."""
    n = a.shape[-1]
    if isinstance(a, np.ndarray):
        idx = np.arange(n)
        a[..., idx, idx] += 1.0
        return a
    return torch.eye(n, dtype=a.dtype, device=a.device) + a


def rk4_step_jacobians(x, h, ctx, ju):
    """One classical RK4 step of ``h`` and its Jacobians, by the chain rule through the four
    stages: the one definition (torch and NumPy evaluate it on batches, numba compiles it for
    one point on fixed-size tuples, with ``+``, ``*`` and the helpers generated entry by entry).

    ``x`` ``(..., n)``; :func:`linearize` ``(z, ctx)`` gives ``f`` and ``df/dx`` at each stage
    point; ``ju`` ``(..., n)`` is ``df/du`` of the one input, the same at every stage (it
    enters with a constant gain). With ``dk_1 = J_1`` and ``dk_i = J_i (I + c_i h dk_{i-1})``
    (``c = 1/2, 1/2, 1``), written ``J_i + c_i h J_i dk_{i-1}``, returns ``x_next``,
    ``A = I + h/6 (dk_1 + 2 dk_2 + 2 dk_3 + dk_4)`` and ``B`` likewise from the ``dk_u``
    ``(..., n)``.
    """
    k1, j1 = linearize(x, ctx)
    k2, j2 = linearize(x + 0.5 * h * k1, ctx)
    k3, j3 = linearize(x + 0.5 * h * k2, ctx)
    k4, j4 = linearize(x + h * k3, ctx)
    dk2x = j2 + 0.5 * h * matmul(j2, j1)
    dk3x = j3 + 0.5 * h * matmul(j3, dk2x)
    dk4x = j4 + h * matmul(j4, dk3x)
    dk2u = 0.5 * h * matvec(j2, ju) + ju
    dk3u = 0.5 * h * matvec(j3, dk2u) + ju
    dk4u = h * matvec(j4, dk3u) + ju
    x_next = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    a = add_identity((h / 6.0) * (j1 + 2.0 * dk2x + 2.0 * dk3x + dk4x))
    b = (h / 6.0) * (ju + 2.0 * dk2u + 2.0 * dk3u + dk4u)
    return x_next, a, b
