"""The formulas of the paper's car models, written once against the math namespace ``mx``.

The Frenet bicycle's derivative terms and the entries of its Jacobian
(:class:`~lmpcil.vehicle.model.FrenetBicycle`), and the Pacejka plant's tire forces,
actuator limits and right-hand side (:class:`~lmpcil.vehicle.pacejka.NonlinearPlant`): plain
arithmetic and ``mx`` functions, so that torch, NumPy, CasADi and numba (the compiled
kernels of :mod:`lmpcil.vehicle._frenet_kernels`) all evaluate the same definitions.
"""

from __future__ import annotations

from ..paper import TH, VY, D, R, S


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
    """Front and rear axle forces from components; ``c``: :attr:`NonlinearPlant.constants`."""
    lf, lr, cf, cr = c[2], c[3], c[4], c[5]
    alpha_f = delta - mx.atan2(vy + lf * r, vx)
    alpha_r = -mx.atan2(vy - lr * r, vx)
    fyf = _pacejka(alpha_f, cf, c[7], c[9], c[10], mx)
    fyr = _pacejka(alpha_r, cr, c[8], c[9], c[10], mx)
    return fyf, fyr


def saturated_rate(rate, cmd, c, mx):
    """The actuator's steering-rate limits (when ``c[14]``, saturate, is set): clamped to
    ``+-delta_rate_max`` and to 0 in the direction beyond ``+-delta_max``."""
    if c[14] == 0.0:
        return rate
    delta_max, rate_max = c[12], c[13]
    zero = cmd * 0.0
    hi = mx.where(cmd >= delta_max, zero, zero + rate_max)
    lo = mx.where(cmd <= -delta_max, zero, zero - rate_max)
    return mx.maximum(mx.minimum(rate, hi), lo)


def plant_rhs(comps, rate, kappa, forces, c, mx):
    """The seven derivative components from the state's components and the axle forces
    (:func:`tire_forces` at the wheel angle), in namespace ``mx``: the one definition of the
    plant's equations (torch and NumPy evaluate it, and numba compiles it for the plant's
    no-grad step). ``c``: :attr:`NonlinearPlant.constants`."""
    m, iz, lf, lr, vx, lag = c[0], c[1], c[2], c[3], c[6], c[11]
    vy, r, _s, d, th, cmd, act = comps
    delta = act if lag > 0 else cmd
    fyf, fyr = forces
    cos_delta = mx.cos(delta)
    cth, sth = mx.cos(th), mx.sin(th)
    s_dot = (vx * cth - vy * sth) / (1.0 - kappa * d)
    delta_dot = (cmd - act) / lag if lag > 0 else rate
    return (
        (fyf * cos_delta + fyr) / m - vx * r,
        (lf * fyf * cos_delta - lr * fyr) / iz,
        s_dot,
        vx * sth + vy * cth,
        r - kappa * s_dot,
        rate,
        delta_dot,
    )
