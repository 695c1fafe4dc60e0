"""The paper's lane-keeping MPC, declared with the public problem API, and ``QPMPC``.

Problem solved at every call, per batch element (state and input as in
:mod:`lmpcil.paper`)::

    min_{u_0..u_{N-1}}  sum_{k=1}^{N-1} [ W_d (d_k - dbar)^2 + W_th th_k^2 ]
                        + W_N (d_N - dbar_N)^2 + sum_{k=0}^{N-1} W_dd u_k^2
    s.t.  x_0 = current state,  x_{k+1} = F(x_k, u_k; stiffness_scale)   (k = 0..N-1)
          -h + margin <= d_k <= h - margin                              (k = 1..N)  "lane"
          |delta_k| <= delta_max                                         (k = 1..N)  "steer"
          |u_k| <= delta_rate_max                                        (k = 0..N-1) "rate"

``h`` is half the lane width ``w/2`` (the rows hold the car's centre of gravity), or
``(w - car_width)/2`` with ``LaneKeepingConfig(hold_whole_car=True)`` (the whole car inside the
lane, its heading neglected). ``F`` is the RK4 step of :class:`~lmpcil.vehicle.FrenetBicycle`
(analytic Jacobians). D1 learns ``W_d, dbar, W_th, W_dd`` (``W_N = 0``); D2 learns ``dbar_N``
from an MLP of the look-ahead curvature. :func:`lane_keeping_problem` is the declaration (it
uses nothing but :mod:`lmpcil.mpc`); :class:`QPMPC` is :class:`~lmpcil.mpc.LinearizedMPC` on
it with the paper's configuration object :class:`LaneKeepingConfig` (which holds the layer's
own :class:`~lmpcil.mpc.LayerConfig`); :class:`LaneKeepingNLP` is :class:`~lmpcil.mpc.NLPMPC`
on it.

A road with its own lane width (a CommonRoad road, :meth:`lmpcil.road.Track.from_commonroad`)
is followed with ``LaneKeepingConfig(lane_width="track")``: where the width changes along the
road, the lane row of stage ``k`` is the nonlinear row ``-1 <= d_k / (h(s_k) - margin) <= 1``
(``h(s) = w(s)/2``, or ``(w(s) - car_width)/2``), linearized along the previous solution like
the model, so each predicted state meets the width at its own predicted station. (Its slack,
with soft rows, is then a fraction of the usable half-width rather than metres, and so are the
row's duals: the exact-penalty rule for ``soft_l1`` below holds in those units.) A
``lane_margin`` at or above the half-width anywhere is refused. A road whose width is constant
gets the box rows of that width.

Soft lane constraints (``LaneKeepingConfig(soft=True)``): each lane row gets a slack
``e_k >= 0`` with cost ``rho1 sum e_k + rho2/2 sum e_k^2`` (exact L1 penalty: with ``rho1``
above the largest lane dual, the slack is zero whenever the hard problem is feasible);
``info.slack`` reports the slack per element and step.

Physical checks when a problem is built (:mod:`lmpcil.problems.feasibility`): the lane at
least as wide as the car (wider with ``hold_whole_car``), a horizon ``N >= 2``, and a road
whose tightest curve the car can follow at its speed
(:func:`~lmpcil.problems.feasibility.check_track_feasible`).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Literal

import torch

from .. import paper
from ..errors import InvalidInputError, UnknownOptionError
from ..interfaces import as_road
from ..mpc.condense import CondensedQP
from ..mpc.config import LayerConfig, NLPConfig
from ..mpc.layer import LinearizedMPC
from ..mpc.nlp import NLPMPC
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
from ..mpc.problem import Parametrization as _Parametrization
from ..mpc.problem import check_horizon as _check_horizon
from ..mpc.results import MPCResult
from ..vehicle import FrenetBicycle, VehicleParams
from ..vehicle.model import frenet_bicycle_ode
from .feasibility import CAR_WIDTH, check_car_width, check_lane_width, check_track_feasible

STATES = paper.STATES
INPUTS = paper.INPUTS
PARAM_NAMES = paper.PARAM_NAMES
PARAM_DEFAULTS = paper.PARAM_DEFAULTS
PARAM_DOCS = {
    "W_d": "lateral-offset weight",
    "dbar": "offset reference [m]",
    "W_th": "heading-error weight",
    "W_dd": "steering-rate weight",
    "W_N": "terminal offset weight",
    "dbar_N": "terminal offset target [m]",
    "lane_margin": "shrinks the lane on both sides [m]",
    "stiffness_scale": "scales both cornering stiffnesses of the model",
}
DEFAULT_LEARNABLE = ("W_d", "dbar", "W_th", "W_dd")


@dataclass(frozen=True)
class LaneKeepingParametrization(_Parametrization):
    """Which of the paper's 8 parameters are learnable, and the values of the others.

    The generic :class:`lmpcil.mpc.Parametrization` with the names checked at construction
    against :data:`PARAM_NAMES`: ``W_d`` lateral-offset weight, ``dbar`` offset reference [m],
    ``W_th`` heading-error weight, ``W_dd`` steering-rate weight, ``W_N`` terminal offset
    weight, ``dbar_N`` terminal offset target [m], ``lane_margin`` [m] (shrinks the lane on both
    sides), ``stiffness_scale`` (scales both cornering stiffnesses of the model). Default
    learnable: ``W_d, dbar, W_th, W_dd``; defaults of the others: :data:`PARAM_DEFAULTS`.
    """

    learnable: tuple[str, ...] | None = DEFAULT_LEARNABLE
    runtime: tuple[str, ...] | None = ()
    fixed: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in (*(self.learnable or ()), *(self.runtime or ()), *self.fixed):
            if name not in PARAM_NAMES:
                raise UnknownOptionError(
                    f"unknown MPC parameter {name!r}; expected one of {', '.join(PARAM_NAMES)}"
                )
        super().__post_init__()

    def resolve(self, theta, batch: int) -> dict[str, torch.Tensor]:
        """All 8 parameters as ``(batch,)`` tensors from ``theta`` (dict or ``(B, P)`` tensor)."""
        return self.bind(paper_parameters()).resolve(theta, batch)


def paper_parameters(
    learnable: tuple[str, ...] = DEFAULT_LEARNABLE, stage_reference_stages: int | None = None
) -> tuple[Parameter, ...]:
    """The 8 parameters of the paper's problem (scalars, defaults :data:`PARAM_DEFAULTS`).

    ``stage_reference_stages``: ``K``, the number of stages the offset cost covers (``N - 1``),
    to declare ``dbar`` as one reference per stage, shape ``(K, 1)`` (the option
    ``LaneKeepingConfig(stage_reference=True)``); None: the paper's one scalar."""
    out = []
    for n in PARAM_NAMES:
        kind: Literal["learnable", "fixed"] = "learnable" if n in learnable else "fixed"
        if n == "dbar" and stage_reference_stages is not None:
            out.append(
                Parameter(
                    n,
                    PARAM_DEFAULTS[n],
                    shape=(stage_reference_stages, 1),
                    kind=kind,
                    doc="offset reference of each stage k = 1..N-1 [m]",
                )
            )
        else:
            out.append(Parameter(n, PARAM_DEFAULTS[n], kind=kind, doc=PARAM_DOCS[n]))
    return tuple(out)


