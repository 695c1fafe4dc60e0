"""A human steering model that stands in for the paper's (unpublished) human drivers.

The paper's demonstrations came from people on a driving simulator. We replace them by a
published model of human steering, with an individual driving style, driving a vehicle model
of higher fidelity than the MPC's (CommonRoad's multi-body car, :class:`~lmpcil.vehicle.
CommonRoadPlant`). Nothing here uses the MPC.

Steering: two-point visual control
----------------------------------
Salvucci & Gray (2004), "A two-point visual control model of steering", *Perception* 33,
1233-1248, model the steering-wheel angle ``phi`` as driven by the visual angles of a *near
point* (lane position, about 10 m ahead) and a *far point* (road direction, a tangent or
look-ahead point 2-4 s ahead)::

    d phi / dt = k_far * d theta_far / dt + k_near * d theta_near / dt + k_I * theta_near

In discrete form, applied every ``dt`` (Salvucci 2006, "Modeling driver behavior in a cognitive
architecture", *Human Factors* 48, 362-380, whose driver code uses ``k_far = 16``,
``k_near = 4``, ``k_I = 3`` [1/s] with an overall scale of 0.4-0.85 and a 23.6:1 steering
ratio)::

    Delta phi = k_far Delta theta_far + k_near Delta theta_near + k_I theta_near dt

We apply the same rule to the *front-wheel* angle ``delta = phi / ratio`` with the gains
multiplied by ``gain_scale / steering_ratio`` (:attr:`DriverParams.wheel_gains`).

Perception is geometric: the near and far points lie on the driver's *intended path*, the
centerline shifted sideways by a target offset ``d_target(sigma)`` chosen by the driving style
(:class:`StyleD1`, :class:`StyleD2`), at arc lengths ``s + near_distance`` and
``s + vx * far_time``; their angles are measured from the car's global heading ``psi`` at its
position ``(x, y)`` (the plant's global pose), so curvature, heading error and offset all enter
through the geometry, not through a linearization. Because the integral term drives the
near-point angle (a chord, not a tangent) to zero, a driver following this rule cuts every
curve by about ``near_distance^2 / (2 R)`` toward its inner side: natural curve cutting.

Human limitations (each a named parameter of :class:`DriverParams`):

* perception delay ``perception_delay`` (0.15 s; simple reaction/processing times of
  0.12-0.2 s, e.g. Salvucci & Gray 2004; McRuer et al. 1977): the control law sees the visual
  angles and the lane position as they were ``perception_delay`` ago (linear interpolation in a
  buffer of the 10 Hz perceptions);
* neuromuscular lag ``neuromuscular_lag`` (0.1 s first order; arm/hand time constant about
  0.1-0.11 s, McRuer et al. 1977; Pick & Cole 2008): the hand angle follows the intended angle;
* steering noise: an Ornstein-Uhlenbeck process (coloured, not white) added to the hand angle,
  stationary standard deviation ``noise_std`` [rad at the wheels] and correlation time
  ``noise_corr_time`` [s];
* time-to-lane-crossing safety: with the (delayed) lateral position, heading error and lateral
  velocity the driver predicts the TLC by straight-line extrapolation (Godthelp 1984,
  :func:`lmpcil.metrics.time_to_lane_crossing`); below ``tlc_threshold`` a corrective steering
  rate ``tlc_gain * (1 - TLC / tlc_threshold)`` away from the approached edge is added, and the
  style's target is always kept ``edge_margin`` inside the lane edges (Godthelp 1984; van Winsum
  & Godthelp 1996: drivers keep a minimum TLC).

The steering wheel moves at most ``max_steering_rate`` (CommonRoad vehicle 1's 0.4 rad/s).
The driver's command to the plant is that wheel-angle rate, held over each 0.1 s step.

References
----------
* Salvucci, D. D. & Gray, R. (2004). A two-point visual control model of steering.
  *Perception*, 33(10), 1233-1248.
* Salvucci, D. D. (2006). Modeling driver behavior in a cognitive architecture.
  *Human Factors*, 48(2), 362-380.
* McRuer, D. T., Allen, R. W., Weir, D. H. & Klein, R. H. (1977). New results in driver steering
  control models. *Human Factors*, 19(4), 381-397.
* Godthelp, H. (1984). Studies on human vehicle control. PhD thesis, TNO / Delft.
* van Winsum, W. & Godthelp, H. (1996). Speed choice and steering behavior in curve driving.
  *Human Factors*, 38(3), 434-441.
* Coutton-Jean, C., Mestre, D. R., Goulon, C. & Bootsma, R. J. (2009). The role of edge lines
  in curve driving. *Transportation Research Part F*, 12(6), 483-493."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError
from ..interfaces import Road, as_road
from ..mpc.validate import DTYPE, check_number
from ..paper import DELTA, DT, LANE_WIDTH, TH, VY, S


def _positive(obj: Any, names: tuple[str, ...], nonneg: tuple[str, ...] = ()) -> None:
    """Each field ``names`` of ``obj`` a finite number > 0, each of ``nonneg`` >= 0
    (:func:`~lmpcil.mpc.validate.check_number`, the message naming ``Class.field``)."""
    cls = type(obj).__name__
    for name in names + nonneg:
        value = getattr(obj, name)
        if isinstance(value, (np.ndarray, torch.Tensor)):  # stored as given: a plain number only
            raise InvalidInputError(
                f"{cls}.{name} must be a plain number, got {type(value).__name__}: pass float(...)"
            )
        check_number(value, f"{cls}.{name}", low=0.0, open_low=name in names)


def _ou_coefficients(dt: float, corr_time: float, std: float) -> tuple[float, float]:
    """Exact discretization ``n' = a n + b xi`` of an OU process with stationary ``std``."""
    a = math.exp(-dt / corr_time)
    return a, std * math.sqrt(1.0 - a * a)


