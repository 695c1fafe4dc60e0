"""The Pacejka plant: a torch Frenet-frame bicycle with Pacejka "magic formula" lateral tires.

:class:`NonlinearPlant` has exact (non small-angle) slip angles, a first-order
steering-actuator lag and steering-rate / steering-angle saturation. It is batched over any
leading dimensions, float64 and differentiable by autograd, so it can serve as the
differentiable simulator of learning by backpropagation through time. It takes the MPC's
steering-rate input ``u = (delta_dot,)`` [rad/s] held over ``dt`` and reports the MPC's state
``x = (vy, r, s, d, th, delta)`` (:mod:`lmpcil.paper`), so it can be swapped for
:class:`~lmpcil.vehicle.model.FrenetBicycle` in a closed loop.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError
from ..interfaces import Road, as_road
from ..mpc.ops import NUMPY_OPS, TORCH_OPS, numpy_fast_path
from ..mpc.problem import rk4
from ..mpc.validate import as_tensor, check_count, check_finite, check_last_dim, check_number
from ..paper import DELTA, DT, NU, NX, PLANT_STATES, VY, R, S
from ._formulas import (
    PlantConstants,
    _pacejka,
    plant_rhs,
    saturated_rate,
    tire_forces,
    wheel_angle,
)
from .model import GRAVITY, CurvatureProfile, VehicleParams

#: Plant-state indices beyond the MPC state's first five: commanded and actual wheel angle.
DELTA_CMD, DELTA_ACT = 5, 6


#: Plant state dimension ``(vy, r, s, d, th, delta_cmd, delta)``.
NXP = 7


PLANT_STATE_NAMES = PLANT_STATES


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


class NonlinearPlant:
    """Frenet bicycle with Pacejka lateral tires and a steering actuator (torch, batched).

    Parameters
    ----------
    params : VehicleParams
        The car; uses ``m, iz, lf, lr, cf, cr, vx, mu, pacejka_c, pacejka_e, steer_lag_s,
        delta_max, delta_rate_max``.
    track : CurvatureProfile
        Gives ``kappa(s)`` and ``dkappa/ds`` (e.g. :class:`lmpcil.road.Track`).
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

    with the same Frenet kinematics ``(s, d, th)`` as :class:`~lmpcil.vehicle.FrenetBicycle`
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
        dt: float = DT,
        substeps: int = 5,
        saturate: bool = True,
    ) -> None:
        if not isinstance(params, VehicleParams):
            raise InvalidInputError(f"params must be a VehicleParams, got {type(params).__name__}")
        self.dt = check_number(dt, "dt", low=0.0, open_low=True)
        check_count(substeps, "substeps", 1)
        self.params = params
        self.track: Road = as_road(track)
        self.substeps = int(substeps)
        self.saturate = bool(saturate)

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
        return wheel_angle(xp[..., DELTA_CMD], xp[..., DELTA_ACT], self.constants)

    def tire_forces(self, xp: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Front and rear axle lateral forces ``(F_yf, F_yr)`` [N], each of shape ``(...)``."""
        vx = torch.as_tensor(self.params.vx, dtype=xp.dtype, device=xp.device)
        return self._tire_forces(xp[..., VY], xp[..., R], self._wheel_angle(xp), vx, TORCH_OPS)

    def _tire_forces(self, vy, r, delta, vx, mx):
        """Axle forces from components, in the math namespace ``mx`` (torch or NumPy)."""
        return tire_forces(vy, r, delta, vx, self.constants, mx)

    @property
    def constants(self) -> PlantConstants:
        """The plant's numbers by name, as :func:`plant_rhs` reads them (a
        :class:`~lmpcil.vehicle._formulas.PlantConstants`: ``m, iz, lf, lr, cf, cr, vx,
        peak_f, peak_r, shape, curvature, steer_lag_s, delta_max, delta_rate_max,
        saturate``)."""
        key = getattr(self, "_constants_key", None)
        if key is None or key[0] is not self.params or key[1] != self.saturate:
            self._constants, self._constants_key = (
                self._make_constants(),
                (
                    self.params,
                    self.saturate,
                ),
            )
        return self._constants

    def _make_constants(self) -> PlantConstants:
        return plant_constants(self.params, self.saturate)

    def _steering_rate(self, xp: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        rate, cmd = torch.broadcast_tensors(u[..., 0], xp[..., DELTA_CMD])
        return self._saturated_rate(rate, cmd, TORCH_OPS)

    def _saturated_rate(self, rate, cmd, mx):
        return saturated_rate(rate, cmd, self.constants, mx)

    def _rhs(self, comps, rate, kappa, vx_t, mx):
        """The seven derivative components (see :func:`plant_rhs`)."""
        return plant_rhs(comps, rate, kappa, vx_t, self.constants, mx)

    def f(self, xp: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Continuous-time derivative ``xp_dot = f(xp, u)``, shape ``(..., 7)``."""
        comps = xp.unbind(-1)
        kappa = self.track.curvature_unchecked(comps[S])  # xp was checked in step()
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
        if numpy_fast_path(xp, u) and self.track.curvature_table is not None:
            return torch.from_numpy(self._step_compiled(xp.detach().numpy(), u.detach().numpy()))
        if numpy_fast_path(xp, u) and self.track.curvature_and_slope_numpy is not None:
            return torch.from_numpy(self._step_numpy(xp.detach().numpy(), u.detach().numpy()))
        xp = rk4(lambda z, v, _p, _mx: self.f(z, v), xp, u, None, None, self.dt, self.substeps)
        act = xp[..., DELTA_ACT]
        reported = wheel_angle(xp[..., DELTA_CMD], act, self.constants)
        if reported is not act:  # an ideal actuator reports delta = delta_cmd
            xp = torch.cat((xp[..., :DELTA_ACT], reported.unsqueeze(-1)), dim=-1)
        return xp

    def _step_compiled(self, xp: np.ndarray, u: np.ndarray) -> np.ndarray:
        """:meth:`step` by the compiled kernel (:mod:`lmpcil.vehicle._frenet_kernels`; the
        same equations, :func:`plant_rhs`, compiled by numba)."""
        from ._frenet_kernels import plant_step_many, table_arrays

        table = self.track.curvature_table  # not None: checked in step()
        if getattr(self, "_table_key", None) is not table:
            self._table, self._table_key = table_arrays(table), table
        lead = xp.shape[:-1]
        m = int(np.prod(lead)) if lead else 1
        z = plant_step_many(
            np.ascontiguousarray(xp.reshape(m, NXP)),
            np.ascontiguousarray(u[..., 0].reshape(m)),
            self.constants,
            float(self.dt),
            self.substeps,
            self._table,
        )
        return z.reshape(lead + (NXP,))

    def _step_numpy(self, xp: np.ndarray, u: np.ndarray) -> np.ndarray:
        """:meth:`step` in NumPy (the reference of the compiled kernel)."""
        z = rk4(
            lambda z, rate, _p, _mx: self._f_numpy(z, rate),
            xp,
            u[..., 0],
            None,
            None,
            self.dt,
            self.substeps,
        )
        z[..., DELTA_ACT] = wheel_angle(z[..., DELTA_CMD], z[..., DELTA_ACT], self.constants)
        return z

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

    def describe(self) -> dict[str, Any]:
        """This plant for a record (JSON-serialisable): ``name`` ``"nonlinear"``, ``model``,
        ``params`` (every :class:`VehicleParams` field, a float) and ``options`` (``dt``,
        ``substeps``, ``saturate``); :func:`lmpcil.vehicle.plant_from_record` builds it back.
        """
        return {
            "name": "nonlinear",
            "model": "lmpcil.vehicle.NonlinearPlant (Pacejka bicycle, steering lag)",
            "params": vehicle_params_record(self.params),
            "options": {"dt": self.dt, "substeps": self.substeps, "saturate": self.saturate},
        }