@dataclass(frozen=True)
class LaneKeepingConfig:
    """Configuration of :class:`QPMPC` and :class:`LaneKeepingNLP`: the paper's problem, and the
    layer's configuration for how it is solved.

    Attributes
    ----------
    lane_width : float or "track"
        Lane width ``w`` [m] (constraint ``|d| <= w/2 - margin``; default D1's,
        :data:`lmpcil.paper.DEFAULT_LANE_WIDTH`). At least ``car_width`` (a lane narrower than
        the car is refused); wider than it with ``hold_whole_car``. ``"track"``: the road's own
        width ``w(s)`` (:meth:`lmpcil.road.Track.lane_width`), followed station by station
        (checked when the problem is built for a road; its narrowest point must pass the same
        checks).
    horizon : int
        ``N``, number of steps of ``dt``: an integer >= 2 (not a bool, not a float).
    dt : float
        Sample time [s].
    soft : bool
        Soft lane constraints (L1 + quadratic slack penalty) instead of hard ones.
    soft_l1, soft_l2 : float
        Slack penalty weights ``rho1``, ``rho2``.
    layer : LayerConfig
        How the layer solves and differentiates (solver, ``diff``, SQP, warm starts): the
        generic :class:`lmpcil.mpc.LayerConfig`, whose own checks apply.
    hold_whole_car : bool
        False (default, the paper's): the lane rows hold the car's centre of gravity,
        ``|d| <= w/2``. True: they hold the whole car, ``|d| <= (w - car_width)/2`` (heading
        neglected), which needs a lane wider than the car.
    car_width : float
        The car's width [m] (default :data:`lmpcil.problems.feasibility.CAR_WIDTH`, 1.674 m,
        CommonRoad's vehicle 1, whose parameters :class:`~lmpcil.vehicle.VehicleParams` holds).
    stage_reference : bool
        False (default, the paper's): one offset reference ``dbar`` for every stage. True:
        ``dbar`` is declared per stage, shape ``(N-1, 1)`` (stages ``k = 1..N-1`` of the offset
        cost), so a head can give each stage the reference of the road at its predicted
        station (:class:`lmpcil.learning.MPCPolicyNet` then reads the curvature ahead of each
        stage's station).

    Example
    -------
    >>> from lmpcil.mpc import LayerConfig
    >>> cfg = LaneKeepingConfig(lane_width=4.5, layer=LayerConfig(solver="osqp", sqp_iters=3))
    """

    lane_width: float | str = paper.DEFAULT_LANE_WIDTH
    horizon: int = paper.HORIZON
    dt: float = paper.DT
    soft: bool = False
    soft_l1: float = 1e3
    soft_l2: float = 10.0
    layer: LayerConfig = field(default_factory=LayerConfig)
    hold_whole_car: bool = False
    car_width: float = CAR_WIDTH
    stage_reference: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.stage_reference, bool):
            raise InvalidInputError(
                f"stage_reference must be True or False, got {self.stage_reference!r}"
            )
        if not isinstance(self.layer, LayerConfig):
            raise InvalidInputError(
                f"layer must be a lmpcil.mpc.LayerConfig, got {type(self.layer).__name__}"
            )
        object.__setattr__(self, "horizon", check_horizon(self.horizon))
        if isinstance(self.lane_width, str):
            if self.lane_width != TRACK_WIDTH:
                raise InvalidInputError(
                    f"lane_width must be a number [m] or {TRACK_WIDTH!r} (the road's own "
                    f"width), got {self.lane_width!r}"
                )
            check_car_width(self.car_width, self.hold_whole_car)  # the road's checked later
        else:
            check_lane_width(self.lane_width, self.car_width, self.hold_whole_car)
        if isinstance(self.dt, bool) or not (
            isinstance(self.dt, numbers.Real) and math.isfinite(self.dt) and self.dt > 0
        ):
            raise InvalidInputError(f"dt must be finite and > 0, got {self.dt!r}")

    @property
    def follows_track(self) -> bool:
        """Whether the lane is the road's own width (``lane_width="track"``)."""
        return isinstance(self.lane_width, str)

    @property
    def lane_half_width(self) -> float:
        """The half-width the lane rows allow before ``lane_margin`` [m]: ``w/2``, or
        ``(w - car_width)/2`` with ``hold_whole_car``.

        Raises
        ------
        InvalidInputError
            With ``lane_width="track"`` (the half-width is then the road's, per station:
            :func:`lane_half_width_of`).
        """
        if self.follows_track:
            raise InvalidInputError(
                "lane_width='track': the half-width is the road's, per station; use "
                "lmpcil.problems.lane_keeping.lane_half_width_of(track, config)"
            )
        return check_lane_width(float(self.lane_width), self.car_width, self.hold_whole_car)

    @property
    def lane_rows_hold(self) -> str:
        """What the lane rows keep inside the lane: ``"centre of gravity"`` or ``"whole car"``."""
        return "whole car" if self.hold_whole_car else "centre of gravity"

    def soft_constraint(self) -> Soft | bool:
        """The lane rows' :class:`~lmpcil.mpc.Soft` penalty, or False when they are hard."""
        return Soft(self.soft_l1, self.soft_l2) if self.soft else False

    def problem(self, track, vehicle: VehicleParams | None = None) -> MPCProblem:
        """:func:`lane_keeping_problem` for ``track`` and ``vehicle`` with these settings."""
        return lane_keeping_problem(
            track,
            vehicle,
            self.lane_width,
            self.horizon,
            self.dt,
            self.soft_constraint(),
            hold_whole_car=self.hold_whole_car,
            car_width=self.car_width,
            stage_reference=self.stage_reference,
        )