def _wrap(a: np.ndarray | float) -> Any:
    return np.mod(np.asarray(a) + math.pi, 2.0 * math.pi) - math.pi


# ============================================================================================
# parameters
# ============================================================================================
@dataclass(frozen=True)
class DriverParams:
    """Parameters of :class:`HumanDriver` (all SI; sources in the module docstring).

    Attributes
    ----------
    near_distance : float
        Distance of the near point ahead of the car along the intended path [m] (8 m;
        Salvucci & Gray 2004 place it about 10 m ahead. The integral term makes the car cut
        curves by about ``near_distance^2 / (2 R)``; 10 m gave 0.7 m in the 70 m curves and a
        lap-mean offset near zero in the 4.5 m lane, 8 m gives about 0.45 m).
    far_time : float
        Time headway of the far point [s] (2.0 s, i.e. 27.8 m at 50 km/h; Salvucci & Gray
        2004 use a far point 2-4 s ahead or the tangent point. On this track, whose curves
        start with 15-30 m clothoids, a 4 s / 56 m far point spans whole curves and makes
        the driver turn in far too early).
    k_far, k_near : float
        Salvucci's gains on the far- and near-point angle changes [-] (16 and 4).
    k_i : float
        Salvucci's integral gain on the near-point angle [1/s] (3).
    gain_scale : float
        Overall scale of the three gains [-] (0.4; Salvucci's driver code uses 0.4-0.85).
    steering_ratio : float
        Steering-wheel to front-wheel angle ratio [-] (23.6:1, the value of Salvucci's
        simulator, so that his published gains carry over unchanged). The model is applied to
        the wheel angle with the gains times ``gain_scale / steering_ratio``
        (:attr:`wheel_gains`: 0.27, 0.068 and 0.051 1/s). With a 16:1 ratio and scale 0.4 the
        far-point gain (0.4) is about twice the steady-state feed-forward ``2 L / (vx
        far_time)`` and the car overshoots into every curve.
    perception_delay : float
        Delay between what the road looks like and the control law's use of it [s] (0.15).
    neuromuscular_lag : float
        Time constant of the first-order lag from intended to actual hand angle [s] (0.1).
    noise_std : float
        Stationary standard deviation of the OU steering noise [rad at the front wheels]
        (0.0012 rad, about 1.6 deg at the steering wheel).
    noise_corr_time : float
        Correlation time of the steering noise [s] (0.8).
    tlc_threshold : float
        Predicted time to lane crossing below which the driver corrects [s] (1.5).
    tlc_gain : float
        Corrective steering rate at ``TLC = 0`` [rad/s at the wheels] (0.1), linear in
        ``1 - TLC / tlc_threshold``, directed away from the approached edge.
    edge_margin : float
        The intended path is kept at least this far inside each lane edge [m] (1.0: half a car
        width plus about 0.15 m).
    max_steering_rate : float
        Fastest wheel-angle rate the driver produces [rad/s] (0.4, CommonRoad vehicle 1's limit).
    max_steering_angle : float
        Largest wheel angle [rad] (0.91, CommonRoad vehicle 1's limit).
    dt : float
        Control period [s] (0.1; the driver updates at the MPC rate, the plant integrates the
        continuous model within each period).
    """

    near_distance: float = 8.0
    far_time: float = 2.0
    k_far: float = 16.0
    k_near: float = 4.0
    k_i: float = 3.0
    gain_scale: float = 0.4
    steering_ratio: float = 23.6
    perception_delay: float = 0.15
    neuromuscular_lag: float = 0.1
    noise_std: float = 0.0012
    noise_corr_time: float = 0.8
    tlc_threshold: float = 1.5
    tlc_gain: float = 0.1
    edge_margin: float = 1.0
    max_steering_rate: float = 0.4
    max_steering_angle: float = 0.91
    dt: float = DT

    def __post_init__(self) -> None:
        _positive(
            self,
            (
                "near_distance",
                "far_time",
                "k_far",
                "k_near",
                "k_i",
                "gain_scale",
                "steering_ratio",
                "neuromuscular_lag",
                "noise_corr_time",
                "tlc_threshold",
                "max_steering_rate",
                "max_steering_angle",
                "dt",
            ),
            ("perception_delay", "noise_std", "tlc_gain", "edge_margin"),
        )

    @property
    def wheel_gains(self) -> tuple[float, float, float]:
        """``(k_far, k_near, k_i) * gain_scale / steering_ratio`` for the wheel angle."""
        c = self.gain_scale / self.steering_ratio
        return self.k_far * c, self.k_near * c, self.k_i * c

    def to_dict(self) -> dict[str, float]:
        """The parameters as a JSON-ready dict."""
        return {k: float(v) for k, v in asdict(self).items()}


