"""Evaluation metrics for lane-keeping trajectories.

These are *evaluation* metrics, not training losses: every input (numpy array, torch tensor, or
nested sequence) is detached, moved to the CPU and converted to a numpy ``float64`` array, and all
results are plain Python numbers or numpy arrays.

Conventions (Frenet frame of the road centerline)
--------------------------------------------------
* ``d`` -- lateral offset from the centerline [m], positive to the left.
* ``th`` -- heading error relative to the road tangent [rad], counter-clockwise positive.
* ``lane_width`` -- lane width ``w`` [m]; the lane is ``|d| <= w / 2``.
* ``vx`` -- longitudinal (body-frame) speed [m/s], by default 50 km/h = 13.8889 m/s.
* ``dt`` -- sample time [s], by default 0.1 s (trajectories are sampled at 10 Hz).

Shapes
------
Per-trajectory signals have shape ``(T,)``; the metric functions also accept a batch of
trajectories of shape ``(n_traj, T)`` (time is always the last axis) and then return one value per
trajectory (arrays of shape ``(n_traj,)``). For 1-D input they return Python ``float``/``int``.
:func:`trajectory_metrics` works on a single trajectory and returns a flat JSON-serializable dict.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import InvalidInputError
from .mpc.validate import as_tensor, check_finite, check_number
from .paper import DT, SPEED

__all__ = [
    "DEFAULT_DT",
    "DEFAULT_VX",
    "ComfortMetrics",
    "ImitationError",
    "JerkMetrics",
    "SafetyMetrics",
    "comfort",
    "imitation_error",
    "lateral_acceleration_frenet",
    "lateral_jerk",
    "min_time_to_lane_crossing",
    "rms_steering_rate",
    "safety",
    "time_to_lane_crossing",
    "trajectory_metrics",
]

DEFAULT_VX: float = SPEED
"""Default constant speed, 50 km/h expressed in m/s (13.8889 m/s)."""

DEFAULT_DT: float = DT
"""Default sample time [s] (10 Hz)."""

FloatArray = npt.NDArray[np.float64]
FloatOrArray = float | FloatArray
IntOrArray = int | npt.NDArray[np.int64]


# --------------------------------------------------------------------------------------------
# input handling
# --------------------------------------------------------------------------------------------


def _signal(x: Any, name: str, *, batch: bool = True, min_len: int = 1) -> FloatArray:
    """Convert ``x`` to a finite float64 array of shape ``(T,)`` (or ``(n_traj, T)``).

    Raises
    ------
    InvalidInputError
        If ``x`` cannot be converted, has the wrong number of dimensions, is empty, has fewer than
        ``min_len`` samples, or contains NaN/inf.
    """
    if x is None:
        raise InvalidInputError(f"{name} is required, got None")
    t = check_finite(as_tensor(x, name), name)
    arr = np.array(t.detach().cpu().numpy(), dtype=np.float64)  # private copy
    allowed = (1, 2) if batch else (1,)
    if arr.ndim not in allowed:
        want = "(T,) or (n_traj, T)" if batch else "(T,)"
        raise InvalidInputError(f"{name} must have shape {want}, got {tuple(arr.shape)}")
    if arr.size == 0:
        raise InvalidInputError(f"{name} must not be empty, got shape {tuple(arr.shape)}")
    if arr.shape[-1] < min_len:
        raise InvalidInputError(
            f"{name} needs at least {min_len} samples along time, got shape {tuple(arr.shape)}"
        )
    return arr


def _same_shape(a: FloatArray, b: FloatArray, name_a: str, name_b: str) -> None:
    """Raise :class:`InvalidInputError` stating both shapes unless ``a`` and ``b`` match."""
    if a.shape != b.shape:
        raise InvalidInputError(
            f"{name_a} and {name_b} must have the same shape, got {tuple(a.shape)} and "
            f"{tuple(b.shape)}"
        )


def _scalar(x: Any, name: str, *, positive: bool = False, nonnegative: bool = False) -> float:
    """Convert ``x`` (one element, anything :func:`as_tensor` takes) to a finite Python float,
    checked by :func:`~lmpcil.mpc.validate.check_number`: > 0 with ``positive``, >= 0 with
    ``nonnegative``."""
    t = as_tensor(x, name)
    if t.numel() != 1:
        raise InvalidInputError(f"{name} must be a scalar, got shape {tuple(t.shape)}")
    value = float(t.detach().cpu().reshape(()).item())
    low = 0.0 if positive or nonnegative else None
    return check_number(value, name, low=low, open_low=positive)


def _scalar_or_like(x: Any, like: FloatArray, name: str, like_name: str) -> float | FloatArray:
    """Return ``x`` as a finite float (if scalar) or as an array with the shape of ``like``."""
    t = as_tensor(x, name)
    if t.ndim == 0:
        return _scalar(t, name)
    arr = _signal(t, name)
    _same_shape(like, arr, like_name, name)
    return arr


def _width_like(lane_width: Any, like: FloatArray) -> float | FloatArray:
    """The lane width: a float > 0, or (a road whose width varies) one width > 0 per sample of
    ``like`` [m]."""
    t = as_tensor(lane_width, "lane_width")
    w = _scalar(t, "lane_width") if t.numel() == 1 else _scalar_or_like(t, like, "lane_width", "d")
    if np.ndim(w) == 0:
        if w <= 0.0:
            raise InvalidInputError(f"lane_width must be > 0, got {w}")
    elif not (np.asarray(w) > 0.0).all():
        raise InvalidInputError(f"lane_width must be > 0 at every sample, got {np.min(w)}")
    return w


def _out(x: np.ndarray, *, integer: bool = False) -> Any:
    """Return a Python scalar for 0-d results, else the (per-trajectory) array."""
    if np.ndim(x) == 0:
        return int(x) if integer else float(x)
    return np.asarray(x, dtype=np.int64 if integer else np.float64)


# --------------------------------------------------------------------------------------------
# result containers
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImitationError:
    """Deviation of a lateral-offset trajectory ``d`` from a reference ``d*``.

    Attributes
    ----------
    sum_m : float or ndarray
        Signed bias sum ``sum_t (d_t - d*_t)`` [m].
    rms_m : float or ndarray
        Root-mean-square error ``sqrt(mean_t (d_t - d*_t)^2)`` [m].
    sq : float or ndarray
        Sum of squares ``||d - d*||^2 = sum_t (d_t - d*_t)^2`` [m^2] (the paper's imitation loss).
    mean_m : float or ndarray
        Mean signed error ``mean_t (d_t - d*_t)`` [m].
    """

    sum_m: FloatOrArray
    rms_m: FloatOrArray
    sq: FloatOrArray
    mean_m: FloatOrArray

    def to_dict(self) -> dict[str, Any]:
        """Return the fields as a dict."""
        return asdict(self)


@dataclass(frozen=True)
class SafetyMetrics:
    """Lane-boundary violations of a trajectory.

    Attributes
    ----------
    violations : int or ndarray
        Number of samples with ``|d_t| > w/2 + tol`` (dimensionless count).
    max_excursion_m : float or ndarray
        ``max(0, max_t |d_t| - w/2)`` [m]: how far the vehicle reference point went beyond the lane
        edge (0 when it stayed inside). Independent of ``tol``.
    """

    violations: IntOrArray
    max_excursion_m: FloatOrArray

    def to_dict(self) -> dict[str, Any]:
        """Return the fields as a dict."""
        return asdict(self)


@dataclass(frozen=True)
class ComfortMetrics:
    """Lateral-acceleration comfort measures.

    Attributes
    ----------
    integral_ay2 : float or ndarray
        ``int a_y(t)^2 dt`` by the trapezoidal rule [m^2/s^3].
    max_abs_ay : float or ndarray
        ``max_t |a_y(t)|`` [m/s^2].
    """

    integral_ay2: FloatOrArray
    max_abs_ay: FloatOrArray

    def to_dict(self) -> dict[str, Any]:
        """Return the fields as a dict."""
        return asdict(self)


@dataclass(frozen=True)
class JerkMetrics:
    """Lateral-jerk measures.

    Attributes
    ----------
    rms : float or ndarray
        ``sqrt(mean_t j_t^2)`` with ``j = d a_y / dt`` [m/s^3].
    max : float or ndarray
        ``max_t |j_t|`` [m/s^3].
    """

    rms: FloatOrArray
    max: FloatOrArray

    def to_dict(self) -> dict[str, Any]:
        """Return the fields as a dict."""
        return asdict(self)


# --------------------------------------------------------------------------------------------
# metrics
# --------------------------------------------------------------------------------------------


def imitation_error(d: Any, d_ref: Any) -> ImitationError:
    """Imitation error of a lateral-offset trajectory with respect to a demonstration.

    With ``e_t = d_t - d*_t`` over the ``T`` samples:

    * ``sum_m  = sum_t e_t``            [m]   (signed bias sum)
    * ``rms_m  = sqrt(mean_t e_t^2)``   [m]
    * ``sq     = sum_t e_t^2``          [m^2] (the paper's ``||d - d*||^2``)
    * ``mean_m = mean_t e_t``           [m]

    Parameters
    ----------
    d : array_like or torch.Tensor, shape (T,) or (n_traj, T)
        Lateral offset of the evaluated trajectory [m].
    d_ref : array_like or torch.Tensor, same shape as ``d``
        Reference (demonstrated) lateral offset ``d*`` [m].

    Returns
    -------
    ImitationError
        Floats for 1-D input, arrays of shape ``(n_traj,)`` for batched input.

    Raises
    ------
    InvalidInputError
        On NaN/inf, empty input, wrong dimensionality, or mismatched shapes.
    """
    d_arr = _signal(d, "d")
    ref = _signal(d_ref, "d_ref")
    _same_shape(d_arr, ref, "d", "d_ref")
    e = d_arr - ref
    sq = np.sum(e**2, axis=-1)
    return ImitationError(
        sum_m=_out(np.sum(e, axis=-1)),
        rms_m=_out(np.sqrt(np.mean(e**2, axis=-1))),
        sq=_out(sq),
        mean_m=_out(np.mean(e, axis=-1)),
    )


def safety(d: Any, lane_width: Any, tol: float = 0.0) -> SafetyMetrics:
    """Count lane-boundary violations of a lateral-offset trajectory.

    * ``violations      = #{t : |d_t| > w/2 + tol}`` (a sample exactly on the edge is inside)
    * ``max_excursion_m = max(0, max_t (|d_t| - w_t/2))`` [m] (``w_t = w`` for a constant lane)

    Parameters
    ----------
    d : array_like or torch.Tensor, shape (T,) or (n_traj, T)
        Lateral offset from the centerline [m].
    lane_width : float or array_like
        Lane width ``w`` [m], must be > 0: a number, or one width per sample (the shape of
        ``d``) on a road whose width varies.
    tol : float, optional
        Tolerance [m] added to the half width before counting a violation, must be >= 0.

    Returns
    -------
    SafetyMetrics
        Python ``int``/``float`` for 1-D input, arrays of shape ``(n_traj,)`` for batched input.

    Raises
    ------
    InvalidInputError
        On invalid ``d``, ``lane_width <= 0``, or negative/non-finite ``tol``.
    """
    d_arr = _signal(d, "d")
    half = 0.5 * _width_like(lane_width, d_arr)
    tol_v = _scalar(tol, "tol", nonnegative=True)
    abs_d = np.abs(d_arr)
    violations = np.sum(abs_d > half + tol_v, axis=-1)
    excursion = np.maximum(0.0, np.max(abs_d - half, axis=-1))
    return SafetyMetrics(violations=_out(violations, integer=True), max_excursion_m=_out(excursion))


def comfort(a_y: Any, dt: float = DEFAULT_DT) -> ComfortMetrics:
    """Lateral-acceleration comfort: integral of ``a_y^2`` and peak ``|a_y|``.

    The integral uses the trapezoidal rule over the uniformly sampled signal::

        integral_ay2 = dt * sum_{k=0}^{T-2} (a_k^2 + a_{k+1}^2) / 2      [m^2/s^3]

    so a single sample (``T = 1``) integrates to 0. ``max_abs_ay = max_k |a_k|`` [m/s^2].

    Parameters
    ----------
    a_y : array_like or torch.Tensor, shape (T,) or (n_traj, T)
        Lateral acceleration [m/s^2].
    dt : float, optional
        Sample time [s], must be > 0.

    Returns
    -------
    ComfortMetrics
        Floats for 1-D input, arrays of shape ``(n_traj,)`` for batched input.

    Raises
    ------
    InvalidInputError
        On invalid ``a_y`` or ``dt <= 0``.
    """
    a = _signal(a_y, "a_y")
    dt_v = _scalar(dt, "dt", positive=True)
    a2 = a**2
    integral = dt_v * 0.5 * np.sum(a2[..., 1:] + a2[..., :-1], axis=-1)
    return ComfortMetrics(integral_ay2=_out(integral), max_abs_ay=_out(np.max(np.abs(a), axis=-1)))


def lateral_acceleration_frenet(
    vy: Any, yaw_rate: Any, vx: Any = DEFAULT_VX, dt: float = DEFAULT_DT
) -> FloatArray:
    """Body-frame lateral acceleration reconstructed from sampled states.

    ``a_y = d vy / dt + vx * r``  [m/s^2]

    where ``vy`` is the body-frame lateral velocity [m/s], ``r`` the yaw rate [rad/s] and ``vx``
    the longitudinal speed [m/s]. The derivative is taken with :func:`numpy.gradient` along time:
    second-order central differences in the interior, first-order one-sided differences at the
    two end samples.

    Parameters
    ----------
    vy : array_like or torch.Tensor, shape (T,) or (n_traj, T), T >= 2
        Lateral velocity in the body frame [m/s].
    yaw_rate : array_like or torch.Tensor, same shape as ``vy``
        Yaw rate [rad/s], counter-clockwise positive.
    vx : float or array_like, optional
        Longitudinal speed [m/s]: a scalar or an array with the shape of ``vy``.
    dt : float, optional
        Sample time [s], must be > 0.

    Returns
    -------
    ndarray, same shape as ``vy``
        Lateral acceleration ``a_y`` [m/s^2] at every sample.

    Raises
    ------
    InvalidInputError
        On NaN/inf, empty input, fewer than 2 samples, mismatched shapes, or ``dt <= 0``.
    """
    vy_arr = _signal(vy, "vy", min_len=2)
    r = _signal(yaw_rate, "yaw_rate")
    _same_shape(vy_arr, r, "vy", "yaw_rate")
    vx_v = _scalar_or_like(vx, vy_arr, "vx", "vy")
    dt_v = _scalar(dt, "dt", positive=True)
    return np.gradient(vy_arr, dt_v, axis=-1) + vx_v * r


def rms_steering_rate(delta_dot: Any) -> FloatOrArray:
    """Root-mean-square steering rate ``sqrt(mean_t delta_dot_t^2)`` [rad/s].

    Parameters
    ----------
    delta_dot : array_like or torch.Tensor, shape (T,) or (n_traj, T)
        Steering-angle rate [rad/s].

    Returns
    -------
    float or ndarray
        RMS steering rate [rad/s]; an array of shape ``(n_traj,)`` for batched input.

    Raises
    ------
    InvalidInputError
        On NaN/inf, empty input, or wrong dimensionality.
    """
    x = _signal(delta_dot, "delta_dot")
    return _out(np.sqrt(np.mean(x**2, axis=-1)))


def lateral_jerk(a_y: Any, dt: float = DEFAULT_DT) -> JerkMetrics:
    """RMS and peak lateral jerk.

    ``j = d a_y / dt`` [m/s^3] by :func:`numpy.gradient` (second-order central differences in the
    interior, first-order one-sided at the ends); ``rms = sqrt(mean_t j_t^2)``,
    ``max = max_t |j_t|``.

    Parameters
    ----------
    a_y : array_like or torch.Tensor, shape (T,) or (n_traj, T), T >= 2
        Lateral acceleration [m/s^2].
    dt : float, optional
        Sample time [s], must be > 0.

    Returns
    -------
    JerkMetrics
        Floats for 1-D input, arrays of shape ``(n_traj,)`` for batched input.

    Raises
    ------
    InvalidInputError
        On invalid ``a_y`` (including fewer than 2 samples) or ``dt <= 0``.
    """
    a = _signal(a_y, "a_y", min_len=2)
    dt_v = _scalar(dt, "dt", positive=True)
    j = np.gradient(a, dt_v, axis=-1)
    return JerkMetrics(
        rms=_out(np.sqrt(np.mean(j**2, axis=-1))), max=_out(np.max(np.abs(j), axis=-1))
    )


def time_to_lane_crossing(d: Any, th: Any, vx: Any, lane_width: Any, vy: Any = None) -> FloatArray:
    """Per-sample time to lane crossing (TLC) by linear extrapolation.

    The simple TLC approximation of Godthelp (1984): the vehicle is assumed to keep its current
    heading relative to the road and its speed, i.e. the lateral rate

        ``d_dot = vx * sin(th) + vy * cos(th)``   [m/s]   (``vy = 0`` if not given)

    is held constant and road curvature is ignored (straight-road extrapolation). Then, with
    ``w`` the lane width,

    * ``TLC = (w/2 - d) / d_dot``    if ``d_dot > 0`` (toward the left edge),
    * ``TLC = (w/2 + d) / (-d_dot)`` if ``d_dot < 0`` (toward the right edge),
    * ``TLC = +inf``                 if ``d_dot == 0``.

    A sample already beyond the edge it is moving toward gets ``TLC = 0`` (the formula is clipped
    at 0 from below).

    Parameters
    ----------
    d : array_like or torch.Tensor, shape (T,) or (n_traj, T)
        Lateral offset [m], positive left.
    th : array_like or torch.Tensor, same shape as ``d``
        Heading error relative to the road [rad], counter-clockwise positive.
    vx : float or array_like
        Longitudinal speed [m/s]: a scalar or an array with the shape of ``d``.
    lane_width : float or array_like
        Lane width ``w`` [m], must be > 0: a number, or one width per sample (the shape of
        ``d``) on a road whose width varies.
    vy : array_like or torch.Tensor, optional
        Body-frame lateral velocity [m/s], same shape as ``d``; treated as 0 if omitted.

    Returns
    -------
    ndarray, same shape as ``d``
        TLC [s] at every sample; ``inf`` where the vehicle does not move laterally.

    Raises
    ------
    InvalidInputError
        On NaN/inf, empty input, mismatched shapes, or ``lane_width <= 0``.
    """
    d_arr = _signal(d, "d")
    th_arr = _signal(th, "th")
    _same_shape(d_arr, th_arr, "d", "th")
    vx_v = _scalar_or_like(vx, d_arr, "vx", "d")
    half = 0.5 * _width_like(lane_width, d_arr)
    d_dot = vx_v * np.sin(th_arr)
    if vy is not None:
        vy_arr = _signal(vy, "vy")
        _same_shape(d_arr, vy_arr, "d", "vy")
        d_dot = d_dot + vy_arr * np.cos(th_arr)
    d_dot = np.broadcast_to(d_dot, d_arr.shape)
    tlc = np.full(d_arr.shape, np.inf, dtype=np.float64)
    left = d_dot > 0.0
    right = d_dot < 0.0
    half = np.broadcast_to(half, d_arr.shape)
    tlc[left] = (half[left] - d_arr[left]) / d_dot[left]
    tlc[right] = (half[right] + d_arr[right]) / (-d_dot[right])
    return np.maximum(tlc, 0.0)


def min_time_to_lane_crossing(
    d: Any, th: Any, vx: Any, lane_width: Any, vy: Any = None
) -> FloatOrArray:
    """Minimum over samples of :func:`time_to_lane_crossing` [s].

    Parameters are those of :func:`time_to_lane_crossing`.

    Returns
    -------
    float or ndarray
        ``min_t TLC_t`` [s] (``inf`` if the vehicle never moves laterally); an array of shape
        ``(n_traj,)`` for batched input.
    """
    return _out(np.min(time_to_lane_crossing(d, th, vx, lane_width, vy), axis=-1))


def trajectory_metrics(
    d: Any,
    d_ref: Any = None,
    *,
    lane_width: Any,
    dt: float = DEFAULT_DT,
    vx: Any = DEFAULT_VX,
    a_y: Any = None,
    vy: Any = None,
    yaw_rate: Any = None,
    th: Any = None,
    delta_dot: Any = None,
) -> dict[str, float | int]:
    """All metrics of one trajectory as a flat, JSON-serializable dict.

    Keys are present only when the inputs they need are given:

    =====================  ===========  =========================================================
    key                    unit         definition (needs)
    =====================  ===========  =========================================================
    ``imitation_sq``       m^2          ``sum_t (d_t - d*_t)^2`` (``d_ref``)
    ``imitation_rms_m``    m            ``sqrt(mean_t (d_t - d*_t)^2)`` (``d_ref``)
    ``imitation_sum_m``    m            ``sum_t (d_t - d*_t)`` (``d_ref``)
    ``imitation_mean_m``   m            ``mean_t (d_t - d*_t)`` (``d_ref``)
    ``safety_violations``  count (int)  ``#{t : |d_t| > w/2}`` (always)
    ``max_excursion_m``    m            ``max(0, max_t |d_t| - w/2)`` (always)
    ``comfort``            m^2/s^3      trapezoidal ``int a_y^2 dt`` (lateral acceleration)
    ``max_abs_ay``         m/s^2        ``max_t |a_y|`` (lateral acceleration)
    ``lateral_jerk_rms``   m/s^3        RMS of ``d a_y / dt`` (lateral acceleration)
    ``lateral_jerk_max``   m/s^3        ``max_t |d a_y / dt|`` (lateral acceleration)
    ``rms_steering_rate``  rad/s        ``sqrt(mean_t delta_dot_t^2)`` (``delta_dot``)
    ``min_tlc_s``          s            ``min_t TLC_t``, may be ``inf`` (``th``; uses ``vy``)
    =====================  ===========  =========================================================

    The lateral acceleration is ``a_y`` if given; otherwise, if both ``vy`` and ``yaw_rate`` are
    given, it is reconstructed by :func:`lateral_acceleration_frenet`. If neither is available the
    comfort and jerk keys are omitted. See :func:`imitation_error`, :func:`safety`,
    :func:`comfort`, :func:`lateral_jerk`, :func:`rms_steering_rate` and
    :func:`time_to_lane_crossing` for the exact definitions.

    Parameters
    ----------
    d : array_like or torch.Tensor, shape (T,)
        Lateral offset [m], positive left.
    d_ref : array_like or torch.Tensor, shape (T,), optional
        Reference (demonstrated) lateral offset [m].
    lane_width : float or array_like
        Lane width ``w`` [m], must be > 0: a number, or one width per sample (the shape of
        ``d``) on a road whose width varies.
    dt : float, optional
        Sample time [s], must be > 0 (default 0.1 s).
    vx : float or array_like, optional
        Longitudinal speed [m/s] (default 50 km/h), scalar or shape (T,).
    a_y : array_like or torch.Tensor, shape (T,), optional
        Lateral acceleration [m/s^2]; needs T >= 2 for the jerk.
    vy : array_like or torch.Tensor, shape (T,), optional
        Body-frame lateral velocity [m/s].
    yaw_rate : array_like or torch.Tensor, shape (T,), optional
        Yaw rate [rad/s].
    th : array_like or torch.Tensor, shape (T,), optional
        Heading error relative to the road [rad].
    delta_dot : array_like or torch.Tensor, shape (T,), optional
        Steering-angle rate [rad/s].

    Returns
    -------
    dict[str, float | int]
        The metrics listed above (Python ``float``; ``safety_violations`` is an ``int``).
        ``min_tlc_s`` may be ``inf``, which :func:`json.dumps` writes as ``Infinity``.

    Raises
    ------
    InvalidInputError
        On any invalid signal (NaN/inf, empty, not 1-D, length different from ``d``), on
        ``lane_width <= 0`` or ``dt <= 0``, or when ``yaw_rate`` is given without ``a_y`` and
        ``vy`` (it could not be used).
    """
    d_arr = _signal(d, "d", batch=False)
    lane_w = _width_like(lane_width, d_arr)
    dt_v = _scalar(dt, "dt", positive=True)
    ref, ay_arr, vy_arr, r_arr, th_arr, dd_arr = _optional_signals(
        d_arr, d_ref, a_y, vy, yaw_rate, th, delta_dot
    )
    vx_v = _scalar_or_like(vx, d_arr, "vx", "d")

    out: dict[str, float | int] = {} if ref is None else _imitation_keys(d_arr, ref)
    sf = safety(d_arr, lane_w)
    out["safety_violations"] = int(sf.violations)
    out["max_excursion_m"] = float(sf.max_excursion_m)
    ay_arr = _lateral_acceleration(ay_arr, vy_arr, r_arr, vx_v, dt_v)
    if ay_arr is not None:
        out.update(_acceleration_keys(ay_arr, dt_v))
    if dd_arr is not None:
        out["rms_steering_rate"] = float(rms_steering_rate(dd_arr))
    if th_arr is not None:
        out["min_tlc_s"] = float(min_time_to_lane_crossing(d_arr, th_arr, vx_v, lane_w, vy_arr))
    return out


def _optional_signals(d_arr: FloatArray, *signals: Any) -> list[FloatArray | None]:
    """The optional signals of :func:`trajectory_metrics` (``d_ref``, ``a_y``, ``vy``,
    ``yaw_rate``, ``th``, ``delta_dot``, in this order), each None or checked like ``d``."""
    out: list[FloatArray | None] = []
    for x, name in zip(signals, ("d_ref", "a_y", "vy", "yaw_rate", "th", "delta_dot"), strict=True):
        if x is None:
            out.append(None)
            continue
        arr = _signal(x, name, batch=False)
        _same_shape(d_arr, arr, "d", name)
        out.append(arr)
    return out


def _imitation_keys(d_arr: FloatArray, ref: FloatArray) -> dict[str, float | int]:
    """The ``imitation_*`` keys of :func:`trajectory_metrics`."""
    im = imitation_error(d_arr, ref)
    return {
        "imitation_sq": float(im.sq),
        "imitation_rms_m": float(im.rms_m),
        "imitation_sum_m": float(im.sum_m),
        "imitation_mean_m": float(im.mean_m),
    }


def _lateral_acceleration(ay_arr, vy_arr, r_arr, vx_v, dt_v: float) -> FloatArray | None:
    """``a_y`` as given, else from ``vy`` and the yaw rate, else None (a yaw rate alone is
    refused: it could not be used)."""
    if ay_arr is None and vy_arr is not None and r_arr is not None:
        ay_arr = lateral_acceleration_frenet(vy_arr, r_arr, vx_v, dt_v)
    elif ay_arr is None and r_arr is not None:
        raise InvalidInputError(
            "yaw_rate was given without a_y or vy; both vy and yaw_rate are needed to compute a_y"
        )
    return ay_arr


def _acceleration_keys(ay_arr: FloatArray, dt_v: float) -> dict[str, float | int]:
    """The comfort and lateral-jerk keys of :func:`trajectory_metrics`."""
    cf = comfort(ay_arr, dt_v)
    jk = lateral_jerk(ay_arr, dt_v)
    return {
        "comfort": float(cf.integral_ay2),
        "max_abs_ay": float(cf.max_abs_ay),
        "lateral_jerk_rms": float(jk.rms),
        "lateral_jerk_max": float(jk.max),
    }