def check_horizon(horizon) -> int:
    """``horizon`` as an int, checked: an integer >= 2 (the lane-keeping cost needs stages
    1..N-1 and N; :func:`lmpcil.mpc.problem.check_horizon` with ``minimum=2``)."""
    return _check_horizon(horizon, minimum=2)


#: Names this module no longer has, and what replaces each (:func:`__getattr__`).
_REMOVED = {
    "MPCConfig": (
        "MPCConfig was removed (it was a deprecated alias): use "
        "LaneKeepingConfig(lane_width=..., horizon=..., soft=..., "
        "layer=LayerConfig(solver=..., diff=..., sqp_iters=...)), the problem's options and "
        "the layer's apart"
    ),
}


def __getattr__(name: str):
    """A removed name raises an ImportError naming its replacement (``from
    lmpcil.problems.lane_keeping import MPCConfig`` says to use :class:`LaneKeepingConfig`; an
    AttributeError would lose its message in a from-import, so ``hasattr(module, "MPCConfig")``
    raises too)."""
    if name in _REMOVED:
        raise ImportError(_REMOVED[name], name=__name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: ``LaneKeepingConfig(lane_width=TRACK_WIDTH)``: the lane is the road's own width.
TRACK_WIDTH = "track"


def _half_width(half: float):
    """The lane rows' bounds ``-(half - margin)`` and ``half - margin``: functions of the
    parameters alone (:func:`~lmpcil.mpc.problem.of_parameters`), kept along a closed loop."""
    return (
        of_parameters(lambda p: -(half - p["lane_margin"])),
        of_parameters(lambda p: half - p["lane_margin"]),
    )


def check_track_width(
    track, car_width: float = CAR_WIDTH, hold_whole_car: bool = False
) -> tuple[float, float]:
    """``(narrowest, widest)`` of a road's own lane width [m], its narrowest point checked
    against the car like a numeric lane width
    (:func:`~lmpcil.problems.feasibility.check_lane_width`).

    Raises
    ------
    InvalidInputError
        A road without a width of its own (``lane_width="track"`` needs one), or a narrowest
        point narrower than the car (not wider with ``hold_whole_car``).
    """
    road = as_road(track)
    rng = road.lane_width_range
    name = road.name
    if rng is None:
        raise InvalidInputError(
            f"lane_width='track' needs a road with its own lane width, and {name!r} has none "
            "(a CommonRoad road has one: Track.from_commonroad; or Track(..., lane_width=...)); "
            "give the lane width as a number instead"
        )
    check_lane_width(rng[0], car_width, hold_whole_car, name=f"the narrowest lane of {name!r}")
    return rng


def lane_half_width_of(track, config: LaneKeepingConfig, s=None):
    """The half-width the lane rows allow before ``lane_margin`` [m], at stations ``s``.

    With a numeric ``config.lane_width`` it is :attr:`LaneKeepingConfig.lane_half_width` (a
    float, ``s`` ignored); with ``"track"`` it is ``w(s)/2`` (or ``(w(s) - car_width)/2``) of
    the road's own width, a float64 tensor shaped like ``s``.
    """
    if not config.follows_track:
        return config.lane_half_width
    check_track_width(track, config.car_width, config.hold_whole_car)
    w = track.lane_width(s)
    return 0.5 * (w - config.car_width) if config.hold_whole_car else 0.5 * w


def _track_lane_row(track, car: float, soft) -> Nonlinear:
    """The lane row that follows a road's varying width: ``-1 <= d / (h(s) - margin) <= 1``.

    ``h(s) = w(s)/2 - car/2`` (``car`` 0 for the centre of gravity); the analytic Jacobians
    give ``d/ds`` from the width's slope, so the linearized row moves with the predicted
    station."""
    table = track.lane_width_table
    i_s, i_d = STATES.index("s"), STATES.index("d")

    def h(x, u, p, mx):
        parts = mx.unstack(x)
        w = mx.piecewise_linear(table, parts[i_s])
        return mx.stack([parts[i_d] / (0.5 * (w - car) - p["lane_margin"])])

    def jacobians(x, u, p):
        w, dw = table.torch(x[..., i_s])
        den = 0.5 * (w - car) - p["lane_margin"]
        if bool((den <= 0).any()):
            bad = int(torch.nonzero(den <= 0)[0, 0])
            raise InvalidInputError(
                f"lane_margin leaves no lane for batch element {bad}: the half-width there is "
                f"{float((0.5 * (w - car)).min()):.3g} m and the margin "
                f"{float(p['lane_margin'].max()):.3g} m; keep the margin below the half-width"
            )
        d = x[..., i_d]
        hx = x.new_zeros(*x.shape[:-1], 1, x.shape[-1])
        hx[..., 0, i_d] = 1.0 / den
        hx[..., 0, i_s] = -d * 0.5 * dw / den**2
        return (d / den).unsqueeze(-1), hx, u.new_zeros(*u.shape[:-1], 1, u.shape[-1])

    return Nonlinear(
        "lane",
        h=h,
        rows=1,
        lower=-1.0,
        upper=1.0,
        stages=slice(1, None),
        soft=soft,
        jacobians=jacobians,
        uses_inputs=False,
    )


def lane_keeping_dynamics(
    track, vehicle: VehicleParams | None = None, dt: float = paper.DT
) -> Dynamics:
    """The Frenet bicycle (RK4, ``dt``) as a declared model with analytic Jacobians.

    The parameter ``stiffness_scale`` enters the tire coefficients.
    """
    vehicle = vehicle or VehicleParams()
    model = FrenetBicycle(vehicle, track, dt)

    def ode(x, u, p, mx):
        return frenet_bicycle_ode(vehicle, track, x, u, p["stiffness_scale"], mx)

    def step(x, u, p):
        return model.step(x, u, p["stiffness_scale"])

    def jacobians(x, u, p):
        return model.step_jacobians(x, u, p["stiffness_scale"])

    def rollout(x0, inputs, p):
        return model.rollout(x0, inputs, p["stiffness_scale"])

    # step: the FrenetBicycle's own RK4 of the same formulas (tire coefficients once per step);
    # rollout: a whole cold rollout in one compiled call
    return Dynamics(
        states=STATES,
        inputs=INPUTS,
        ode=ode,
        step=step,
        dt=dt,
        jacobians=jacobians,
        rollout=rollout,
    )


def lane_keeping_problem(
    track,
    vehicle: VehicleParams | None = None,
    lane_width: float | str = paper.DEFAULT_LANE_WIDTH,
    horizon: int = paper.HORIZON,
    dt: float = paper.DT,
    soft: bool | Soft = False,
    learnable: tuple[str, ...] = DEFAULT_LEARNABLE,
    *,
    hold_whole_car: bool = False,
    car_width: float = CAR_WIDTH,
    stage_reference: bool = False,
) -> MPCProblem:
    """The paper's MPC problem (D1 and D2 costs, lane/steer/rate rows) as an :class:`MPCProblem`.

    ``learnable`` sets the declared kind of the named parameters (the others are fixed at
    :data:`PARAM_DEFAULTS`); a :class:`Parametrization` can change it per layer. The lane rows
    are ``|d| <= w/2 - lane_margin``, or ``|d| <= (w - car_width)/2 - lane_margin`` with
    ``hold_whole_car``. ``lane_width="track"``: the road's own width (module docstring), its
    narrowest point checked against the car and its widest against the road's curvature.
    ``stage_reference``: ``dbar`` declared as one reference per stage ``k = 1..N-1`` (shape
    ``(N-1, 1)``: a head gives ``(B, N-1, 1)``) instead of the paper's one scalar.

    Raises
    ------
    InvalidInputError
        A horizon that is not an integer >= 2; a lane narrower than the car (not wider with
        ``hold_whole_car``); ``lane_width="track"`` on a road without a width of its own; a
        road the car cannot follow at its speed
        (:func:`~lmpcil.problems.feasibility.check_track_feasible`, run when ``track`` has
        ``kappa_max``, as a :class:`~lmpcil.road.Track` has).
    """
    vehicle = vehicle or VehicleParams()
    track = as_road(track)
    horizon = check_horizon(horizon)
    lane_row: Box | Nonlinear | None = None
    if isinstance(lane_width, str):
        if lane_width != TRACK_WIDTH:
            raise InvalidInputError(
                f"lane_width must be a number [m] or {TRACK_WIDTH!r}, got {lane_width!r}"
            )
        w_min, w_max = check_track_width(track, car_width, hold_whole_car)
        half = check_lane_width(w_min, car_width, hold_whole_car)
        if track.lane_width_varies:
            lane_row = _track_lane_row(track, car_width if hold_whole_car else 0.0, soft)
        lane_width = w_max
    else:
        half = check_lane_width(lane_width, car_width, hold_whole_car)
    if track.kappa_max is not None:
        check_track_feasible(track, vehicle, lane_width)
    lane_lo, lane_hi = _half_width(half)
    if lane_row is None:
        lane_row = Box(
            "lane",
            states=("d",),
            lower=lane_lo,
            upper=lane_hi,
            stages=slice(1, None),
            soft=soft,
        )
    params = paper_parameters(learnable, horizon - 1 if stage_reference else None)
    return MPCProblem(
        name="lane_keeping",
        dynamics=lane_keeping_dynamics(track, vehicle, dt),
        horizon=horizon,
        cost=(
            LSQ("offset", states=("d",), weight="W_d", reference="dbar", stages=slice(1, -1)),
            LSQ("heading", states=("th",), weight="W_th", stages=slice(1, -1)),
            LSQ(
                "terminal", states=("d",), weight="W_N", reference="dbar_N", stages=slice(-1, None)
            ),
            LSQ("steer_rate", inputs=("delta_dot",), weight="W_dd"),
        ),
        constraints=(
            lane_row,
            Box(
                "steer",
                states=("delta",),
                lower=-vehicle.delta_max,
                upper=vehicle.delta_max,
                stages=slice(1, None),
            ),
            Box(
                "rate",
                inputs=("delta_dot",),
                lower=-vehicle.delta_rate_max,
                upper=vehicle.delta_rate_max,
            ),
        ),
        parameters=params,
    )


class QPMPC(LinearizedMPC):
    """The paper's differentiable linearized QP-MPC: ``result = mpc(x0, theta)``.

    :class:`~lmpcil.mpc.LinearizedMPC` on :func:`lane_keeping_problem`.

    Parameters
    ----------
    track : CurvatureProfile
        The road (``kappa(s)``), e.g. :func:`lmpcil.road.load_track`.
    vehicle : VehicleParams
        The car; its steering limits give the box constraints.
    config : LaneKeepingConfig
        Horizon, lane width and soft-constraint options, and the layer's configuration
        (solver, differentiation method, SQP).
    parametrization : Parametrization
        Which parameters ``theta`` carries (the rest are fixed): a
        :class:`lmpcil.mpc.Parametrization` (names checked against the problem's when bound)
        or a :class:`LaneKeepingParametrization` (checked when built; default: learnable
        ``W_d, dbar, W_th, W_dd``).

    Call
    ----
    ``x0``: (B, 6) current states (a single (6,) state is treated as B = 1 and the outputs keep
    the batch dimension). ``theta``: dict of (B,) tensors or a (B, P) tensor in the order of
    ``parametrization.learnable``. Returns :class:`MPCResult` with ``u0`` (B, 1), the planned
    inputs ``u`` (B, N, 1) and states ``x`` (B, N+1, 6) of the QP (the linear prediction),
    differentiable w.r.t. ``theta`` and ``x0`` by the chosen backward method, and ``info``
    (``info.active_lane``, ``active_steer``, ``active_rate``: (B, N) masks; ``info.slack``:
    (B, N) lane slack, zeros in hard mode).

    Raises
    ------
    InvalidInputError
        NaN/inf or wrongly shaped ``x0`` / ``theta``.
        A lane narrower than the car, a horizon that is not an integer >= 2, or a road the
        car cannot follow at its speed (when the layer is built).
    InfeasibleError
        Hard lane constraints cannot be met (names batch index, state and rows); use
        ``LaneKeepingConfig(soft=True)`` to degrade gracefully instead.

    Example
    -------
    >>> from lmpcil.road import load_track
    >>> mpc = QPMPC(load_track())
    >>> res = mpc(torch.zeros(1, 6, dtype=torch.float64),
    ...           {"W_d": 1.0, "dbar": 0.0, "W_th": 1.0, "W_dd": 1.0})
    >>> res.u0.shape
    torch.Size([1, 1])
    """

    def __init__(
        self,
        track,
        vehicle: VehicleParams | None = None,
        config: LaneKeepingConfig | None = None,
        parametrization: _Parametrization | None = None,
    ):
        self.vehicle = vehicle or VehicleParams()
        self.config = _check_config(config)
        cfg = self.config
        super().__init__(
            cfg.problem(track, self.vehicle),
            cfg.layer,
            parametrization or LaneKeepingParametrization(),
        )
        self.model = FrenetBicycle(self.vehicle, track, cfg.dt)
        self.track = track

    def _soft_hint(self) -> str:
        return _SOFT_HINT + "."


#: What an InfeasibleError of the lane-keeping layers suggests: soft lane rows, an option of the
#: Python configuration (there is no command-line flag for it).
_SOFT_HINT = (
    "to allow slack, use soft lane rows: LaneKeepingConfig(soft=True) in Python (an option "
    "of the LaneKeepingConfig, which the command line has no flag for)"
)


def _check_config(config) -> LaneKeepingConfig:
    if config is None:
        return LaneKeepingConfig()
    if not isinstance(config, LaneKeepingConfig):
        raise InvalidInputError(
            f"config must be a LaneKeepingConfig, got {type(config).__name__} (a "
            "LayerConfig goes inside it: LaneKeepingConfig(layer=LayerConfig(...)))"
        )
    return config


class LaneKeepingNLP(NLPMPC):
    """The paper's lane-keeping MPC as an NLP (CasADi; extra ``nlp``): ``mpc(x0, theta)``.

    :class:`~lmpcil.mpc.NLPMPC` on :func:`lane_keeping_problem`, the same declaration that
    :class:`QPMPC` linearizes. ``config`` gives the horizon, ``dt``, lane width, soft lane rows
    and, through its ``layer``, the warm start and the active-set rule of the backward pass
    (``NLPConfig.from_layer(config.layer)``: one :class:`LaneKeepingConfig` drives both
    layers, and its QP-only fields, ``solver``, ``diff``, ``sqp_iters`` ..., are
    :class:`QPMPC`'s). The remaining
    keywords (``solver="ipopt" | "sqpmethod"``, ``tol``, ``max_iter``, ``polish``,
    ``accept_tol``, ``solver_options``) are :class:`~lmpcil.mpc.NLPMPC`'s.
    """

    def __init__(
        self,
        track,
        vehicle: VehicleParams | None = None,
        config: LaneKeepingConfig | None = None,
        parametrization: _Parametrization | None = None,
        **options,
    ):
        vehicle = vehicle or VehicleParams()
        cfg = _check_config(config)
        super().__init__(
            cfg.problem(track, vehicle),
            NLPConfig.from_layer(cfg.layer),
            parametrization or LaneKeepingParametrization(),
            **options,
        )
        self.config = cfg
        self.vehicle = vehicle
        self.track = track
        self.model = FrenetBicycle(vehicle, track, cfg.dt)

    def _infeasible_hint(self) -> str:
        return f"the hard lane constraints cannot be met from this state ({_SOFT_HINT})"


def condense(
    model: FrenetBicycle, x0, xbar, ubar, p, cfg: LaneKeepingConfig, vehicle: VehicleParams
) -> CondensedQP:
    """The paper's condensed QP at ``(xbar, ubar)`` (differentiable in ``x0`` and ``p``).

    Builds the declaration for ``(model.track, vehicle, cfg)`` and condenses it with
    :func:`lmpcil.mpc.condense.condense`; ``p`` holds the 8 parameters as ``(B,)`` tensors.
    For repeated use build a :class:`QPMPC` and call its ``condense``.
    """
    from ..mpc.condense import CompiledProblem
    from ..mpc.condense import condense as _condense

    problem = replace(cfg, dt=model.dt).problem(model.track, vehicle)
    return _condense(CompiledProblem(problem), x0, xbar, ubar, p)


__all__ = [
    "DEFAULT_LEARNABLE",
    "INPUTS",
    "PARAM_DEFAULTS",
    "PARAM_NAMES",
    "STATES",
    "TRACK_WIDTH",
    "LaneKeepingParametrization",
    "LaneKeepingConfig",
    "LaneKeepingNLP",
    "MPCResult",
    "QPMPC",
    "check_horizon",
    "check_track_width",
    "condense",
    "lane_keeping_dynamics",
    "lane_half_width_of",
    "lane_keeping_problem",
    "paper_parameters",
]