@dataclass
class StyleState:
    """The slowly varying part of a driving style (mutable; owned by :class:`HumanDriver`).

    Attributes
    ----------
    lap_offset : float
        This lap's preferred offset [m] (drawn at each lap start).
    offset : float
        The preferred offset now [m] (first-order transition toward ``lap_offset``).
    wander : float
        Slow OU wander of the target [m].
    inner_factor : float
        This lap's scale of the curve-dependent inner shift [-].
    """

    lap_offset: float = 0.0
    offset: float = 0.0
    wander: float = 0.0
    inner_factor: float = 1.0


@dataclass(frozen=True)
class TargetStyle:
    """A target lateral position that the driver tracks: offset plus curve-dependent shift.

    ``d_target(sigma, t) = offset(t) + wander(t) + inner_factor * inner_offset *
    tanh(kappa_bar(sigma) / kappa_sat)``, clipped to ``+-(w/2 - edge_margin)``, where
    ``kappa_bar(sigma)`` is the mean curvature over ``[sigma - preview_behind,
    sigma + preview_ahead]`` (so the shift starts before curve entry and returns after the
    exit), ``offset(t)`` moves with time constant ``offset_time_constant`` toward a per-lap
    value drawn uniformly from ``offset_range``, ``wander`` is an OU process
    (``wander_std``, ``wander_corr_time``) and ``inner_factor`` is drawn per lap uniformly
    from ``inner_factor_range``. ``kappa > 0`` (left turn) shifts to ``d > 0`` (left, the
    inner side).

    Attributes
    ----------
    lane_width : float
        Lane width [m].
    offset_range : tuple of float
        Range of the per-lap preferred offset [m] (negative: right of the centerline).
    offset_time_constant : float
        Time constant of the transition to a new lap's offset [s].
    wander_std, wander_corr_time : float
        Slow wander of the target [m] and its correlation time [s].
    inner_offset : float
        Inner shift at saturation [m].
    inner_factor_range : tuple of float
        Range of the per-lap factor on ``inner_offset`` [-].
    kappa_sat : float
        Curvature scale of the ``tanh`` [1/m].
    preview_ahead, preview_behind : float
        Window of the curvature average [m].
    """

    lane_width: float = LANE_WIDTH["D1"]
    offset_range: tuple[float, float] = (-0.45, -0.30)
    offset_time_constant: float = 8.0
    wander_std: float = 0.06
    wander_corr_time: float = 15.0
    inner_offset: float = 0.0
    inner_factor_range: tuple[float, float] = (1.0, 1.0)
    kappa_sat: float = 0.006
    preview_ahead: float = 15.0
    preview_behind: float = 10.0

    def __post_init__(self) -> None:
        _positive(
            self,
            ("lane_width", "offset_time_constant", "wander_corr_time", "kappa_sat"),
            ("wander_std", "inner_offset", "preview_ahead", "preview_behind"),
        )
        for name in ("offset_range", "inner_factor_range"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise InvalidInputError(f"{type(self).__name__}.{name} must be (lo, hi), lo <= hi")

    @property
    def name(self) -> str:
        """Short name of the style."""
        return type(self).__name__

    def new_lap(self, state: StyleState, rng: np.random.Generator, first: bool) -> None:
        """Draw this lap's preferred offset and inner factor (``first``: also jump to them)."""
        state.lap_offset = float(rng.uniform(*self.offset_range))
        state.inner_factor = float(rng.uniform(*self.inner_factor_range))
        if first:
            state.offset = state.lap_offset
            state.wander = float(rng.normal(0.0, self.wander_std))

    def advance(self, state: StyleState, dt: float, rng: np.random.Generator) -> None:
        """Advance the slow processes by ``dt`` [s]."""
        a = math.exp(-dt / self.offset_time_constant)
        state.offset = a * state.offset + (1.0 - a) * state.lap_offset
        aw, bw = _ou_coefficients(dt, self.wander_corr_time, self.wander_std)
        state.wander = aw * state.wander + bw * float(rng.standard_normal())

    def target(self, kappa_bar: np.ndarray, state: StyleState, limit: float) -> np.ndarray:
        """Target offset [m] for the window-averaged curvatures ``kappa_bar``, within ``limit``."""
        shift = state.inner_factor * self.inner_offset * np.tanh(kappa_bar / self.kappa_sat)
        return np.clip(state.offset + state.wander + shift, -limit, limit)

    def to_dict(self) -> dict[str, Any]:
        """The style as a JSON-ready dict (with its name)."""
        out: dict[str, Any] = {"name": self.name}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = [float(x) for x in v] if isinstance(v, tuple) else float(v)
        return out


@dataclass(frozen=True)
class StyleD1(TargetStyle):
    """D1, lane 4.5 m, "just keep the lane": a preferred offset right of the centerline.

    Per lap the preferred offset is drawn in -0.45 ... -0.30 m (the paper's learned
    ``dbar`` was -0.19 to -0.44 m) and wanders slowly (OU, 0.06 m, 15 s). There is no
    explicit curve term (``inner_offset = 0``): the curve cutting is the geometric one of the
    near-point rule (about 0.3-0.5 m in the tight curves), as people cut curves even in
    narrow lanes (Coutton-Jean et al. 2009).
    """

    lane_width: float = LANE_WIDTH["D1"]
    offset_range: tuple[float, float] = (-0.45, -0.30)
    wander_std: float = 0.06
    inner_offset: float = 0.0


@dataclass(frozen=True)
class StyleD2(TargetStyle):
    """D2, lane 8 m, "keep the inner radius of the curves".

    The target moves toward the inner edge by up to about 2.1 m (``inner_offset``, times a
    per-lap factor 0.85-1.1), more in tighter curves (``tanh`` of the curvature; Coutton-Jean
    et al. 2009 found more cutting in wider lanes and tighter curves), starting when the
    curvature 15 m beyond the look-ahead point rises (anticipation) and returning over about
    10 m after the exit. On straights the driver keeps slightly right (-0.35 ... -0.1 m).
    """

    lane_width: float = LANE_WIDTH["D2"]
    offset_range: tuple[float, float] = (-0.35, -0.10)
    wander_std: float = 0.10
    wander_corr_time: float = 15.0
    inner_offset: float = 2.1
    inner_factor_range: tuple[float, float] = (0.85, 1.1)
    kappa_sat: float = 0.006
    preview_ahead: float = 15.0
    preview_behind: float = 10.0


def style_for(dataset: str) -> TargetStyle:
    """The style of dataset ``"D1"`` or ``"D2"``."""
    if dataset == "D1":
        return StyleD1()
    if dataset == "D2":
        return StyleD2()
    raise InvalidInputError(f"unknown dataset {dataset!r}; expected 'D1' or 'D2'")


# ============================================================================================
# the driver
# ============================================================================================
_TABLE_STEP = 0.1  # m, spacing of the driver's numpy table of the road


_OPEN_MARGIN = 100.0  # m, the table's reach past the ends of an open road


class HumanDriver:
    """Two-point visual steering with delay, neuromuscular lag, noise and a driving style.

    Parameters
    ----------
    track : Track
        The road (:class:`lmpcil.road.Track`, or any :class:`~lmpcil.interfaces.Road`).
    style : TargetStyle
        The target lateral position (:class:`StyleD1`, :class:`StyleD2`).
    params : DriverParams, optional
        Driver parameters (defaults documented there).
    seed : int or numpy.random.Generator, optional
        Seed of the driver's noise and style draws.

    Notes
    -----
    Call :meth:`reset` with the car's state and pose, then :meth:`act` once per ``dt`` with
    the state ``x = (vy, r, s, d, th, delta)`` (MPC convention, :mod:`lmpcil.vehicle.model`), the
    global pose ``(x, y, psi)`` and the speed; it returns the steering rate [rad/s] to hold
    over the next ``dt``. Call :meth:`new_lap` when the car crosses the start line.
    """

    def __init__(
        self,
        track: Road,
        style: TargetStyle,
        params: DriverParams | None = None,
        seed: int | np.random.Generator | None = 0,
    ) -> None:
        if not isinstance(style, TargetStyle):
            raise InvalidInputError(f"style must be a TargetStyle, got {type(style).__name__}")
        self.params = params if params is not None else DriverParams()
        if not isinstance(self.params, DriverParams):
            raise InvalidInputError("params must be a DriverParams")
        self.track = road = as_road(track)
        self.style = style
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.limit = 0.5 * style.lane_width - self.params.edge_margin
        if self.limit <= 0:
            raise InvalidInputError(
                f"lane_width {style.lane_width} leaves no room for edge_margin "
                f"{self.params.edge_margin}"
            )
        length = float(road.length)
        self.length = length
        self.closed = bool(road.closed)
        # an open road's tables reach _OPEN_MARGIN past each end (on the arcs that continue
        # the road), so that the previews near the ends look at the road, not at its end point
        margin = 0.0 if self.closed else _OPEN_MARGIN
        n = int(math.ceil((length + 2.0 * margin) / _TABLE_STEP))
        grid = torch.linspace(-margin, length + margin, n + 1, dtype=DTYPE)
        xc, yc, pc = road.centerline(grid)
        kap = road.curvature(grid).numpy()
        self._grid = grid.numpy()
        self._xc, self._yc = xc.numpy(), yc.numpy()
        self._sin, self._cos = np.sin(pc.numpy()), np.cos(pc.numpy())
        # window-averaged curvature kappa_bar on the same grid: a periodic running mean on a
        # closed lap; on an open road the curvature held beyond the table's ends
        na = int(round(style.preview_ahead / _TABLE_STEP))
        nb = int(round(style.preview_behind / _TABLE_STEP))
        ring = kap[:-1] if self.closed else kap
        if self.closed:
            ext = np.concatenate((ring[-nb:] if nb else ring[:0], ring, ring[: na + 1]))
        else:
            ext = np.concatenate((np.full(nb, kap[0]), ring, np.full(na + 1, kap[-1])))
        csum = np.concatenate(([0.0], np.cumsum(ext)))
        width = na + nb + 1
        kbar = (csum[width:] - csum[:-width])[: ring.size] / width
        self._kbar = np.append(kbar, kbar[0]) if self.closed else kbar
        self.style_state = StyleState()
        self._buffer: deque[np.ndarray] = deque()
        self._prev: np.ndarray | None = None
        self._intent = 0.0
        self._hand = 0.0
        self._wheel = 0.0
        self._noise = 0.0
        self.last_target = 0.0

    # ---------------------------------------------------------------------- geometry
    def _interp(self, table: np.ndarray, s: np.ndarray) -> np.ndarray:
        # an open road's tables hold their end values beyond the ends (np.interp clamps)
        return np.interp(np.mod(s, self.length) if self.closed else s, self._grid, table)

    def target_offset(self, sigma: Any) -> np.ndarray:
        """The style's target lateral offset [m] at arc lengths ``sigma`` (now)."""
        kbar = self._interp(self._kbar, np.asarray(sigma, dtype=np.float64))
        return self.style.target(kbar, self.style_state, self.limit)

    def path_point(self, sigma: Any) -> tuple[np.ndarray, np.ndarray]:
        """Global ``(x, y)`` of the intended path (centerline + target offset) at ``sigma``."""
        sig = np.asarray(sigma, dtype=np.float64)
        dt = self.target_offset(sig)
        x = self._interp(self._xc, sig) - dt * self._interp(self._sin, sig)
        y = self._interp(self._yc, sig) + dt * self._interp(self._cos, sig)
        return x, y

    def visual_angles(
        self, s: float, pose: tuple[float, float, float], vx: float
    ) -> tuple[float, float]:
        """Near- and far-point angles [rad] seen from ``pose``, positive to the left."""
        p = self.params
        sig = np.array([s + p.near_distance, s + vx * p.far_time])
        px, py = self.path_point(sig)
        ang = _wrap(np.arctan2(py - pose[1], px - pose[0]) - pose[2])
        return float(ang[0]), float(ang[1])

    # ---------------------------------------------------------------------- control
    def reset(
        self, x: Any, pose: tuple[float, float, float], vx: float, draw_style: bool = True
    ) -> None:
        """Start driving from state ``x`` (6,) at ``pose``.

        ``draw_style`` (default True) draws the first lap's style; False keeps the current one
        (used to re-place the car at the drawn preferred offset).
        """
        xs = np.asarray(torch.as_tensor(x, dtype=DTYPE).detach(), dtype=np.float64)
        if draw_style:
            self.style.new_lap(self.style_state, self.rng, first=True)
        self._buffer.clear()
        self._prev = None
        delta = float(xs[DELTA])
        self._intent = self._hand = self._wheel = delta
        self._noise = 0.0
        self._perceive(xs, pose, vx)

    def new_lap(self) -> None:
        """Draw the next lap's style parameters (the car has crossed the start line)."""
        self.style.new_lap(self.style_state, self.rng, first=False)

    def _perceive(self, xs: np.ndarray, pose: tuple[float, float, float], vx: float) -> None:
        near, far = self.visual_angles(float(xs[S]), pose, vx)
        rec = np.array([near, far, xs[3], xs[TH], xs[VY], vx])
        n_keep = int(math.ceil(self.params.perception_delay / self.params.dt)) + 1
        self._buffer.append(rec)
        while len(self._buffer) > n_keep:
            self._buffer.popleft()

    def _delayed(self) -> np.ndarray:
        """Perception ``perception_delay`` ago (linear interpolation between 10 Hz samples)."""
        lag = self.params.perception_delay / self.params.dt
        i0 = int(math.floor(lag))
        frac = lag - i0
        buf = self._buffer
        newest = len(buf) - 1
        a = buf[max(newest - i0, 0)]
        b = buf[max(newest - i0 - 1, 0)]
        return (1.0 - frac) * a + frac * b

    def tlc(self, d: float, th: float, vy: float, vx: float) -> float:
        """Predicted time to lane crossing [s] (straight extrapolation, inf if not moving)."""
        half = 0.5 * self.style.lane_width
        d_dot = vx * math.sin(th) + vy * math.cos(th)
        if d_dot > 0:
            return max((half - d) / d_dot, 0.0)
        if d_dot < 0:
            return max((half + d) / -d_dot, 0.0)
        return math.inf

    def act(self, x: Any, pose: tuple[float, float, float], vx: float) -> float:
        """Perceive, update the internal state and return the steering rate [rad/s].

        Parameters
        ----------
        x : array_like (6,)
            Current state ``(vy, r, s, d, th, delta)``.
        pose : tuple of float
            Global ``(x, y, psi)`` of the car.
        vx : float
            Longitudinal speed [m/s].

        Returns
        -------
        float
            Wheel-angle rate to hold over the next ``dt``.
        """
        p = self.params
        xs = np.asarray(torch.as_tensor(x, dtype=DTYPE).detach(), dtype=np.float64)
        self._perceive(xs, pose, vx)
        seen = self._delayed()
        near, far, d_seen, th_seen, vy_seen, vx_seen = (float(v) for v in seen)
        prev = self._prev if self._prev is not None else seen
        self._prev = seen
        g_far, g_near, g_i = p.wheel_gains
        d_near = _wrap(near - float(prev[0]))
        d_far = _wrap(far - float(prev[1]))
        change = g_far * d_far + g_near * d_near + g_i * near * p.dt
        tlc = self.tlc(d_seen, th_seen, vy_seen, vx_seen)
        if tlc < p.tlc_threshold:
            away = -1.0 if vx_seen * math.sin(th_seen) + vy_seen * math.cos(th_seen) > 0 else 1.0
            change += away * p.tlc_gain * (1.0 - tlc / p.tlc_threshold) * p.dt
        lim = p.max_steering_angle
        self._intent = min(max(self._intent + float(change), -lim), lim)
        a_nm = 1.0 - math.exp(-p.dt / p.neuromuscular_lag)
        self._hand += a_nm * (self._intent - self._hand)
        an, bn = _ou_coefficients(p.dt, p.noise_corr_time, p.noise_std)
        self._noise = an * self._noise + bn * float(self.rng.standard_normal())
        want = min(max(self._hand + self._noise, -lim), lim)
        rate = min(max((want - self._wheel) / p.dt, -p.max_steering_rate), p.max_steering_rate)
        self._wheel += rate * p.dt
        self.style.advance(self.style_state, p.dt, self.rng)
        self.last_target = float(self.target_offset(float(xs[S])))
        return float(rate)


__all__ = [
    "DriverParams",
    "HumanDriver",
    "StyleD1",
    "StyleD2",
    "StyleState",
    "TargetStyle",
    "style_for",
]
