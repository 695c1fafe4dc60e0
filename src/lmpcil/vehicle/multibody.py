"""The demonstrator's car for a whole batch at once: CommonRoad's multi-body equations, compiled.

:class:`MultiBodyBatch` integrates the 29-state multi-body model of CommonRoad's vehicle
models (``vehicle_dynamics_mb``: sprung mass with roll, pitch and heave, front and rear
unsprung masses with roll, heave and lateral compliance, four spinning wheels, combined-slip
Pacejka tires, steering and acceleration limits; Althoff & Wuersching, "CommonRoad: Vehicle
Models", 2020) for every car of a batch, held at constant speed by the same PI speed
controller as :class:`~lmpcil.vehicle.commonroad.CommonRoadPlant`. The equations are written
here from the model's documentation and its reference implementation (the same forces and
moments, organised by wheel corner), compiled with numba, and integrated per car with an
adaptive Dormand-Prince 5(4) scheme whose error control resolves the model's fast modes
(suspension and wheel-spin eigenvalues up to about 420 1/s at 50 km/h) and the jump of the
tire's camber-dependent lateral force at zero camber. :class:`CommonRoadPlant` (CommonRoad's
own Python function through ``scipy.integrate.solve_ivp``) stays the reference it is tested
against (``tests/vehicle/test_multibody.py``; ``benchmarks/multibody_agreement.py``).
"""

from __future__ import annotations

import math
from collections import namedtuple
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError, MissingDependencyError
from ..interfaces import Road, as_road
from ..mpc.validate import (
    DTYPE,
    as_tensor,
    check_count,
    check_finite,
    check_last_dim,
    check_number,
)
from ..paper import DT, NU, NX, S
from .commonroad import car_record, check_car_options
from .model import VehicleParams

# MB state indices (0-based) used outside the right-hand side.
_X, _Y, _DELTA, _VX, _PSI, _R, _VY = 0, 1, 2, 3, 4, 5, 10
#: The multi-body state (29) and the speed controller's integrator.
NZ = 30

# The parameter vector's layout: CommonRoad's names, in this order.
_VEHICLE = (
    "m m_s m_uf m_ur a b I_z I_Phi_s I_y_s I_xz_s I_uf I_ur I_y_w K_zt R_w T_f T_r h_s h_raf "
    "h_rar K_sf K_sdf K_sr K_sdr K_tsf K_tsr K_ras K_rad K_lt D_f D_r E_f E_r T_sb T_se"
).split()
_STEERING = "min max v_min v_max".split()
_LONGITUDINAL = "v_min v_max v_switch a_max".split()
_TIRE = (
    "p_hx1 p_vx1 p_dx1 p_dx3 p_cx1 p_ex1 p_kx1 p_hy1 p_hy3 p_vy1 p_vy3 p_dy1 p_dy3 p_cy1 "
    "p_ey1 p_ky1 r_hx1 r_bx1 r_bx2 r_cx1 r_ex1 r_hy1 r_by1 r_by2 r_by3 r_cy1 r_ey1 r_vy1 "
    "r_vy3 r_vy4 r_vy5 r_vy6"
).split()
_NAMES = (
    _VEHICLE
    + ["steer_" + n for n in _STEERING]
    + ["long_" + n for n in _LONGITUDINAL]
    + _TIRE
    + ["v_set", "k_p", "k_i", "a_y_ext"]
)
_IDX = {n: i for i, n in enumerate(_NAMES)}


def parameter_vector(p: Any, vx: float, speed_gain: float, speed_integral_gain: float):
    """CommonRoad's parameter object ``p`` and the speed controller as one float64 vector."""
    vals = [float(getattr(p, n)) for n in _VEHICLE]
    vals += [float(getattr(p.steering, n)) for n in _STEERING]
    vals += [float(getattr(p.longitudinal, n)) for n in _LONGITUDINAL]
    vals += [float(getattr(p.tire, n)) for n in _TIRE]
    vals += [float(vx), float(speed_gain), float(speed_integral_gain), 0.0]
    return np.asarray(vals, dtype=np.float64)


#: The parameter vector's names, in order (CommonRoad's, then ``v_set, k_p, k_i`` of the speed
#: controller and ``a_y_ext``, an external lateral acceleration [m/s^2] on every mass of the
#: car, positive to the car's left: a road's cross-slope ``g sin(theta)``; 0 in CommonRoad).
PARAMETER_NAMES = tuple(_NAMES)

