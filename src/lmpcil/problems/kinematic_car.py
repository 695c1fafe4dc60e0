"""A second, structurally different instance: a kinematic single-track car in Frenet coordinates.

State ``x = (s, d, th, v, delta)`` (arc length [m], lateral offset [m, left +], heading error
[rad], speed [m/s], front-wheel angle [rad]); input ``u = (a, delta_dot)`` (longitudinal
acceleration [m/s^2], steering rate [rad/s]). Continuous model (wheelbase ``L``)::

    s'     = v cos(th) / (1 - kappa(s) d)
    d'     = v sin(th)
    th'    = v tan(delta) / L - kappa(s) s'
    v'     = a
    delta' = delta_dot

discretized by RK4 (``dt``, default 0.1 s). Problem (per batch element)::

    min  sum_{k=1}^{N} [ W_d (d_k - d_ref)^2 + W_th th_k^2 + W_v (v_k - v_ref_k)^2 ]
         + sum_{k=0}^{N-1} [ W_a a_k^2 + W_dd delta_dot_k^2 + W_j (a_k - a_{k-1})^2 ]
    s.t. |d_k| <= w/2 (k = 1..N, "lane"),  0 <= v_k <= v_max ("speed"),
         |delta_k| <= delta_max ("steer"),  a_min <= a_k <= a_max ("accel"),
         |delta_dot_k| <= delta_rate_max ("rate"),
         |v_k^2 tan(delta_k) / L| <= a_lat_max  (k = 1..N, "comfort", nonlinear)

``v_ref`` is a per-stage speed profile (runtime parameter of shape ``(N, 1)``), ``a_prev``
the last applied acceleration (runtime, for the jerk term at ``k = 0``). No Jacobian is
written by hand: the layer differentiates the model and the comfort row with
:mod:`torch.func`. The model is written against :mod:`lmpcil.mpc.ops`, so the NLP layer
transcribes the same function.
"""

from __future__ import annotations

from ..mpc.problem import (
    LSQ,
    Box,
    Dynamics,
    MPCProblem,
    Nonlinear,
    Parameter,
    Soft,
    of_parameters,
)
from ..paper import DEFAULT_LANE_WIDTH, DT, HORIZON

STATES = ("s", "d", "th", "v", "delta")
INPUTS = ("a", "delta_dot")
S, D, TH, V, DELTA = range(5)
WHEELBASE = 2.39  # m (lf + lr of lmpcil.vehicle.VehicleParams)


def kinematic_car_ode(track, wheelbase: float = WHEELBASE):
    """``f(x, u, p, mx)`` of the kinematic single-track car on ``track``."""

    def ode(x, u, p, mx):
        s, d, th, v, delta = mx.unstack(x)
        a, delta_dot = mx.unstack(u)
        kappa = mx.piecewise_linear(track.curvature_table, s)
        s_dot = v * mx.cos(th) / (1.0 - kappa * d)
        return mx.stack(
            [s_dot, v * mx.sin(th), v * mx.tan(delta) / wheelbase - kappa * s_dot, a, delta_dot]
        )

    return ode


def lateral_acceleration(wheelbase: float = WHEELBASE):
    """The comfort row ``h(x) = v^2 tan(delta) / L`` (a state function, ``(..., 1)``)."""

    def h(x, u, p, mx):
        _, _, _, v, delta = mx.unstack(x)
        return mx.stack([v * v * mx.tan(delta) / wheelbase])

    return h


def kinematic_car_problem(
    track,
    horizon: int = HORIZON,
    dt: float = DT,
    lane_width: float = DEFAULT_LANE_WIDTH,
    v_max: float = 20.0,
    a_min: float = -4.0,
    a_max: float = 2.0,
    delta_max: float = 0.5,
    delta_rate_max: float = 0.4,
    a_lat_max: float = 3.0,
    wheelbase: float = WHEELBASE,
    soft_lane: bool | Soft = False,
    v_ref: float = 50 / 3.6,
) -> MPCProblem:
    """The kinematic car's MPC problem (see the module docstring).

    Learnable by default: ``W_d`` and ``d_ref``; runtime (given at every call): ``v_ref``
    (N, 1) and ``a_prev`` (1,); fixed: the other weights and ``a_lat_max``. The argument
    ``v_ref`` is the declared default, used when a :class:`~lmpcil.mpc.Parametrization` fixes
    ``v_ref`` instead of passing it per call.
    """
    half = lane_width / 2.0
    params = (
        Parameter("W_d", 1.0, kind="learnable", doc="lateral-offset weight"),
        Parameter("d_ref", 0.0, kind="learnable", doc="lateral-offset reference [m]"),
        Parameter("W_th", 1.0, doc="heading-error weight"),
        Parameter("W_v", 0.5, doc="speed-tracking weight"),
        Parameter(
            "v_ref",
            v_ref,
            shape=(horizon, 1),
            kind="runtime",
            doc="speed profile over k = 1..N [m/s]",
        ),
        Parameter("W_a", 0.1, doc="acceleration weight"),
        Parameter("W_dd", 5.0, doc="steering-rate weight"),
        Parameter("W_j", 0.5, doc="jerk weight (acceleration change per step)"),
        Parameter(
            "a_prev",
            0.0,
            shape=(1,),
            kind="runtime",
            doc="acceleration applied in the previous step [m/s^2]",
        ),
        Parameter("a_lat_max", a_lat_max, doc="comfort limit on lateral acceleration [m/s^2]"),
    )
    return MPCProblem(
        name="kinematic_car",
        dynamics=Dynamics(
            states=STATES, inputs=INPUTS, ode=kinematic_car_ode(track, wheelbase), dt=dt
        ),
        horizon=horizon,
        cost=(
            LSQ("offset", states=("d",), weight="W_d", reference="d_ref", stages=slice(1, None)),
            LSQ("heading", states=("th",), weight="W_th", stages=slice(1, None)),
            LSQ("speed", states=("v",), weight="W_v", reference="v_ref", stages=slice(1, None)),
            LSQ("accel_effort", inputs=("a",), weight="W_a"),
            LSQ("steer_rate", inputs=("delta_dot",), weight="W_dd"),
            LSQ("jerk", inputs=("a",), weight="W_j", rate=True, previous="a_prev"),
        ),
        constraints=(
            Box(
                "lane",
                states=("d",),
                lower=-half,
                upper=half,
                stages=slice(1, None),
                soft=soft_lane,
            ),
            Box("speed", states=("v",), lower=0.0, upper=v_max, stages=slice(1, None)),
            Box(
                "steer", states=("delta",), lower=-delta_max, upper=delta_max, stages=slice(1, None)
            ),
            Box("accel", inputs=("a",), lower=a_min, upper=a_max),
            Box("rate", inputs=("delta_dot",), lower=-delta_rate_max, upper=delta_rate_max),
            Nonlinear(
                "comfort",
                h=lateral_acceleration(wheelbase),
                rows=1,
                lower=of_parameters(lambda p: -p["a_lat_max"]),
                upper="a_lat_max",
                stages=slice(1, None),
                uses_inputs=False,
            ),
        ),
        parameters=params,
    )


__all__ = [
    "DELTA",
    "INPUTS",
    "STATES",
    "WHEELBASE",
    "D",
    "S",
    "TH",
    "V",
    "kinematic_car_ode",
    "kinematic_car_problem",
    "lateral_acceleration",
]
