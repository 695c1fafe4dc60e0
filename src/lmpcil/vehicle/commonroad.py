"""The demonstrator's car: CommonRoad's 29-state multi-body model as a plant.

:class:`CommonRoadPlant` adapts ``vehiclemodels.vehicle_dynamics_mb`` (sprung and unsprung
masses, suspension, roll and pitch, wheel spin, combined-slip Pacejka tires; Althoff &
Wuersching, "CommonRoad: Vehicle Models", 2020), held at constant speed by a PI speed
controller: NumPy/SciPy, one car at a time, not differentiable. :class:`CommonRoadBatch`
drives a batch of them. Both take the MPC's steering-rate input and report the MPC's state.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError, SolverError
from ..interfaces import Road, as_road
from ..mpc.validate import DTYPE, as_tensor, check_finite, check_last_dim, check_number
from ..paper import DT, NU, NX, S
from .model import VehicleParams

# ============================================================================================
# CommonRoad multi-body adapter
# ============================================================================================
# Indices of CommonRoad's MB state (vehiclemodels/vehicle_dynamics_mb.py, 0-based).
_MB_X, _MB_Y, _MB_DELTA, _MB_VX, _MB_PSI, _MB_R, _MB_VY = 0, 1, 2, 3, 4, 5, 10


_MB_NX = 29


def _wrap_angle(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


#: CommonRoad's vehicle parameter sets by id (its ``parameters_vehicle<id>.yaml``).
VEHICLE_NAMES = {1: "Ford Escort", 2: "BMW 320i", 3: "VW Vanagon", 4: "semi-trailer truck"}


def car_record(
    name: str, model: str, car: Any, integrator: dict[str, Any], overrides: dict[str, float]
) -> dict[str, Any]:
    """The record of a multi-body car ``car`` (``params_id, dt, vx, speed_gain,
    speed_integral_gain``) for a plant's ``describe()``."""
    pid = int(car.params_id)
    return {
        "name": name,
        "model": model,
        "params": {
            "params_id": pid,
            "vehicle": f"CommonRoad vehicle {pid} ({VEHICLE_NAMES[pid]})",
            "overrides": {k: float(v) for k, v in overrides.items()},
            "speed_set_point_mps": float(car.vx),
            "speed_controller": {"kp": float(car.speed_gain), "ki": float(car.speed_integral_gain)},
        },
        "options": {"dt": float(car.dt), "integrator": integrator},
    }


def check_car_options(
    params_id: Any, dt: Any, vx: Any, speed_gain: Any, speed_integral_gain: Any
) -> tuple[int, float, float, float, float]:
    """The multi-body car's shared options, checked: ``(params_id, dt, vx, k_p, k_i)``."""
    if isinstance(params_id, bool) or params_id not in (1, 2, 3, 4):
        raise InvalidInputError(f"params_id must be one of 1, 2, 3, 4, got {params_id!r}")
    return (
        int(params_id),
        check_number(dt, "dt", low=0.0, open_low=True),
        check_number(vx, "vx", low=0.0, open_low=True),
        check_number(speed_gain, "speed_gain", low=0.0, open_low=True),
        check_number(speed_integral_gain, "speed_integral_gain", low=0.0),
    )


class CommonRoadPlant:
    """CommonRoad's multi-body model at constant speed, seen through the MPC's Frenet state.

    Parameters
    ----------
    track
        A track with ``to_cartesian(s, d, th) -> (x, y, psi)`` and
        ``to_frenet(x, y, psi, s_guess) -> (s, d, th)`` (e.g. :class:`lmpcil.road.Track`).
    params_id : int
        CommonRoad vehicle parameter set 1-4 (1: Ford Escort, the source of
        :class:`~lmpcil.vehicle.VehicleParams`' mass and geometry).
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
        dt: float = DT,
        vx: float = VehicleParams().vx,
        speed_gain: float = 3.0,
        speed_integral_gain: float = 2.0,
        method: str = "LSODA",
        rtol: float = 1e-6,
        atol: float = 1e-8,
    ) -> None:
        from vehiclemodels.init_mb import init_mb
        from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb

        from ._parameter_sets import commonroad_parameters

        self.track: Road = as_road(track)
        self.params_id, self.dt, self.vx, self.speed_gain, self.speed_integral_gain = (
            check_car_options(params_id, dt, vx, speed_gain, speed_integral_gain)
        )
        self.method = str(method)
        self.rtol = check_number(rtol, "rtol", low=0.0, open_low=True)
        self.atol = check_number(atol, "atol", low=0.0, open_low=True)
        self.p = commonroad_parameters(self.params_id)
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
        assert th is not None  # psi was given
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

    def describe(self) -> dict[str, Any]:
        """This car for a record (JSON-serialisable): ``name`` ``"commonroad-reference"``,
        ``model``, ``params`` (CommonRoad vehicle id and name, speed set point and controller)
        and ``options`` (``dt``, the integrator)."""
        return car_record(
            "commonroad-reference",
            "CommonRoad multi-body model (vehiclemodels.vehicle_dynamics_mb), 29 states, "
            "through CommonRoad's function (lmpcil.vehicle.CommonRoadPlant)",
            self,
            {"method": self.method, "rtol": self.rtol, "atol": self.atol},
            {},
        )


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
        self.track: Road = as_road(track)
        self.options = options
        self.cars = [CommonRoadPlant(self.track, **options)]  # the first car checks the options
        self.dt = self.cars[0].dt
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
        if not self.track.closed:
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

    def describe(self) -> dict[str, Any]:
        """This plant for a record (JSON-serialisable): :meth:`CommonRoadPlant.describe` of
        its cars (``name`` ``"commonroad-reference"``)."""
        return self.cars[0].describe()


def _solve(
    rhs: Any, z0: np.ndarray, dt: float, u: float, method: str, rtol: float, atol: float
) -> np.ndarray:
    from scipy.integrate import solve_ivp

    sol = solve_ivp(rhs, (0.0, dt), z0, method=method, args=(u,), rtol=rtol, atol=atol)
    if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
        raise SolverError(f"CommonRoadPlant: solve_ivp ({method}) failed: {sol.message}")
    return np.asarray(sol.y[:, -1], dtype=np.float64)


__all__ = [
    "VEHICLE_NAMES",
    "CommonRoadBatch",
    "CommonRoadPlant",
]