#: The parameter vector as the compiled kernels read it: a named tuple whose fields are
#: :data:`PARAMETER_NAMES` (``MBParameters(*q)``), so the kernels read each one by name.
MBParameters = namedtuple("MBParameters", PARAMETER_NAMES)  # type: ignore[misc]

_STATUS = {1: "too many integration steps", 2: "non-finite state (the car left the model)"}


def _overridden(p: Any, overrides: dict[str, float]) -> Any:
    """A copy of CommonRoad's parameter object ``p`` with ``overrides`` (names of
    :data:`PARAMETER_NAMES`) set, for ``init_mb``'s static suspension deflection."""
    import copy

    p = copy.deepcopy(p)
    for name, value in overrides.items():
        if name in _VEHICLE:
            setattr(p, name, value)
        elif name in _TIRE:
            setattr(p.tire, name, value)
        elif name.startswith("steer_"):
            setattr(p.steering, name[len("steer_") :], value)
        elif name.startswith("long_"):
            setattr(p.longitudinal, name[len("long_") :], value)
    return p


def _kernels():
    try:
        from . import _mb_kernels
    except ImportError as exc:  # pragma: no cover - numba is a core dependency
        raise MissingDependencyError(
            "the batched multi-body car needs numba: pip install numba"
        ) from exc
    return _mb_kernels


