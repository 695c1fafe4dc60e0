"""Higher-fidelity "plants" that the MPC drives, deliberately different from its model.

Two simulators stand in for the real car:

* :class:`NonlinearPlant` -- a torch Frenet-frame bicycle with Pacejka "magic formula" lateral
  tires, exact (non small-angle) slip angles, a first-order steering-actuator lag and
  steering-rate / steering-angle saturation. It is batched over any leading dimensions,
  float64 and differentiable by autograd, so it can serve as the differentiable simulator of
  learning by backpropagation through time.
* :class:`CommonRoadPlant` -- an adapter around CommonRoad's 29-state multi-body model
  (``vehiclemodels.vehicle_dynamics_mb``: sprung and unsprung masses, suspension, roll and
  pitch, wheel spin, combined-slip Pacejka tires; Althoff & Wuersching, "CommonRoad: Vehicle
  Models", 2020) held at constant speed by a PI speed controller. NumPy/SciPy, one car at a
  time, not differentiable.

Both take the MPC's steering-rate input ``u = (delta_dot,)`` [rad/s] held over ``dt`` and
report the MPC's state ``x = (vy, r, s, d, th, delta)`` (see :mod:`lmpcil.model` for the
conventions), so they can be swapped for :class:`~lmpcil.model.FrenetBicycle` in a closed loop.
:func:`steady_state_response` measures the settled yaw rate and lateral acceleration of any of
the three at a constant wheel angle (used to compare their cornering behaviour).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ._validate import DTYPE, as_tensor, check_finite, check_last_dim
from .errors import InvalidInputError, SolverError
from .model import (
    DELTA,
    NU,
    NX,
    VY,
    CurvatureProfile,
    FrenetBicycle,
    R,
    S,
    VehicleParams,
)
from .mpc.ops import NUMPY_OPS, TORCH_OPS, numpy_fast_path
from .mpc.problem import rk4

__all__ = [
    "PLANTS",
    "CommonRoadBatch",
    "CommonRoadPlant",
    "make_plant",
    "ModelPlant",
    "NonlinearPlant",
    "SteadyStateResponse",
    "effective_understeer_gradient",
    "pacejka_lateral_force",
    "steady_state_response",
    "DELTA_CMD",
    "DELTA_ACT",
    "NXP",
]

#: Plant-state indices beyond the MPC state's first five: commanded and actual wheel angle.
DELTA_CMD, DELTA_ACT = 5, 6
#: Plant state dimension ``(vy, r, s, d, th, delta_cmd, delta)``.
NXP = 7
PLANT_STATE_NAMES = ("vy", "yaw_rate", "s", "d", "heading_error", "delta_cmd", "delta")


def _check_positive(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InvalidInputError(f"{name} must be a real number, got {type(value).__name__}")
    if not (math.isfinite(float(value)) and value > 0):
        raise InvalidInputError(f"{name} must be finite and > 0, got {value}")
    return float(value)


def pacejka_lateral_force(
    alpha: torch.Tensor, stiffness: float, peak: float, shape: float, curvature: float
) -> torch.Tensor:
    """Pacejka magic-formula lateral force ``D sin(C atan(B a - E (B a - atan(B a))))``.

    Parameters
    ----------
    alpha : torch.Tensor
        Slip angle [rad], any shape (positive gives a positive force).
    stiffness : float
        Small-slip cornering stiffness ``C_alpha`` [N/rad]; ``B = C_alpha / (C D)``.
    peak : float
        Peak force ``D = mu F_z`` [N].
    shape, curvature : float
        Shape factor ``C`` and curvature factor ``E`` [-].

    Returns
    -------
    torch.Tensor
        Lateral force [N], shape of ``alpha``; ``|F| <= D`` and ``dF/dalpha(0) = C_alpha``.
    """
    return _pacejka(alpha, stiffness, peak, shape, curvature, TORCH_OPS)


def _pacejka(alpha, stiffness, peak, shape, curvature, mx):
    b = stiffness / (shape * peak)
    ba = b * alpha
    return peak * mx.sin(shape * mx.atan(ba - curvature * (ba - mx.atan(ba))))


class NonlinearPlant:
    """Frenet bicycle with Pacejka lateral tires and a steering actuator (torch, batched).

    Parameters
    ----------
    params : VehicleParams
        The car; uses ``m, iz, lf, lr, cf, cr, vx, mu, pacejka_c, pacejka_e, steer_lag_s,
        delta_max, delta_rate_max``.
    track : CurvatureProfile
        Gives ``kappa(s)`` and ``dkappa/ds`` (e.g. :class:`lmpcil.track.Track`).
    dt : float
        Sample time [s] of :meth:`step` (the input is held over it).
    substeps : int
        Number of classical RK4 substeps per :meth:`step` (default 5, i.e. 20 ms).
    saturate : bool
        Apply the actuator limits (default True): the steering-rate command is clamped to
        ``+-delta_rate_max`` and to 0 in the direction that would push ``delta_cmd`` beyond
        ``+-delta_max`` (as CommonRoad's ``steering_constraints`` does). ``torch.clamp`` is
        differentiable almost everywhere (zero gradient where a limit is active).

    Notes
    -----
    Plant state ``xp = (vy, r, s, d, th, delta_cmd, delta)`` (indices ``0..4``,
    :data:`DELTA_CMD`, :data:`DELTA_ACT`). With ``a_f = delta - atan2(vy + lf r, vx)``,
    ``a_r = -atan2(vy - lr r, vx)``, ``F_yi = pacejka(a_i; C_alpha = c_i, D = mu F_zi)``
    (static axle loads :attr:`VehicleParams.axle_loads`) the continuous dynamics are

    .. math::

        \\dot v_y &= (F_{yf} \\cos\\delta + F_{yr})/m - v_x r, \\qquad
        \\dot r = (l_f F_{yf} \\cos\\delta - l_r F_{yr})/I_z \\\\
        \\dot\\delta_{cmd} &= \\mathrm{sat}(u), \\qquad
        \\dot\\delta = (\\delta_{cmd} - \\delta)/T_\\delta

    with the same Frenet kinematics ``(s, d, th)`` as :class:`~lmpcil.model.FrenetBicycle`
    and constant ``vx``. If ``params.steer_lag_s == 0`` the actuator is ideal: the wheel angle
    is algebraically equal to ``delta_cmd`` (the tires use ``delta_cmd`` and :meth:`step`
    returns ``delta = delta_cmd``). The model is not stiff at 50 km/h (fastest mode is the
    actuator, ``1/T_delta = 20 1/s``): 20 ms RK4 substeps stay within 1e-5 m of 200 substeps
    over 3 s of alternating 0.2 rad/s steering through a clothoid (the kinks of kappa(s) limit
    the order), 10 ms substeps within 2e-6 m.

    All methods are batched over leading dimensions and differentiable by autograd (no
    in-place operations on the inputs).
    """

    nx = NXP
    nu = NU

    def __init__(
        self,
        params: VehicleParams,
        track: CurvatureProfile,
        dt: float = 0.1,
        substeps: int = 5,
        saturate: bool = True,
    ) -> None:
        if not isinstance(params, VehicleParams):
            raise InvalidInputError(f"params must be a VehicleParams, got {type(params).__name__}")
        self.dt = _check_positive(dt, "dt")
        if (
            isinstance(substeps, bool)
            or not isinstance(substeps, (int, np.integer))
            or (substeps < 1)
        ):
            raise InvalidInputError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.params = params
        self.track = track
        self.substeps = int(substeps)
        self.saturate = bool(saturate)
        fzf, fzr = params.axle_loads
        self._peak_f = params.mu * fzf
        self._peak_r = params.mu * fzr

    # ------------------------------------------------------------------ validation
    def check_state(self, xp: Any, name: str = "xp") -> torch.Tensor:
        """Return ``xp`` as a float64 tensor ``(..., 7)``; raise on NaN/inf or bad shape."""
        xp = check_last_dim(
            as_tensor(xp, name), NXP, name, "plant state (vy, r, s, d, th, delta_cmd, delta)"
        )
        return check_finite(xp, name)

    def check_input(self, u: Any, name: str = "u") -> torch.Tensor:
        """Return ``u`` as a float64 tensor ``(..., 1)``; raise on NaN/inf or bad shape."""
        u = check_last_dim(as_tensor(u, name), NU, name, "input (steering rate,)")
        return check_finite(u, name)

    # ------------------------------------------------------------------ state maps
    def observe(self, xp: Any) -> torch.Tensor:
        """The MPC's state ``(vy, r, s, d, th, delta)`` with the ACTUAL wheel angle, (..., 6)."""
        xp = self.check_state(xp)
        return torch.cat((xp[..., :DELTA_CMD], xp[..., DELTA_ACT:]), dim=-1)

    def initial_state(self, x: Any) -> torch.Tensor:
        """Plant state ``(..., 7)`` from an MPC state ``(..., 6)`` with ``delta_cmd = delta``."""
        x = check_finite(
            check_last_dim(as_tensor(x, "x"), NX, "x", "state (vy, r, s, d, th, delta)"), "x"
        )
        return torch.cat((x, x[..., DELTA:]), dim=-1)

    # ------------------------------------------------------------------ dynamics
    def _wheel_angle(self, xp: torch.Tensor) -> torch.Tensor:
        if self.params.steer_lag_s > 0:
            return xp[..., DELTA_ACT]
        return xp[..., DELTA_CMD]

    def tire_forces(self, xp: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Front and rear axle lateral forces ``(F_yf, F_yr)`` [N], each of shape ``(...)``."""
        vx = torch.as_tensor(self.params.vx, dtype=xp.dtype, device=xp.device)
        return self._tire_forces(xp[..., VY], xp[..., R], self._wheel_angle(xp), vx, TORCH_OPS)

    def _tire_forces(self, vy, r, delta, vx, mx):
        """Axle forces from components, in the math namespace ``mx`` (torch or NumPy)."""
        p = self.params
        alpha_f = delta - mx.atan2(vy + p.lf * r, vx)
        alpha_r = -mx.atan2(vy - p.lr * r, vx)
        fyf = _pacejka(alpha_f, p.cf, self._peak_f, p.pacejka_c, p.pacejka_e, mx)
        fyr = _pacejka(alpha_r, p.cr, self._peak_r, p.pacejka_c, p.pacejka_e, mx)
        return fyf, fyr

    def _steering_rate(self, xp: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        rate, cmd = torch.broadcast_tensors(u[..., 0], xp[..., DELTA_CMD])
        return self._saturated_rate(rate, cmd, TORCH_OPS)

    def _saturated_rate(self, rate, cmd, mx):
        if not self.saturate:
            return rate
        p = self.params
        zero = cmd * 0.0
        hi = mx.where(cmd >= p.delta_max, zero, zero + p.delta_rate_max)
        lo = mx.where(cmd <= -p.delta_max, zero, zero - p.delta_rate_max)
        return mx.maximum(mx.minimum(rate, hi), lo)

    def _rhs(self, comps, rate, kappa, vx_t, mx):
        """The seven derivative components from the state's components, in namespace ``mx``:
        the one definition of the plant's equations (torch and NumPy evaluate it)."""
        p = self.params
        vy, r, _s, d, th, cmd, act = comps
        delta = act if p.steer_lag_s > 0 else cmd
        fyf, fyr = self._tire_forces(vy, r, delta, vx_t, mx)
        cos_delta = mx.cos(delta)
        vx = p.vx
        cth, sth = mx.cos(th), mx.sin(th)
        s_dot = (vx * cth - vy * sth) / (1.0 - kappa * d)
        delta_dot = (cmd - act) / p.steer_lag_s if p.steer_lag_s > 0 else rate
        return (
            (fyf * cos_delta + fyr) / p.m - vx * r,
            (p.lf * fyf * cos_delta - p.lr * fyr) / p.iz,
            s_dot,
            vx * sth + vy * cth,
            r - kappa * s_dot,
            rate,
            delta_dot,
        )

    def f(self, xp: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Continuous-time derivative ``xp_dot = f(xp, u)``, shape ``(..., 7)``."""
        comps = xp.unbind(-1)
        fast = getattr(self.track, "curvature_unchecked", None)  # xp was checked in step()
        kappa = fast(comps[S]) if fast is not None else self.track.curvature(comps[S])
        rate = self._steering_rate(xp, u)
        vx_t = torch.as_tensor(self.params.vx, dtype=xp.dtype, device=xp.device)
        parts = self._rhs(comps, rate, kappa, vx_t, TORCH_OPS)
        return torch.stack(parts, dim=-1)

    def _f_numpy(self, xp: np.ndarray, rate_cmd: np.ndarray) -> np.ndarray:
        comps = tuple(xp[..., i] for i in range(NXP))
        track: Any = self.track  # has the NumPy tables (checked by the caller)
        kappa = track.curvature_and_slope_numpy(comps[S])[0]
        rate = self._saturated_rate(rate_cmd, comps[DELTA_CMD], NUMPY_OPS)
        out = np.empty(xp.shape)
        for i, v in enumerate(self._rhs(comps, rate, kappa, self.params.vx, NUMPY_OPS)):
            out[..., i] = v
        return out

    def step(self, xp: Any, u: Any) -> torch.Tensor:
        """Advance ``dt`` with ``u`` held, by ``substeps`` RK4 substeps.

        Parameters
        ----------
        xp : tensor ``(..., 7)``
            Plant state.
        u : tensor ``(..., 1)``
            Steering-rate command [rad/s] (broadcast against ``xp``'s leading dimensions).

        Returns
        -------
        torch.Tensor
            Next plant state ``(..., 7)``.

        Notes
        -----
        When no gradient is needed (autograd off, or neither input requires grad) and the
        tensors are float64 on the CPU, the same equations run in NumPy (about 10x faster at
        small batches: a torch operator's dispatch costs several microseconds); the result is
        the same to round-off.
        """
        xp = self.check_state(xp)
        u = self.check_input(u)
        if xp.shape[:-1] != u.shape[:-1]:  # (torch.broadcast_shapes costs ~30 us a call)
            lead = torch.broadcast_shapes(xp.shape[:-1], u.shape[:-1])
            xp = xp.expand(lead + (NXP,))
            u = u.expand(lead + (NU,))
        if numpy_fast_path(xp, u) and hasattr(self.track, "curvature_and_slope_numpy"):
            z = rk4(
                lambda z, rate, _p, _mx: self._f_numpy(z, rate),
                xp.detach().numpy(),
                u.detach().numpy()[..., 0],
                None,
                None,
                self.dt,
                self.substeps,
            )
            if self.params.steer_lag_s == 0:
                z[..., DELTA_ACT] = z[..., DELTA_CMD]
            return torch.from_numpy(z)
        xp = rk4(lambda z, v, _p, _mx: self.f(z, v), xp, u, None, None, self.dt, self.substeps)
        if self.params.steer_lag_s == 0:
            xp = torch.cat((xp[..., :DELTA_ACT], xp[..., DELTA_CMD:DELTA_ACT]), dim=-1)
        return xp

    def rollout(self, xp0: Any, inputs: Any) -> torch.Tensor:
        """Simulate ``inputs`` ``(..., T, 1)`` from ``xp0`` ``(..., 7)``; gives (..., T+1, 7)."""
        xp = self.check_state(xp0, "xp0")
        inputs = as_tensor(inputs, "inputs")
        if inputs.ndim < 2 or inputs.shape[-1] != NU:
            raise InvalidInputError(
                f"inputs must have shape (..., T, 1), got {tuple(inputs.shape)}"
            )
        check_finite(inputs, "inputs")
        xs = [xp]
        for k in range(inputs.shape[-2]):
            xs.append(self.step(xs[-1], inputs[..., k, :]))
        shape = torch.broadcast_shapes(*(x.shape for x in xs))
        return torch.stack([x.expand(shape) for x in xs], dim=-2)

    def lateral_acceleration(self, xp: Any) -> torch.Tensor:
        """Body-frame lateral acceleration ``vy_dot + vx r`` [m/s^2], shape ``(...)``.

        Equals ``(F_yf cos(delta) + F_yr)/m``, so ``|a_y| <= mu g``.
        """
        xp = self.check_state(xp)
        fyf, fyr = self.tire_forces(xp)
        return (fyf * torch.cos(self._wheel_angle(xp)) + fyr) / self.params.m


# ============================================================================================
# CommonRoad multi-body adapter
# ============================================================================================
# Indices of CommonRoad's MB state (vehiclemodels/vehicle_dynamics_mb.py, 0-based).
_MB_X, _MB_Y, _MB_DELTA, _MB_VX, _MB_PSI, _MB_R, _MB_VY = 0, 1, 2, 3, 4, 5, 10
_MB_NX = 29


class ModelPlant:
    """The MPC's own model as a simulator (``step`` = one RK4 step of ``FrenetBicycle``).

    Plant state = MPC state (6). For ground-truth checks: demonstrations produced by the MPC on
    its own model must be learned back exactly, with exact gradients through ``step``.
    """

    def __init__(self, model: FrenetBicycle):
        self.model = model
        self.dt = model.dt

    def initial_state(self, x: Any) -> torch.Tensor:
        """The MPC state itself."""
        return self.model.check_state(x)

    def observe(self, x: torch.Tensor) -> torch.Tensor:
        """The MPC state itself."""
        return x

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """One RK4 step of ``dt`` with ``u`` held."""
        return self.model.step(x, u)

    def lateral_acceleration(self, x: torch.Tensor) -> torch.Tensor:
        """``vy_dot + vx r`` of the model at zero input [m/s^2]."""
        return self.model.lateral_acceleration(x)


def _wrap_angle(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class CommonRoadPlant:
    """CommonRoad's multi-body model at constant speed, seen through the MPC's Frenet state.

    Parameters
    ----------
    track
        A track with ``to_cartesian(s, d, th) -> (x, y, psi)`` and
        ``to_frenet(x, y, psi, s_guess) -> (s, d, th)`` (e.g. :class:`lmpcil.track.Track`).
    params_id : int
        CommonRoad vehicle parameter set 1-4 (1: Ford Escort, the source of
        :class:`~lmpcil.model.VehicleParams`' mass and geometry).
    dt : float
        Sample time [s] of :meth:`step`.
    vx : float
        Speed set point [m/s] of the body-frame longitudinal velocity (default 50 km/h).
    speed_gain, speed_integral_gain : float
        PI speed controller ``a_x = k_p (vx - v) + k_i int (vx - v) dt`` [1/s, 1/s^2]; its
        integrator is a 30th ODE state so the control is continuous inside each ``dt``. The
        integral term cancels the cornering drag (the speed error in steady cornering at
        9 m/s^2 is < 0.01 m/s). CommonRoad itself limits ``a_x`` (``acceleration_constraints``).
    method : str
        :func:`scipy.integrate.solve_ivp` method. ``"LSODA"`` (default) switches between
        Adams and BDF: the MB model has fast suspension/tire modes and, near zero steering,
        a small chatter from the ``sign(camber)`` terms of its tire model, which LSODA handles
        at 15-30 ms per 0.1 s step (RK45 is about as fast, Radau/BDF slower).
    rtol, atol : float
        Integrator tolerances.

    Notes
    -----
    The input ``u`` is CommonRoad's steering velocity, clipped to the parameter set's
    ``[steering.v_min, steering.v_max]`` (CommonRoad also stops the steering at
    ``steering.min/max``). The MPC state is read as ``vy = x[10]`` (sprung-mass body lateral
    velocity), ``r = x[5]``, ``delta = x[2]``; ``(s, d, th)`` are the projection of the
    global pose ``(x[0], x[1], x[4])`` (centre of gravity) with ``track.to_frenet``, warm
    started at the previous ``s`` plus ``vx dt``. Scalar (one car), NumPy/SciPy, not
    differentiable; :meth:`step` returns torch float64 tensors for interchangeability with
    :class:`NonlinearPlant`.
    """

    nu = NU

    def __init__(
        self,
        track: Any,
        params_id: int = 1,
        dt: float = 0.1,
        vx: float = VehicleParams().vx,
        speed_gain: float = 3.0,
        speed_integral_gain: float = 2.0,
        method: str = "LSODA",
        rtol: float = 1e-6,
        atol: float = 1e-8,
    ) -> None:
        from vehiclemodels.init_mb import init_mb
        from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb
        from vehiclemodels.vehicle_parameters import setup_vehicle_parameters

        if isinstance(params_id, bool) or params_id not in (1, 2, 3, 4):
            raise InvalidInputError(f"params_id must be one of 1, 2, 3, 4, got {params_id!r}")
        self.track = track
        self.params_id = int(params_id)
        self.dt = _check_positive(dt, "dt")
        self.vx = _check_positive(vx, "vx")
        self.speed_gain = _check_positive(speed_gain, "speed_gain")
        if not (math.isfinite(speed_integral_gain) and speed_integral_gain >= 0):
            raise InvalidInputError(
                f"speed_integral_gain must be finite and >= 0, got {speed_integral_gain}"
            )
        self.speed_integral_gain = float(speed_integral_gain)
        self.method = str(method)
        self.rtol = _check_positive(rtol, "rtol")
        self.atol = _check_positive(atol, "atol")
        self.p = setup_vehicle_parameters(vehicle_id=self.params_id)
        self._dynamics = vehicle_dynamics_mb
        self._init_mb = init_mb
        self.rate_limits = (float(self.p.steering.v_min), float(self.p.steering.v_max))
        self.wheelbase = float(self.p.a + self.p.b)
        self._z: np.ndarray | None = None  # MB state (29) + speed integrator (1)
        self._s = 0.0
        self._u = 0.0

    # ------------------------------------------------------------------ helpers
    def equivalent_params(self) -> VehicleParams:
        """:class:`VehicleParams` of the linear bicycle equivalent to this parameter set.

        Mass, yaw inertia, axle distances and steering limits are CommonRoad's; the axle
        cornering stiffnesses are the MB tire model's small-slip stiffness ``|p_ky1| F_z`` at
        the static axle loads (sprung mass split by axle distance plus unsprung mass), and
        ``mu = p_dy1``.
        """
        p = self.p
        g = 9.81
        fzf = p.m_s * g * p.b / (p.a + p.b) + p.m_uf * g
        fzr = p.m_s * g * p.a / (p.a + p.b) + p.m_ur * g
        ky = abs(float(p.tire.p_ky1))
        return VehicleParams(
            m=float(p.m),
            iz=float(p.I_z),
            lf=float(p.a),
            lr=float(p.b),
            cf=ky * fzf,
            cr=ky * fzr,
            vx=self.vx,
            delta_max=float(p.steering.max),
            delta_rate_max=float(p.steering.v_max),
            mu=float(p.tire.p_dy1),
        )

    def _rhs(self, _t: float, z: np.ndarray, u: float) -> list[float]:
        v = z[_MB_VX]
        err = self.vx - v
        acc = self.speed_gain * err + self.speed_integral_gain * z[_MB_NX]
        f = self._dynamics(list(z[:_MB_NX]), [u, acc], self.p)
        f.append(err)
        return f

    def _require_reset(self) -> np.ndarray:
        if self._z is None:
            raise InvalidInputError("CommonRoadPlant: call reset(x) before step()")
        return self._z

    # ------------------------------------------------------------------ public API
    @property
    def mb_state(self) -> np.ndarray:
        """A copy of the 29-element CommonRoad MB state."""
        return self._require_reset()[:_MB_NX].copy()

    @property
    def speed(self) -> float:
        """Body-frame longitudinal velocity ``x[3]`` [m/s]."""
        return float(self._require_reset()[_MB_VX])

    def reset(self, x: Any) -> torch.Tensor:
        """Place the car at the MPC state ``x = (vy, r, s, d, th, delta)`` (shape ``(6,)``).

        The Frenet pose is mapped to the global frame with ``track.to_cartesian``; the MB
        state is CommonRoad's ``init_mb`` with speed ``hypot(vx, vy)`` and sideslip
        ``atan2(vy, vx)`` (so the body velocities are exactly ``vx`` and ``vy``), yaw rate
        ``r`` and wheel angle ``delta``; suspension at rest, wheels rolling.

        Returns
        -------
        torch.Tensor
            The MPC state read back from the MB state, ``(6,)``.
        """
        xt = check_finite(
            check_last_dim(as_tensor(x, "x"), NX, "x", "state (vy, r, s, d, th, delta)"), "x"
        )
        if xt.ndim != 1:
            raise InvalidInputError(
                f"CommonRoadPlant is not batched: x must be (6,), got {tuple(xt.shape)}"
            )
        vy, r, s, d, th, delta = (float(v) for v in xt.detach())
        gx, gy, gpsi = self.track.to_cartesian(
            torch.tensor(s, dtype=DTYPE),
            torch.tensor(d, dtype=DTYPE),
            torch.tensor(th, dtype=DTYPE),
        )
        vel = math.hypot(self.vx, vy)
        beta = math.atan2(vy, self.vx)
        mb = self._init_mb([float(gx), float(gy), delta, vel, float(gpsi), r, beta], self.p)
        self._z = np.asarray([*mb, 0.0], dtype=np.float64)
        self._s = s
        self._u = 0.0
        return self.state()

    def state(self) -> torch.Tensor:
        """The current MPC state ``(vy, r, s, d, th, delta)`` (projection of the MB state)."""
        z = self._require_reset()
        s, d, th = self.track.to_frenet(
            torch.tensor(z[_MB_X], dtype=DTYPE),
            torch.tensor(z[_MB_Y], dtype=DTYPE),
            torch.tensor(z[_MB_PSI], dtype=DTYPE),
            s_guess=torch.tensor(self._s, dtype=DTYPE),
        )
        self._s = float(s)
        return torch.tensor(
            [z[_MB_VY], z[_MB_R], float(s), float(d), _wrap_angle(float(th)), z[_MB_DELTA]],
            dtype=DTYPE,
        )

    def step(self, u: Any) -> torch.Tensor:
        """Advance ``dt`` with steering velocity ``u`` (float or shape ``(1,)``) held.

        Returns
        -------
        torch.Tensor
            The MPC state ``(6,)`` after the step.

        Raises
        ------
        InvalidInputError
            If ``u`` is not finite / not a single value, or :meth:`reset` was not called.
        SolverError
            If ``solve_ivp`` fails.
        """
        ut = check_finite(as_tensor(u, "u"), "u")
        if ut.numel() != 1 or ut.ndim > 1:
            raise InvalidInputError(f"u must be a scalar or have shape (1,), got {tuple(ut.shape)}")
        z = self._require_reset()
        lo, hi = self.rate_limits
        u_c = min(max(float(ut.reshape(())), lo), hi)
        s_prev = self._s
        sol = _solve(self._rhs, z, self.dt, u_c, self.method, self.rtol, self.atol)
        self._z = sol
        self._u = u_c
        self._s = s_prev + self.vx * self.dt  # warm start of the projection
        return self.state()

    def lateral_acceleration(self) -> float:
        """Body-frame lateral acceleration of the sprung mass ``vy_dot + vx r`` [m/s^2]."""
        z = self._require_reset()
        f = self._rhs(0.0, z, self._u)
        return float(f[_MB_VY] + z[_MB_R] * z[_MB_VX])

    def global_pose(self) -> tuple[float, float, float]:
        """Global ``(x, y, psi)`` of the centre of gravity [m, m, rad] (``psi`` unwrapped)."""
        z = self._require_reset()
        return float(z[_MB_X]), float(z[_MB_Y]), float(z[_MB_PSI])


class CommonRoadBatch:
    """Several :class:`CommonRoadPlant` cars behind :class:`NonlinearPlant`'s batched interface
    (``initial_state``, ``step``, ``observe``, ``lateral_acceleration``), so that closed-loop
    evaluation and ``gradient="model"`` training run on the demonstrator's own car.

    The "plant state" is the MPC state ``(B, 6)`` read back from the cars (``s`` unwrapped
    across the start line, as :class:`NonlinearPlant` has it); the multi-body states live in
    the cars, so :meth:`step` must be given the state it last returned. A car whose
    integration fails (e.g. far off the road) is frozen at its last state and listed in
    :attr:`failed`. Not differentiable; one ``solve_ivp`` per car and step (15-30 ms).

    Parameters
    ----------
    track
        The road (see :class:`CommonRoadPlant`).
    **options
        Passed to every :class:`CommonRoadPlant` (``params_id``, ``dt``, ``vx``, ...).
    """

    nx = NX
    nu = NU

    def __init__(self, track: Any, **options: Any) -> None:
        self.track = track
        self.options = options
        self.cars = [CommonRoadPlant(track, **options)]  # the first car checks the options
        self.failed: list[int] = []
        self._s: list[float] = []

    def initial_state(self, x: Any) -> torch.Tensor:
        """Place one car per row of ``x`` (B, 6); returns their states ``(B, 6)``."""
        x = check_finite(
            check_last_dim(as_tensor(x, "x"), NX, "x", "state (vy, r, s, d, th, delta)"), "x"
        )
        if x.ndim != 2:
            raise InvalidInputError(f"x must be (batch, 6), got {tuple(x.shape)}")
        while len(self.cars) < x.shape[0]:
            self.cars.append(CommonRoadPlant(self.track, **self.options))
        self.failed = []
        self._s = [float(v) for v in x[:, S]]
        rows = [self.cars[b].reset(x[b].detach()) for b in range(x.shape[0])]
        return self._unwrapped(rows)

    def _unwrapped(self, rows: list[torch.Tensor]) -> torch.Tensor:
        length = float(self.track.length)
        out = torch.stack(rows)
        if not getattr(self.track, "closed", True):
            return out  # an open road never wraps: s is the car's own arc length
        for b, row in enumerate(rows):
            prev = self._s[b]
            ds = (float(row[S]) - prev) % length
            if ds > length / 2:
                ds -= length
            self._s[b] = prev + ds
            out[b, S] = self._s[b]
        return out

    def observe(self, xp: torch.Tensor) -> torch.Tensor:
        """The MPC state (the plant state is the MPC state)."""
        return xp

    def step(self, xp: torch.Tensor, u: Any) -> torch.Tensor:
        """Advance every car by ``dt`` with its row of ``u`` (B, 1); returns ``(B, 6)``."""
        u = check_finite(as_tensor(u, "u"), "u").reshape(-1)
        batch = xp.shape[0]
        if u.numel() == 1:
            u = u.expand(batch)
        if u.numel() != batch or len(self.cars) < batch:
            raise InvalidInputError(
                f"u must have one value per car ({batch}), got "
                f"{tuple(u.shape)}; call initial_state first"
            )
        rows = []
        for b in range(batch):
            if b in self.failed:
                rows.append(xp[b].detach().clone())
                continue
            try:
                row = self.cars[b].step(float(u[b]))
            except SolverError:
                self.failed.append(b)
                rows.append(xp[b].detach().clone())
                continue
            rows.append(row)
        out = self._unwrapped(rows)
        for b in self.failed:
            out[b] = xp[b].detach()
        return out

    def lateral_acceleration(self, xp: torch.Tensor) -> torch.Tensor:
        """``(B,)`` lateral accelerations of the cars [m/s^2] (0 for failed ones)."""
        return torch.tensor(
            [
                0.0 if b in self.failed else self.cars[b].lateral_acceleration()
                for b in range(xp.shape[0])
            ],
            dtype=DTYPE,
        )


PLANTS = ("nonlinear", "commonroad")


def make_plant(name: str, track: Any, params: VehicleParams | None = None):
    """The batched plant called ``name``: ``"nonlinear"`` (:class:`NonlinearPlant`, Pacejka
    tires, torch) or ``"commonroad"`` (:class:`CommonRoadBatch`, the demonstrator's car)."""
    if name == "nonlinear":
        return NonlinearPlant(params or VehicleParams(), track)
    if name == "commonroad":
        return CommonRoadBatch(track)
    raise InvalidInputError(f"unknown plant {name!r}; expected one of {PLANTS}")


def _solve(
    rhs: Any, z0: np.ndarray, dt: float, u: float, method: str, rtol: float, atol: float
) -> np.ndarray:
    from scipy.integrate import solve_ivp

    sol = solve_ivp(rhs, (0.0, dt), z0, method=method, args=(u,), rtol=rtol, atol=atol)
    if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
        raise SolverError(f"CommonRoadPlant: solve_ivp ({method}) failed: {sol.message}")
    return np.asarray(sol.y[:, -1], dtype=np.float64)


# ============================================================================================
# steady-state cornering
# ============================================================================================
@dataclass(frozen=True)
class SteadyStateResponse:
    """Settled response to a constant wheel angle.

    Attributes
    ----------
    delta : float
        Wheel angle held [rad].
    yaw_rate : float
        Settled yaw rate ``r`` [rad/s] (mean over the averaging window).
    lateral_acceleration : float
        Settled body-frame lateral acceleration [m/s^2] (mean over the window).
    lateral_velocity : float
        Settled body-frame lateral velocity ``vy`` [m/s].
    sideslip : float
        ``atan2(vy, vx)`` [rad].
    spread : float
        ``max - min`` of the yaw rate over the window [rad/s] (how well it settled).
    """

    delta: float
    yaw_rate: float
    lateral_acceleration: float
    lateral_velocity: float
    sideslip: float
    spread: float


def steady_state_response(
    model: FrenetBicycle | NonlinearPlant | CommonRoadPlant,
    delta: float,
    duration: float = 5.0,
    average: float = 1.0,
    s0: float = 0.0,
) -> SteadyStateResponse:
    """Hold the wheel angle ``delta`` (``u = 0``) from straight driving and measure the result.

    The car starts at ``x = (0, 0, s0, 0, 0, delta)`` (for :class:`NonlinearPlant` with
    ``delta_cmd = delta``, so the actuator is settled) and is stepped with zero steering rate
    for ``duration`` seconds; yaw rate and lateral acceleration are averaged over the last
    ``average`` seconds. The Frenet part of the state does not affect ``vy`` and ``r``, but
    keep the path away from the track's curvature singularity (``1 - kappa d = 0``), e.g. use a
    straight track or one whose radius matches the response.

    Parameters
    ----------
    model : FrenetBicycle, NonlinearPlant or CommonRoadPlant
        Anything with the matching ``step`` / ``lateral_acceleration``.
    delta : float
        Wheel angle [rad].
    duration, average : float
        Simulated time and averaging window [s] (``average <= duration``).
    s0 : float
        Initial arc length [m].

    Returns
    -------
    SteadyStateResponse
    """
    duration = _check_positive(duration, "duration")
    average = _check_positive(average, "average")
    if average > duration:
        raise InvalidInputError(f"average ({average}) must be <= duration ({duration})")
    if not math.isfinite(delta):
        raise InvalidInputError(f"delta must be finite, got {delta}")
    dt = model.dt
    n = max(1, round(duration / dt))
    n_avg = max(1, min(n, round(average / dt)))
    x0 = torch.zeros(NX, dtype=DTYPE)
    x0[S] = s0
    x0[DELTA] = delta
    u = torch.zeros(NU, dtype=DTYPE)
    rs: list[float] = []
    ays: list[float] = []
    vys: list[float] = []
    with torch.no_grad():
        if isinstance(model, CommonRoadPlant):
            model.reset(x0)
            for _ in range(n):
                x = model.step(0.0)
                rs.append(float(x[R]))
                vys.append(float(x[VY]))
                ays.append(model.lateral_acceleration())
            vx = model.vx
        elif isinstance(model, NonlinearPlant):
            xp = model.initial_state(x0)
            for _ in range(n):
                xp = model.step(xp, u)
                rs.append(float(xp[R]))
                vys.append(float(xp[VY]))
                ays.append(float(model.lateral_acceleration(xp)))
            vx = model.params.vx
        else:
            x = x0
            for _ in range(n):
                x = model.step(x, u)
                rs.append(float(x[R]))
                vys.append(float(x[VY]))
                ays.append(float(model.lateral_acceleration(x, u)))
            vx = model.params.vx
    r_win = np.asarray(rs[-n_avg:])
    vy_mean = float(np.mean(vys[-n_avg:]))
    return SteadyStateResponse(
        delta=float(delta),
        yaw_rate=float(r_win.mean()),
        lateral_acceleration=float(np.mean(ays[-n_avg:])),
        lateral_velocity=vy_mean,
        sideslip=math.atan2(vy_mean, vx),
        spread=float(r_win.max() - r_win.min()),
    )


def effective_understeer_gradient(
    delta: float, yaw_rate: float, vx: float, wheelbase: float
) -> float:
    """Understeer gradient ``K = (delta - L r / vx) / (vx r)`` [rad/(m/s^2)] of a steady turn.

    From ``delta = L/R + K a_y`` with ``R = vx / r`` and ``a_y = vx r`` (Gillespie 1992).
    """
    if yaw_rate == 0 or vx == 0:
        raise InvalidInputError("yaw_rate and vx must be nonzero")
    return (delta - wheelbase * yaw_rate / vx) / (vx * yaw_rate)
