"""Vehicle parameters and the MPC's model: a Frenet-frame linear-tire dynamic bicycle.

Conventions (used everywhere in lmpcil and in its data files)
-------------------------------------------------------------
* ``s`` [m]: arc length along the track centerline.
* ``d`` [m]: lateral offset from the centerline, **positive to the left**.
* ``th`` [rad]: heading error ``psi - psi_road(s)``, **positive counter-clockwise**.
* ``kappa`` [1/m]: centerline curvature, **positive for a left turn**.
* ``vy`` [m/s]: body-frame lateral velocity, positive to the left; ``r`` [rad/s]: yaw rate,
  positive counter-clockwise; ``delta`` [rad]: front-wheel steering angle, positive to the left.

State ``x = (vy, r, s, d, th, delta)`` (index constants :data:`VY`, :data:`R`, :data:`S`,
:data:`D`, :data:`TH`, :data:`DELTA`), input ``u = (delta_dot,)`` [rad/s]. Longitudinal speed
``vx`` is constant (50 km/h by default). The continuous dynamics are

.. math::

    \\alpha_f &= \\delta - (v_y + l_f r)/v_x, \\qquad \\alpha_r = -(v_y - l_r r)/v_x \\\\
    \\dot v_y &= c\\,(C_f \\alpha_f + C_r \\alpha_r)/m - v_x r, \\qquad
    \\dot r = c\\,(l_f C_f \\alpha_f - l_r C_r \\alpha_r)/I_z \\\\
    \\dot s &= (v_x \\cos\\theta - v_y \\sin\\theta)/(1 - \\kappa(s) d) \\\\
    \\dot d &= v_x \\sin\\theta + v_y \\cos\\theta \\\\
    \\dot \\theta &= r - \\kappa(s)\\, \\dot s, \\qquad \\dot\\delta = u

(Frenet kinematics after Qian et al. 2016, linear bicycle after Milliken & Milliken 1995; the
paper prints ``- vy cos th`` in ``d'``, which belongs to a right-positive ``d``; with our
left-positive ``d`` and left-positive ``vy`` the sign is ``+``.) ``c`` is an optional
cornering-stiffness scale (a learnable model parameter of the MPC, 1 by default).
The discrete model is one classical RK4 step of ``dt = 0.1 s`` with ``u`` held constant.

All functions are batched over any leading dimensions, float64, and differentiable by autograd;
:meth:`FrenetBicycle.step_jacobians` also returns the analytic Jacobians of the discrete step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError
from ..interfaces import CurvatureProfile, Road, as_road
from ..mpc.ops import NUMPY_OPS, TORCH_OPS, numpy_fast_path
from ..mpc.problem import rk4
from ..mpc.validate import (
    DTYPE,
    as_tensor,
    check_finite,
    check_last_dim,
    check_number,
    check_state,
)
from ..paper import DELTA, DT, NU, NX, SPEED, STATES, TH, VY, D, R, S
from ._formulas import (
    frenet_bicycle_terms,
    kinematic_jacobian_entries,
    rk4_step_jacobians,
)

KMH = 1.0 / 3.6
GRAVITY = 9.81


@dataclass(frozen=True)
class VehicleParams:
    """A compact front-wheel-steered car at constant speed.

    Mass, yaw inertia and axle distances are CommonRoad's vehicle 1 (Ford Escort; Althoff,
    Koschi & Manzinger, "CommonRoad: Vehicle Models", 2020, ``parameters_vehicle1``), close to
    the paper's Ford Focus. The steering limits are the same source's (``steering.max`` and
    ``steering.v_max``).

    CommonRoad's single-track cornering stiffness is proportional to axle load, which gives a
    neutral-steering car. We instead use axle cornering stiffnesses ``cf = 90 kN/rad`` and
    ``cr = 110 kN/rad`` (per axle, both tires), in the usual range for compact cars
    (Rajamani, *Vehicle Dynamics and Control*, 2012, ch. 2; Gillespie 1992, ch. 6), which give
    an understeer gradient ``K = W_f/C_f - W_r/C_r`` of about 0.044 rad/g = 2.5 deg/g
    (:attr:`understeer_gradient_deg_per_g`), a typical production-car value.

    The ``pacejka_*`` fields and ``steer_lag_s`` are used by the higher-fidelity plant only
    (Pacejka "magic formula" ``F = D sin(C atan(B a - E (B a - atan(B a))))`` with
    ``D = mu F_z`` and ``B = C_alpha / (C D)``, so that the small-slip stiffness equals ``cf``,
    ``cr``; shape factor and curvature factor are generic dry-asphalt lateral values).

    Attributes
    ----------
    m : float
        Mass [kg].
    iz : float
        Yaw moment of inertia [kg m^2].
    lf, lr : float
        Distance from the centre of gravity to the front / rear axle [m].
    cf, cr : float
        Front / rear axle cornering stiffness [N/rad].
    vx : float
        Constant longitudinal speed [m/s] (50 km/h).
    delta_max : float
        Maximum front-wheel steering angle magnitude [rad].
    delta_rate_max : float
        Maximum steering rate magnitude [rad/s].
    mu : float
        Tire-road friction coefficient [-] (plant only).
    pacejka_c, pacejka_e : float
        Magic-formula shape and curvature factors [-] (plant only).
    steer_lag_s : float
        Time constant of the first-order steering actuator lag [s] (plant only).
    """

    m: float = 1225.8878467253344
    iz: float = 1538.8533713561394
    lf: float = 0.88392
    lr: float = 1.50876
    cf: float = 90_000.0
    cr: float = 110_000.0
    vx: float = SPEED
    delta_max: float = 0.91
    delta_rate_max: float = 0.4
    mu: float = 1.0
    pacejka_c: float = 1.3
    pacejka_e: float = -0.5
    steer_lag_s: float = 0.05

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, (np.ndarray, torch.Tensor)):  # stored as given: plain numbers
                raise InvalidInputError(
                    f"VehicleParams.{f.name} must be a plain number, got "
                    f"{type(value).__name__}: pass float(...)"
                )
        for name in (
            "m",
            "iz",
            "lf",
            "lr",
            "cf",
            "cr",
            "vx",
            "delta_max",
            "delta_rate_max",
            "mu",
            "pacejka_c",
        ):
            check_number(getattr(self, name), f"VehicleParams.{name}", low=0.0, open_low=True)
        check_number(self.steer_lag_s, "VehicleParams.steer_lag_s", low=0.0)

    @property
    def wheelbase(self) -> float:
        """``lf + lr`` [m]."""
        return self.lf + self.lr

    @property
    def axle_loads(self) -> tuple[float, float]:
        """Static front and rear axle loads ``(F_zf, F_zr)`` [N]."""
        w = self.m * GRAVITY
        return w * self.lr / self.wheelbase, w * self.lf / self.wheelbase

    @property
    def understeer_gradient(self) -> float:
        """Understeer gradient ``K = m/L (lr/cf - lf/cr)`` [rad/(m/s^2)].

        Steady cornering needs ``delta = L/R + K a_y`` (Milliken 1995, Gillespie 1992).
        """
        return self.m / self.wheelbase * (self.lr / self.cf - self.lf / self.cr)

    @property
    def understeer_gradient_deg_per_g(self) -> float:
        """The understeer gradient in deg/g."""
        return math.degrees(self.understeer_gradient * GRAVITY)

    def steady_state_steering(self, radius: float) -> float:
        """Front-wheel angle [rad] for steady cornering on ``radius`` [m] at ``vx``."""
        return self.wheelbase / radius + self.understeer_gradient * self.vx**2 / radius


def _all_equal(a: np.ndarray) -> bool:
    """Whether every entry of ``a`` equals its first (a broadcast view: its one value)."""
    if 0 in a.strides:  # an expanded value: compare along the dimensions that hold data
        a = a[tuple(0 if st == 0 else slice(None) for st in a.strides)]
        if a.size == 1:
            return True
    return bool((a == a.flat[0]).all())


def bicycle_coefficients(p: VehicleParams, scale=1.0):
    """Coefficients of the linear-tire bicycle ``vy' = a11 vy + a12 r + b1 delta``,
    ``r' = a21 vy + a22 r + b2 delta`` with both stiffnesses multiplied by ``scale``.

    Plain arithmetic, so ``scale`` may be a float, a torch tensor or a CasADi symbol (the NLP
    transcription uses the same function).
    """
    cf, cr = p.cf * scale, p.cr * scale
    vx = p.vx
    a11 = -(cf + cr) / (p.m * vx)
    a12 = (cr * p.lr - cf * p.lf) / (p.m * vx) - vx
    b1 = cf / p.m
    a21 = (cr * p.lr - cf * p.lf) / (p.iz * vx)
    a22 = -(cf * p.lf**2 + cr * p.lr**2) / (p.iz * vx)
    b2 = cf * p.lf / p.iz
    return a11, a12, b1, a21, a22, b2


def _entry(entries, i, j, zeros, one):
    v = entries.get((i, j))
    if v is None:
        return zeros
    return one if (i, j) == (TH, R) else v


def frenet_bicycle_ode(params: VehicleParams, track, x, u, stiffness_scale, mx):
    """Continuous dynamics ``f(x, u)`` of :class:`FrenetBicycle` in the namespace ``mx``.

    ``x``, ``u`` are torch tensors ``(..., 6)``, ``(..., 1)`` with ``mx`` = torch's namespace,
    or CasADi vectors with CasADi's; ``stiffness_scale`` a number, tensor ``(...)`` or symbol.
    """
    vy, r, s, d, th, delta = mx.unstack(x)
    (delta_dot,) = mx.unstack(u)
    kappa = mx.piecewise_linear(track.curvature_table, s)
    coeffs = bicycle_coefficients(params, stiffness_scale)
    parts = frenet_bicycle_terms(vy, r, d, th, delta, delta_dot, kappa, coeffs, params.vx, mx)[0]
    return mx.stack(parts)


def check_batch_state(x0) -> torch.Tensor:
    """``x0`` as a float64 ``(batch, 6)`` tensor (a ``(6,)`` state becomes batch 1); raises
    :class:`InvalidInputError` on NaN/inf or a wrong shape (the layer's state check with the
    paper's state)."""
    return check_state(x0, NX, STATES)


class FrenetBicycle:
    """The MPC model: Frenet kinematics + linear-tire bicycle, RK4 with ``dt`` (default 0.1 s).

    Parameters
    ----------
    params : VehicleParams
        The car.
    track : CurvatureProfile
        Gives ``kappa(s)`` and ``dkappa/ds`` (e.g. :class:`lmpcil.road.Track`).
    dt : float
        Sample time [s] of :meth:`step`.

    Notes
    -----
    Shapes: ``x`` is ``(..., 6)``, ``u`` is ``(..., 1)``, the optional ``stiffness_scale`` is
    ``(...)`` (broadcast against the leading dimensions) or None for 1.
    """

    nx = NX
    nu = NU

    def __init__(self, params: VehicleParams, track: CurvatureProfile, dt: float = DT):
        self.dt = check_number(dt, "dt", low=0.0, open_low=True)
        self.params = params
        self.track: Road = as_road(track)

    # ------------------------------------------------------------------ validation
    def check_state(self, x, name: str = "x") -> torch.Tensor:
        """Return ``x`` as a float64 tensor of shape ``(..., 6)``; raise on NaN or bad shape."""
        x = check_last_dim(as_tensor(x, name), NX, name, "state (vy, r, s, d, th, delta)")
        return check_finite(x, name)

    def check_input(self, u, name: str = "u") -> torch.Tensor:
        """Return ``u`` as a float64 tensor of shape ``(..., 1)``; raise on NaN or bad shape."""
        u = check_last_dim(as_tensor(u, name), NU, name, "input (steering rate,)")
        return check_finite(u, name)

    # ------------------------------------------------------------------ continuous model
    def _coefficients(self, scale):
        """Tire coefficients; ``scale`` may already be such a tuple (computed once per step)."""
        return scale if isinstance(scale, tuple) else self._tire_coefficients(scale)

    def _tire_coefficients(self, scale):
        """Linear-tire bicycle coefficients (a11, a12, b1, a21, a22, b2) [SI]."""
        return bicycle_coefficients(self.params, 1.0 if scale is None else scale)

    def f(self, x: torch.Tensor, u: torch.Tensor, stiffness_scale=None) -> torch.Tensor:
        """Continuous-time derivative ``x_dot = f(x, u)``, shape ``(..., 6)``."""
        kappa = self._curvature(x[..., S])
        return self._f(x, u, kappa, self._coefficients(stiffness_scale))[0]

    def _curvature(self, s):
        return self.track.curvature_unchecked(s)

    def _curvature_and_slope(self, s):
        return self.track.curvature_and_slope_unchecked(s)

    def _f(self, x, u, kappa, coeffs):
        vy, r, _, d, th, delta = x.unbind(-1)
        parts, s_dot, den, cth, sth = frenet_bicycle_terms(
            vy, r, d, th, delta, u[..., 0].expand_as(vy), kappa, coeffs, self.params.vx, TORCH_OPS
        )
        return torch.stack(parts, dim=-1), s_dot, den, cth, sth

    def f_jacobians(self, x: torch.Tensor, u: torch.Tensor, stiffness_scale=None):
        """Analytic ``(df/dx, df/du, f)``: shapes ``(..., 6, 6)``, ``(..., 6, 1)``, ``(..., 6)``."""
        coeffs = self._coefficients(stiffness_scale)
        fixed, last, ju, zeros = self._constant_jacobian_parts(x, coeffs)
        jac_x, f = self._stage_jacobian(x, u, coeffs, fixed, last, zeros)
        return jac_x, ju, f

    def _constant_jacobian_parts(self, x, coeffs):
        """The parts of ``df/dx``, ``df/du`` that do not depend on the state: the rows of
        ``vy'``, ``r'`` (tire coefficients), the zero row of ``delta'`` and ``df/du = e_delta``."""
        lead = x.shape[:-1]
        zeros = torch.zeros(lead, dtype=x.dtype, device=x.device)
        a11, a12, b1, a21, a22, b2 = (
            torch.as_tensor(c, dtype=x.dtype, device=x.device).expand(lead) for c in coeffs
        )
        fixed = torch.stack(
            (a11, a12, zeros, zeros, zeros, b1, a21, a22, zeros, zeros, zeros, b2), dim=-1
        ).unflatten(-1, (2, NX))
        last = torch.zeros(lead + (1, NX), dtype=x.dtype, device=x.device)
        ju = torch.zeros(NX, NU, dtype=x.dtype, device=x.device)
        ju[DELTA, 0] = 1.0
        return fixed, last, ju.expand(lead + (NX, NU)), zeros

    def _stage_jacobian(self, x, u, coeffs, fixed, last, zeros):
        """``(df/dx, f)`` at one point: the rows of ``s, d, th`` computed, the others given."""
        vy, d = x[..., VY], x[..., D]
        kappa, dkappa = self._curvature_and_slope(x[..., S])
        f, s_dot, den, cth, sth = self._f(x, u, kappa, coeffs)
        entries = kinematic_jacobian_entries(
            vy, d, kappa, dkappa, s_dot, den, cth, sth, self.params.vx
        )
        one = zeros + 1.0
        rows = torch.stack(
            [_entry(entries, i, j, zeros, one) for i in (S, D, TH) for j in range(NX)], dim=-1
        ).unflatten(-1, (3, NX))
        return torch.cat((fixed, rows, last), dim=-2), f

    # ------------------------------------------------------------------ discrete model
    def step(self, x: torch.Tensor, u: torch.Tensor, stiffness_scale=None) -> torch.Tensor:
        """One RK4 step of ``dt`` with ``u`` held: ``x_{k+1} = F(x_k, u_k)``, shape ``(..., 6)``."""
        if (
            numpy_fast_path(x, u, stiffness_scale)
            and not isinstance(stiffness_scale, tuple)
            and self.track.curvature_and_slope_numpy is not None
        ):
            fast = self._step_compiled if self._compiled_ok() else self._step_numpy
            return torch.from_numpy(
                fast(
                    x.detach().numpy(),
                    u.detach().numpy(),
                    stiffness_scale.detach().numpy()
                    if isinstance(stiffness_scale, torch.Tensor)
                    else stiffness_scale,
                )
            )
        stiffness_scale = self._coefficients(stiffness_scale)
        return rk4(lambda z, v, c, _: self.f(z, v, c), x, u, stiffness_scale, None, self.dt)

    def step_jacobians(self, x: torch.Tensor, u: torch.Tensor, stiffness_scale=None):
        """The RK4 step and its analytic Jacobians.

        Returns
        -------
        x_next : (..., 6)
        A : (..., 6, 6)
            ``dF/dx`` by the chain rule through the four RK4 stages.
        B : (..., 6, 1)
            ``dF/du``.
        """
        if (
            numpy_fast_path(x, u, stiffness_scale)
            and self.track.curvature_and_slope_numpy is not None
        ):
            fast = (
                self._step_jacobians_compiled if self._compiled_ok() else self._step_jacobians_numpy
            )
            out = fast(
                x.detach().numpy(),
                u.detach().numpy(),
                stiffness_scale.detach().numpy()
                if isinstance(stiffness_scale, torch.Tensor)
                else stiffness_scale,
            )
            return tuple(torch.from_numpy(o) for o in out)
        coeffs = self._coefficients(stiffness_scale)
        # The state-independent rows and df/du are the same at every RK4 stage: built once.
        fixed, last, ju, zeros = self._constant_jacobian_parts(x, coeffs)

        def stage(z, _ctx):
            jac, f = self._stage_jacobian(z, u, coeffs, fixed, last, zeros)
            return f, jac

        x_next, a, b = rk4_step_jacobians(x, self.dt, (stage,), ju[..., 0])
        return x_next, a, b.unsqueeze(-1)

    def _numpy_setup(self, x: np.ndarray, u: np.ndarray, scale):
        """``(lead, x, rate, coeffs)`` of the NumPy paths: broadcast shapes, tire coefficients."""
        lead = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        coeffs = bicycle_coefficients(self.params, 1.0 if scale is None else scale)
        return lead, np.broadcast_to(x, lead + (NX,)), np.broadcast_to(u[..., 0], lead), coeffs

    def _f_numpy(self, z: np.ndarray, rate, coeffs):
        """``f(z)`` (..., 6) in NumPy and the terms its Jacobian needs."""
        vy, r, s, d, th, delta = (z[..., i] for i in range(NX))
        track: Any = self.track  # has the NumPy tables (checked by the callers)
        kappa, dkappa = track.curvature_and_slope_numpy(s)
        parts, s_dot, den, cth, sth = frenet_bicycle_terms(
            vy, r, d, th, delta, rate, kappa, coeffs, self.params.vx, NUMPY_OPS
        )
        k = np.empty(z.shape)
        for i, v in enumerate(parts):
            k[..., i] = v
        return k, (vy, d, kappa, dkappa, s_dot, den, cth, sth)

    def _compiled_ok(self) -> bool:
        """Whether the compiled kernels serve this model: a road with a curvature table (a
        custom profile with only NumPy lookups takes the NumPy formulas) and a batch."""
        return self.track.curvature_table is not None

    def _kernel_args(self, x: np.ndarray, u: np.ndarray, scale):
        """``(lead, x (M, 6), rate (M,), coeffs (M or 1, 6), table)`` of the compiled kernels.

        One stiffness scale for all points (None, a number, or an array of one value: the
        common case) gives one row of coefficients, computed once per value."""
        from ._frenet_kernels import table_arrays

        x = np.asarray(x, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        same = x.shape[:-1] == u.shape[:-1]  # the common case: no broadcast to work out
        lead = x.shape[:-1] if same else np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        if scale is not None:
            scale = np.asarray(scale, dtype=np.float64)
            if scale.shape != lead:
                lead = np.broadcast_shapes(lead, scale.shape)
        m = math.prod(lead)
        if scale is None or scale.size <= 1 or _all_equal(scale):
            value = 1.0 if scale is None or scale.size == 0 else float(scale.flat[0])
            cache = self.__dict__.setdefault("_coeff_rows", {})
            key = (self.params, value)  # VehicleParams is frozen: a new car, a new entry
            co = cache.get(key)
            if co is None:
                if len(cache) > 64:
                    cache.clear()
                co = cache[key] = np.array([bicycle_coefficients(self.params, value)])
        else:
            coeffs = bicycle_coefficients(self.params, scale)
            co = np.empty((m, len(coeffs)))
            for i, c in enumerate(coeffs):
                co[:, i] = np.broadcast_to(c, lead).reshape(-1)
        table = self.track.curvature_table  # not None: checked by the callers
        if getattr(self, "_table_key", None) is not table:
            self._table, self._table_key = table_arrays(table), table
        # C-contiguous and writable always (a broadcast view is read-only): numba compiles one
        # version of each kernel, not one per read-only/writable mix (4 of the Jacobians' and 3
        # of the step's were compiled, about 5 s each, in every fresh process)
        if x.shape[:-1] == lead and x.flags.c_contiguous and x.flags.writeable:
            xs = x.reshape(m, NX)
        else:
            xs = np.require(np.broadcast_to(x, lead + (NX,)).reshape(m, NX), None, ("C", "W"))
        if u.shape == lead + (1,) and u.flags.c_contiguous and u.flags.writeable:
            rate = u.reshape(m)
        else:
            rate = np.require(np.broadcast_to(u[..., 0], lead).reshape(m), None, ("C", "W"))
        return lead, xs, rate, co, self._table

    def _step_compiled(self, x: np.ndarray, u: np.ndarray, scale) -> np.ndarray:
        """:meth:`_step_numpy` by the compiled kernel (the same numbers)."""
        from ._frenet_kernels import step_many

        lead, xs, rate, co, table = self._kernel_args(x, u, scale)
        return step_many(xs, rate, co, self.params.vx, self.dt, table).reshape(lead + (NX,))

    def _step_jacobians_compiled(self, x: np.ndarray, u: np.ndarray, scale):
        """:meth:`_step_jacobians_numpy` by the compiled kernel (the same numbers)."""
        from ._frenet_kernels import step_jacobians_many

        lead, xs, rate, co, table = self._kernel_args(x, u, scale)
        xn, a, b = step_jacobians_many(xs, rate, co, self.params.vx, self.dt, table)
        return xn.reshape(lead + (NX,)), a.reshape(lead + (NX, NX)), b.reshape(lead + (NX, 1))

    def _step_numpy(self, x: np.ndarray, u: np.ndarray, scale) -> np.ndarray:
        """:meth:`step` in NumPy (the same formulas; no autograd): cold rollouts, plants."""
        _, x, rate, coeffs = self._numpy_setup(x, u, scale)
        return rk4(lambda z, v, c, _: self._f_numpy(z, v, c)[0], x, rate, coeffs, None, self.dt)

    def _step_jacobians_numpy(self, x: np.ndarray, u: np.ndarray, scale):
        """:meth:`step_jacobians` in NumPy (same formulas and chain rule; no autograd): the
        no-gradient path of closed loops and of the rollout before ``t_s``."""
        h, vx = self.dt, self.params.vx
        lead, x, rate, coeffs = self._numpy_setup(x, u, scale)
        a11, a12, b1, a21, a22, b2 = coeffs
        template = np.zeros(lead + (NX, NX))
        template[..., VY, VY], template[..., VY, R], template[..., VY, DELTA] = a11, a12, b1
        template[..., R, VY], template[..., R, R], template[..., R, DELTA] = a21, a22, b2
        template[..., TH, R] = 1.0

        def stage(z, _ctx):
            k, terms = self._f_numpy(z, rate, coeffs)
            jac = template.copy()
            for (i, j), v in kinematic_jacobian_entries(*terms, vx).items():
                if (i, j) != (TH, R):  # the constant entry is in the template
                    jac[..., i, j] = v
            return k, jac

        ju = np.zeros(lead + (NX,))  # df/du = e_delta at every stage
        ju[..., DELTA] = 1.0
        x_next, a, b = rk4_step_jacobians(x, h, (stage,), ju)
        return x_next, a, b[..., None]

    def rollout(self, x0: torch.Tensor, inputs: torch.Tensor, stiffness_scale=None) -> torch.Tensor:
        """Simulate ``inputs`` ``(..., T, 1)`` from ``x0`` ``(..., 6)``; gives ``(..., T+1, 6)``.

        Without autograd, a batch ``(B, 6)`` with one stiffness scale per element (or one for
        all) is simulated by one compiled call (:mod:`lmpcil.vehicle._frenet_kernels`)."""
        if (
            x0.ndim == 2
            and inputs.ndim == 3
            and inputs.shape[0] == x0.shape[0]
            and numpy_fast_path(x0, inputs, stiffness_scale)
            and not isinstance(stiffness_scale, tuple)
            and (
                not isinstance(stiffness_scale, torch.Tensor)
                or stiffness_scale.numel() in (1, x0.shape[0])
            )
            and self.track.curvature_table is not None
            and inputs.shape[1] > 0
        ):
            from ._frenet_kernels import rollout as compiled_rollout

            scale = (
                stiffness_scale.detach().numpy().reshape(-1)
                if isinstance(stiffness_scale, torch.Tensor)
                else stiffness_scale
            )
            x_np = x0.detach().numpy()
            _, _, _, co, table = self._kernel_args(x_np, inputs[:, 0].detach().numpy(), scale)
            rates = np.ascontiguousarray(inputs.detach().numpy()[..., 0])
            return torch.from_numpy(
                compiled_rollout(
                    np.ascontiguousarray(x_np), rates, co, self.params.vx, self.dt, table
                )
            )
        xs = [x0]
        for k in range(inputs.shape[-2]):
            xs.append(self.step(xs[-1], inputs[..., k, :], stiffness_scale))
        return torch.stack(xs, dim=-2)

    def lateral_acceleration(
        self, x: torch.Tensor, u: torch.Tensor | None = None, stiffness_scale=None
    ) -> torch.Tensor:
        """Body-frame lateral acceleration ``a_y = vy_dot + vx r`` [m/s^2], shape ``(...)``."""
        if u is None:
            u = torch.zeros(x.shape[:-1] + (NU,), dtype=x.dtype)
        return self.f(x, u, stiffness_scale)[..., VY] + self.params.vx * x[..., R]


def zero_state(batch: int | None = None, s: float = 0.0) -> torch.Tensor:
    """A state on the centerline with no motion error, ``(6,)`` or ``(batch, 6)``."""
    x = torch.zeros(NX, dtype=DTYPE)
    x[S] = s
    return x if batch is None else x.expand(batch, NX).clone()