class MultiBodyBatch:
    """A batch of the demonstrator's cars (CommonRoad's multi-body model), integrated at once.

    The same car, inputs, speed controller and state read-out as
    :class:`~lmpcil.vehicle.commonroad.CommonRoadPlant` (one car, CommonRoad's Python function,
    SciPy's LSODA), and the batched interface of
    :class:`~lmpcil.vehicle.pacejka.NonlinearPlant` (``initial_state``, ``step``,
    ``observe``, ``lateral_acceleration``), so closed-loop training and evaluation run on the
    car that drove the demonstrations. Not differentiable: train with ``gradient="model"``.

    Parameters
    ----------
    track
        The road: ``to_cartesian`` and ``to_frenet`` (e.g. :class:`lmpcil.road.Track`).
    params_id : int
        CommonRoad vehicle parameter set 1-4 (1: Ford Escort).
    dt : float
        Sample time of :meth:`step` [s].
    vx, speed_gain, speed_integral_gain : float
        Speed set point [m/s] and the PI speed controller's gains (as ``CommonRoadPlant``).
    rtol, atol : float
        Error tolerances of the adaptive Dormand-Prince 5(4) integration, per car. The
        defaults keep the replay of a demonstration within 1e-6 m of a tightly integrated
        reference over 10 s (``benchmarks/multibody_agreement.py`` has the error study).
    max_steps : int
        Integration steps allowed per car and :meth:`step`; a car that needs more is failed.
    overrides : dict, optional
        CommonRoad parameters to change, by name (e.g. ``{"m": 1400.0}``; tire parameters
        as ``"p_dy1"``; ``"a_y_ext"``: a lateral acceleration on every mass, e.g. a road's
        cross-slope); see :data:`PARAMETER_NAMES`. The initial state (static suspension
        deflection) is computed with the changed parameters.

    Notes
    -----
    A car whose integration fails (its state leaves the model: non-finite forces, e.g. a
    wheel lifted off, or the speed below 0.1 m/s where CommonRoad switches to a kinematic
    model) is frozen at its last state, listed in :attr:`failed` and its reason in
    :attr:`failures`; the others go on.
    """

    nx = NX
    nu = NU

    def __init__(
        self,
        track: Any,
        params_id: int = 1,
        dt: float = DT,
        vx: float = VehicleParams().vx,
        speed_gain: float = 3.0,
        speed_integral_gain: float = 2.0,
        rtol: float = 1e-9,
        atol: float = 1e-11,
        max_steps: int = 20000,
        overrides: dict[str, float] | None = None,
    ) -> None:
        from vehiclemodels.init_mb import init_mb

        from ._parameter_sets import commonroad_parameters

        self.track: Road = as_road(track)
        self.params_id, self.dt, self.vx, self.speed_gain, self.speed_integral_gain = (
            check_car_options(params_id, dt, vx, speed_gain, speed_integral_gain)
        )
        self.rtol = check_number(rtol, "rtol", low=0.0, open_low=True)
        self.atol = check_number(atol, "atol", low=0.0, open_low=True)
        self.max_steps = check_count(max_steps, "max_steps", 1)
        self.p = commonroad_parameters(self.params_id)
        self.q = parameter_vector(self.p, self.vx, self.speed_gain, self.speed_integral_gain)
        self.overrides: dict[str, float] = {}
        for name, value in (overrides or {}).items():
            if name not in _IDX or name in ("v_set", "k_p", "k_i"):
                raise InvalidInputError(
                    f"unknown CommonRoad parameter {name!r}; expected one of "
                    f"{', '.join(n for n in PARAMETER_NAMES if n not in ('v_set', 'k_p', 'k_i'))}"
                )
            if not math.isfinite(float(value)):
                raise InvalidInputError(f"parameter {name} must be finite, got {value!r}")
            self.q[_IDX[name]] = float(value)
            self.overrides[name] = float(value)
        if self.overrides:
            self.p = _overridden(self.p, self.overrides)
        self._init_mb = init_mb
        self._k = _kernels()
        self.rate_limits = (float(self.q[_IDX["steer_v_min"]]), float(self.q[_IDX["steer_v_max"]]))
        self._z = np.zeros((0, NZ))
        self._h = np.zeros(0)
        self._u = np.zeros(0)
        self._s = np.zeros(0)  # unwrapped arc length of each car
        self._s_guess = np.zeros(0)
        self._active = np.zeros(0, dtype=np.bool_)
        self.failed: list[int] = []
        self.failures: dict[int, str] = {}
        self.integration_steps = np.zeros(0, dtype=np.int64)

    # ------------------------------------------------------------------ state
    @property
    def mb_states(self) -> np.ndarray:
        """A copy of the cars' multi-body states ``(B, 29)``."""
        return self._z[:, :29].copy()

    def initial_state(self, x: Any) -> torch.Tensor:
        """Place one car per row of ``x`` ``(B, 6)`` (MPC state ``vy, r, s, d, th, delta``).

        The pose is mapped to the global frame with ``track.to_cartesian``; each car's MB
        state is CommonRoad's ``init_mb`` with speed ``hypot(vx, vy)`` and sideslip
        ``atan2(vy, vx)``, yaw rate ``r``, wheel angle ``delta``; suspension at rest, wheels
        rolling (as :meth:`CommonRoadPlant.reset`). Returns the states read back ``(B, 6)``.
        """
        x = check_finite(
            check_last_dim(as_tensor(x, "x"), NX, "x", "state (vy, r, s, d, th, delta)"), "x"
        )
        if x.ndim != 2:
            raise InvalidInputError(f"x must be (batch, 6), got {tuple(x.shape)}")
        xd = x.detach()
        gx, gy, gpsi = self.track.to_cartesian(xd[:, S], xd[:, 3], xd[:, 4])
        batch = x.shape[0]
        self._z = np.zeros((batch, NZ))
        for b in range(batch):
            vy, r, delta = float(xd[b, 0]), float(xd[b, 1]), float(xd[b, 5])
            pose = [float(gx[b]), float(gy[b]), delta, math.hypot(self.vx, vy), float(gpsi[b])]
            self._z[b, :29] = self._init_mb(pose + [r, math.atan2(vy, self.vx)], self.p)
        self._h = np.full(batch, 1e-3)
        self._u = np.zeros(batch)
        self._active = np.ones(batch, dtype=np.bool_)
        self.failed = []
        self.failures = {}
        self.integration_steps = np.zeros(batch, dtype=np.int64)
        self._s = xd[:, S].numpy().astype(np.float64).copy()
        self._s_guess = self._s.copy()
        return self._read(None)

    def _read(self, previous: torch.Tensor | None) -> torch.Tensor:
        z = self._z
        # (a road of the user's own without it projects with to_frenet: interfaces.ProfileRoad)
        s, d, th = self.track.track_frenet(z[:, _X], z[:, _Y], z[:, _PSI], self._s_guess)
        th = np.arctan2(np.sin(th), np.cos(th))
        self._s_guess = s.copy()
        if self.track.closed:
            length = float(self.track.length)
            ds = np.mod(s - self._s, length)
            ds = np.where(ds > length / 2, ds - length, ds)
            s_unwrapped = self._s + ds
        else:
            s_unwrapped = s
        out = np.stack([z[:, _VY], z[:, _R], s_unwrapped, d, th, z[:, _DELTA]], axis=1)
        out_t = torch.as_tensor(out, dtype=DTYPE)
        if previous is not None:
            for b in self.failed:
                out_t[b] = previous[b].detach()
        keep = self._active
        self._s = np.where(keep, s_unwrapped, self._s)
        return out_t

    def observe(self, xp: torch.Tensor) -> torch.Tensor:
        """The MPC state (the plant state is the MPC state)."""
        return xp

    def step(self, xp: torch.Tensor, u: Any) -> torch.Tensor:
        """Advance every car ``dt`` with its row of ``u`` ``(B, 1)`` held; returns ``(B, 6)``.

        ``xp`` is the state this plant last returned (failed cars keep their row of it).
        """
        u = check_finite(as_tensor(u, "u"), "u").detach().reshape(-1)
        batch = self._z.shape[0]
        if u.numel() == 1:
            u = u.expand(batch)
        if batch == 0 or u.numel() != batch or xp.shape[0] != batch:
            raise InvalidInputError(
                f"u must have one value per car ({batch}) and xp {batch} rows, got u "
                f"{tuple(u.shape)}, xp {tuple(xp.shape)}; call initial_state first"
            )
        lo, hi = self.rate_limits
        self._u = np.clip(u.numpy().astype(np.float64), lo, hi)
        status = np.zeros(batch, dtype=np.int64)
        steps = np.zeros(batch, dtype=np.int64)
        z_before = self._z.copy()
        self._k.step_batch(
            self._z,
            self._u,
            self._active,
            MBParameters(*self.q.tolist()),
            self.dt,
            self.rtol,
            self.atol,
            self._h,
            self.max_steps,
            status,
            steps,
        )
        self.integration_steps += steps
        for idx in np.flatnonzero(status).tolist():
            self._z[idx] = z_before[idx]
            self.failed.append(idx)
            self.failures[idx] = _STATUS.get(int(status[idx]), f"status {int(status[idx])}")
        moving = np.ones(batch, dtype=bool)
        moving[self.failed] = False
        self._s_guess = self._s_guess + np.where(moving, self.vx * self.dt, 0.0)
        return self._read(xp)

    def lateral_acceleration(self, xp: torch.Tensor) -> torch.Tensor:
        """``(B,)`` body-frame lateral accelerations ``vy_dot + vx r`` [m/s^2] (0 if failed)."""
        f = np.zeros_like(self._z)
        self._k.rhs_batch(self._z, self._u, MBParameters(*self.q.tolist()), f)
        out = f[:, _VY] + self._z[:, _R] * self._z[:, _VX]
        out[self.failed] = 0.0
        return torch.as_tensor(out, dtype=DTYPE)

    def global_pose(self, xp: torch.Tensor) -> torch.Tensor:
        """``(B, 3)`` global ``(x, y, psi)`` of the cars' centres of gravity [m, m, rad]
        (``psi`` unwrapped; ``xp`` unused: the cars hold their states)."""
        return torch.as_tensor(self._z[:, [_X, _Y, _PSI]], dtype=DTYPE)

    def speed(self, xp: torch.Tensor) -> torch.Tensor:
        """``(B,)`` body-frame longitudinal velocities of the cars [m/s] (held near
        :attr:`vx` by the speed controller)."""
        return torch.as_tensor(self._z[:, _VX].copy(), dtype=DTYPE)

    def describe(self) -> dict[str, Any]:
        """This plant for a record (JSON-serialisable): ``name`` ``"commonroad"``, ``model``,
        ``params`` (CommonRoad vehicle id and name, :attr:`overrides`, speed set point and
        controller) and ``options`` (``dt``, the integrator's tolerances);
        :func:`lmpcil.vehicle.plant_from_record` builds it back."""
        return car_record(
            "commonroad",
            "CommonRoad multi-body model (vehiclemodels.vehicle_dynamics_mb), 29 states, "
            "batched (lmpcil.vehicle.MultiBodyBatch)",
            self,
            {
                "method": "Dormand-Prince 5(4)",
                "rtol": self.rtol,
                "atol": self.atol,
                "max_steps": self.max_steps,
            },
            self.overrides,
        )


__all__ = [
    "MultiBodyBatch",
    "NZ",
    "PARAMETER_NAMES",
    "parameter_vector",
]