def plant_constants(params: Any, saturate: bool = True) -> PlantConstants:
    """The Pacejka plant's constants of a car: ``params`` a :class:`VehicleParams`, or a
    mapping of its fields (floats or tensors: :func:`lmpcil.vehicle.identify` fits some);
    the tire peaks ``mu F_z`` at the static axle loads."""
    get = params.__getitem__ if isinstance(params, Mapping) else params.__getattribute__
    w = get("m") * GRAVITY
    wheelbase = get("lf") + get("lr")
    fzf, fzr = w * get("lr") / wheelbase, w * get("lf") / wheelbase  # VehicleParams.axle_loads
    return PlantConstants(
        m=get("m"),
        iz=get("iz"),
        lf=get("lf"),
        lr=get("lr"),
        cf=get("cf"),
        cr=get("cr"),
        vx=get("vx"),
        peak_f=get("mu") * fzf,
        peak_r=get("mu") * fzr,
        shape=get("pacejka_c"),
        curvature=get("pacejka_e"),
        steer_lag_s=get("steer_lag_s"),
        delta_max=get("delta_max"),
        delta_rate_max=get("delta_rate_max"),
        saturate=1.0 if saturate else 0.0,
    )


def vehicle_params_record(params: VehicleParams) -> dict[str, float]:
    """Every field of ``params`` by name, as a float (a car's parameters for a record)."""
    return {f.name: float(getattr(params, f.name)) for f in fields(params)}


__all__ = [
    "DELTA_ACT",
    "DELTA_CMD",
    "NXP",
    "NonlinearPlant",
    "PLANT_STATE_NAMES",
    "pacejka_lateral_force",
    "plant_constants",
    "vehicle_params_record",
]
