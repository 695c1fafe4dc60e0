"""The lane-keeping task as a Gymnasium environment (:class:`LaneKeepingEnv`).

One car at the speed of :class:`~lmpcil.vehicle.VehicleParams` on a track or an open road,
on either plant: ``"nonlinear"`` (the Pacejka plant) or ``"commonroad"`` (the demonstrator's
multi-body car, :class:`~lmpcil.vehicle.MultiBodyBatch`), or on a
:class:`~lmpcil.vehicle.Plant` of the user's own (an object, or a car file).

* **Observation** ``(6 + K,)`` float64: the Frenet state ``(vy, r, s, d, th, delta)`` (the
  MPC's state, :mod:`lmpcil.vehicle.model`) and the curvature at ``K`` look-ahead distances
  (default :data:`lmpcil.road.DEFAULT_LOOKAHEAD`, the context the indirect controller sees).
  Every observation :meth:`~LaneKeepingEnv.reset` and :meth:`~LaneKeepingEnv.step` return
  lies in the observation space.
* **Action** ``(1,)``: the steering rate [rad/s], within the car's limit
  ``VehicleParams.delta_rate_max`` (the action space). Accepted: an array-like of the action
  space's shape ``(1,)`` (numpy array, list, tuple, torch tensor) or one number (a Python
  ``int``/``float``, a numpy scalar, a 0-d array), of an integer or floating dtype. Refused
  with :class:`~lmpcil.errors.InvalidInputError`, the episode left as it was: strings, bools
  (Python or numpy), complex numbers, objects, any other shape (``(1, 1)``, ``(2,)``), NaN and
  inf. A finite action outside the action space is clipped to it.
* **Reward**: with a ``demonstration`` (a :class:`~lmpcil.human.Lap`, or the offsets ``d*``
  per step) the negative squared deviation from it, ``-(d - d*_t)^2`` [m^2] (the imitation
  loss of MPC-BCO per step); without, a lane-keeping reward ``1 - (2 d / w)^2`` (1 on the
  centreline, 0 on the lane edge, negative outside).
* **Termination**: leaving the road, ``|d| > road_factor * w`` (default ``3 w``, the
  road-departure cut-off of the evaluation), or losing control: the car turned across the
  road, ``|th| > pi/2``, or spinning or sliding, ``|r| > 4`` rad/s or ``|vy| > 20`` m/s (the
  tyres hold about ``mu g / vx = 0.7`` rad/s at the car's speed) (:data:`CONTROL_LIMITS`).
  One step from inside these limits stays inside the observation space.
* **Truncation**: at the end of ``laps`` laps of the road (a closed track, or the fraction
  ``laps <= 1`` of an open road), at the end of an open road, or at the end of the
  demonstration.
* **Gymnasium's contract**, enforced: :meth:`~LaneKeepingEnv.step` raises
  :class:`~lmpcil.errors.InvalidInputError` (naming ``reset()``) before the first
  :meth:`~LaneKeepingEnv.reset`, after a refused one, and once an episode has terminated or
  been truncated, until the next successful ``reset``. A plant that fails (a non-finite state,
  or the multi-body car's integrator giving up) raises :class:`~lmpcil.errors.SolverError`
  and also ends the episode.

An MPC policy acts through :func:`as_env_policy`. ``gymnasium.make("lmpcil/LaneKeeping-v0")``
and ``gymnasium.make_vec("lmpcil/LaneKeeping-v0", num_envs=n)`` build it once
:mod:`lmpcil.envs` is imported.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError, SolverError, UnknownOptionError, import_optional
from ..learning import lap_steps
from ..paper import DEFAULT_LANE_WIDTH, DT
from ..problems.feasibility import CAR_WIDTH, check_lane_width, check_track_feasible
from ..problems.lane_keeping import check_track_width
from ..road import DEFAULT_LOOKAHEAD, Track, load_track
from ..vehicle import VehicleParams
from ..vehicle.plant import check_plant, describe_record, make_plant
from ..vehicle.resolve import plant_from_record, resolve_plant, vehicle_params_from

gym = import_optional("gymnasium", "envs", "the Gymnasium environment (lmpcil.envs)")
spaces = gym.spaces

#: The plants an environment can drive.
ENV_PLANTS = ("nonlinear", "commonroad")
#: The keys :meth:`LaneKeepingEnv.reset` accepts in ``options``.
RESET_OPTIONS = ("x0",)
#: The Frenet state's entries (the first 6 of the observation).
STATE_NAMES = ("vy", "r", "s", "d", "th", "delta")

#: The episode terminates when the car leaves these limits (it lost control): ``|vy|`` [m/s],
#: ``|r|`` [rad/s], ``|th|`` [rad]; a start (``reset(options={"x0": ...})``) must lie inside.
CONTROL_LIMITS = {"vy": 20.0, "r": 4.0, "th": math.pi / 2}

_D, _S = 3, 2
#: Bounds of the observation's ``vy`` [m/s], ``r`` [rad/s] and ``th`` [rad]: more than one step
#: beyond the control limits (a step changes ``r`` by at most ``(lf + lr) mu g m / Iz dt``,
#: about 2 rad/s, and ``vy`` by ``(2 mu g + vx |r|) dt``, about 10 m/s), and the margin [m] of
#: ``d`` beyond the road-departure cut-off (more than one step at the largest speed the
#: bounds allow), so the last observation of an episode lies inside.
_VY_MAX, _R_MAX, _TH_MAX, _D_MARGIN = 50.0, 10.0, 4 * math.pi, 10.0
_REAL_KINDS = "iuf"  # numpy dtype kinds of real numbers (bool 'b' and complex 'c' excluded)


def _show(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _number(value: Any, name: str) -> float:
    """A real number (int/float or a numpy real scalar, not a bool), as float; NaN passes."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(
        value, (int, float, np.integer, np.floating)
    ):
        raise InvalidInputError(f"{name} must be a number > 0, got {_show(value)}")
    return float(value)


def _real_array(value: Any, name: str, expected: str) -> np.ndarray:
    """``value`` as a float64 array, refusing what is not real numbers (strings, bools,
    complex, objects)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise InvalidInputError(
            f"{name} must be {expected}, got {_show(value)} ({type(exc).__name__}: {exc})"
        ) from None
    if arr.dtype.kind not in _REAL_KINDS:
        raise InvalidInputError(
            f"{name} must be {expected} (real numbers, an int or float dtype), got "
            f"{_show(value)} of dtype {arr.dtype}; strings, bools and complex numbers are "
            "refused"
        )
    return arr.astype(np.float64)


def _limits() -> str:
    return ", ".join(f"|{k}| <= {v:.4g}" for k, v in CONTROL_LIMITS.items())


def _check_seed(seed: Any) -> int | None:
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInputError(f"seed must be None or an integer >= 0, got {_show(seed)}")
    return int(seed)


def _check_lane(track: Track, follows_track: bool, lane_width, road_factor):
    """``(lane_width, road_factor, own)`` checked: the lane width (the road's narrowest when
    the lane follows it; ``own`` its narrowest and widest, else None) and the cut-off factor."""
    own: tuple[float, float] | None = None
    if follows_track:  # the narrowest point against the car, as `lmpcil lap`
        own = check_track_width(track, CAR_WIDTH)
        lane_width = own[0]
    elif lane_width is None:
        lane_width = DEFAULT_LANE_WIDTH
    for name, v in (("lane_width", lane_width), ("road_factor", road_factor)):
        if not _number(v, name) > 0:
            raise InvalidInputError(f"{name} must be a number > 0, got {v!r}")
    if not follows_track:  # finite, not narrower than the car (as `lmpcil lap`)
        check_lane_width(lane_width, CAR_WIDTH, name="lane_width")
    road_factor = float(road_factor)
    if not math.isfinite(road_factor):
        raise InvalidInputError(f"road_factor must be finite, got {road_factor!r}")
    lane_width = float(lane_width)
    return lane_width, road_factor, own


def _check_start_and_laps(track: Track, random_start, laps, lane_width: float, road_factor: float):
    """Checks ``random_start`` (inside the lane and the road) and ``laps`` (one on an open road)."""
    if (
        isinstance(random_start, (bool, np.bool_))
        or not isinstance(random_start, (int, float, np.integer, np.floating))
        or not 0 <= random_start < lane_width / 2
    ):
        raise InvalidInputError(
            f"random_start must be in [0, lane_width / 2) = [0, {lane_width / 2:g}), "
            f"got {random_start!r}"
        )
    if random_start >= road_factor * lane_width:
        raise InvalidInputError(
            f"random_start {float(random_start):g} m would start the car off the road: "
            f"the episode ends at |d| > road_factor * lane_width = "
            f"{road_factor * lane_width:g} m; lower random_start or raise road_factor"
        )
    if (
        isinstance(laps, (bool, np.bool_))
        or not isinstance(laps, (int, float, np.integer, np.floating))
        or not 0 < laps <= 100
    ):
        raise InvalidInputError(f"laps must be a number in (0, 100], got {laps!r}")
    if not track.closed and laps > 1:
        raise InvalidInputError(
            f"track {track.name!r} is an open road ({track.length:.1f} m), "
            f"driven once from start to end: laps must be at most 1, got {laps!r}"
        )


def _check_lookahead(lookahead) -> tuple[float, ...]:
    """The look-ahead distances [m] (default :data:`DEFAULT_LOOKAHEAD`), checked."""
    raw = DEFAULT_LOOKAHEAD if lookahead is None else lookahead
    ahead = _real_array(raw, "lookahead", "a 1-D sequence of finite distances [m]")
    if ahead.ndim != 1 or not np.all(np.isfinite(ahead)):
        raise InvalidInputError(
            f"lookahead must be a 1-D sequence of finite distances [m], got {_show(raw)}"
        )
    return tuple(float(v) for v in ahead)


def _check_frenet(track: Track, cutoff: float) -> tuple[float, float]:
    """``(kappa_max, kappa_max * cutoff)``; refuses a cut-off that reaches the tightest bend's
    centre, where the Frenet state is not defined."""
    kappa_max = float(track.kappa_max)
    frenet = kappa_max * cutoff
    if not frenet < 1.0:
        raise InvalidInputError(
            f"road_factor * lane_width = {cutoff:g} m (where the episode ends) reaches the "
            f"centre of the tightest bend of {track.name!r} (1 / kappa_max = "
            f"{1.0 / kappa_max:g} m), where the Frenet state (s, d) is not defined; lower "
            "road_factor or lane_width"
        )
    return kappa_max, frenet


def _check_plant_spec(plant: Any) -> None:
    """Refuse a ``plant`` that is none of a name of :data:`ENV_PLANTS`, a car file's path and
    a :class:`~lmpcil.vehicle.Plant` object (the message says what an object lacks)."""
    expected = (
        f"plant must be one of {ENV_PLANTS}, a car file (.json), a plant record (a dict, as "
        "meta.json's 'plant') or a lmpcil.vehicle.Plant"
    )
    if isinstance(plant, Mapping):
        return  # checked by plant_from_record
    if isinstance(plant, str):
        if plant not in ENV_PLANTS and not plant.endswith(".json"):
            raise InvalidInputError(f"{expected} object, got {plant!r}")
    elif not isinstance(plant, Path):
        try:
            check_plant(plant, dt=DT)
        except InvalidInputError as exc:
            raise InvalidInputError(f"{expected} object, got {_show(plant)}: {exc}") from None


def _make_track(track: Any) -> Track:
    """The road of ``track``: a :class:`~lmpcil.road.Track`, a track file's path, its content
    (a dict, :meth:`~lmpcil.road.Track.to_dict`: what a Minari dataset's environment spec
    holds), or None (the shipped lap)."""
    if isinstance(track, Track):
        return track
    if isinstance(track, Mapping):
        return Track.from_dict(track, where="track (a track's description, Track.to_dict())")
    if track is None or isinstance(track, (str, Path)):
        return load_track(track)
    raise InvalidInputError(
        f"track must be a Track, a track file (.json), a track's description (a dict, "
        f"Track.to_dict()) or None (the shipped lap), got {_show(track)}"
    )


def _check_vehicle(vehicle: Any) -> VehicleParams | None:
    """``vehicle`` as :class:`VehicleParams` (a dict of its fields is accepted: a Minari
    dataset's environment spec holds one), or None."""
    if vehicle is None or isinstance(vehicle, VehicleParams):
        return vehicle
    if isinstance(vehicle, Mapping):
        return vehicle_params_from(vehicle, "vehicle")
    raise InvalidInputError(
        f"vehicle must be a VehicleParams, a dict of its fields or None, got {_show(vehicle)}"
    )


def _record_vehicle(record: Mapping) -> VehicleParams | None:
    """The :class:`VehicleParams` a plant record implies: a Pacejka plant's own parameters, or
    the speed set point of the multi-body car; None when it names neither."""
    params = record.get("vehicle_params", record.get("params"))
    if record.get("name") in ("nonlinear", "model") and isinstance(params, Mapping):
        return _check_vehicle(dict(params))
    speed = record.get("speed_set_point_mps")
    if isinstance(speed, (int, float)) and not isinstance(speed, bool):
        return VehicleParams(vx=float(speed))
    return None


class LaneKeepingEnv(gym.Env):  # type: ignore[name-defined]
    """The lane-keeping task (see the module docstring).

    Parameters
    ----------
    track : Track, str or dict, optional
        The road (a :class:`~lmpcil.road.Track`, a track file, or a track's description, the
        dict :meth:`~lmpcil.road.Track.to_dict` gives; default the shipped lap).
    plant : {"nonlinear", "commonroad"}, Plant, path or dict
        The simulated car: a name of :data:`ENV_PLANTS`, a :class:`~lmpcil.vehicle.Plant`
        object built on ``track`` (a car of the user's own; its ``dt`` 0.1 s), a car file
        (``lmpcil identify``; :func:`~lmpcil.vehicle.resolve_plant`), or a plant record (a
        dict: a dataset's ``meta.json`` ``"plant"`` or a plant's ``describe()``,
        :func:`~lmpcil.vehicle.plant_from_record`; what a Minari export's environment spec
        names).
    lane_width : float, optional
        Lane width ``w`` [m] (the lane-keeping reward's scale and the road-departure
        cut-off). Default: the road's own width at each station when it has one (a CommonRoad
        road, :meth:`~lmpcil.road.Track.from_commonroad`), else
        :data:`lmpcil.paper.DEFAULT_LANE_WIDTH`. Checked as ``lmpcil lap`` checks it: a
        finite number, not narrower than the car
        (:func:`~lmpcil.problems.feasibility.check_lane_width`, or
        :func:`~lmpcil.problems.lane_keeping.check_track_width` for the road's own width), on
        a road the car can follow at its speed
        (:func:`~lmpcil.problems.feasibility.check_track_feasible`).
    lookahead : sequence of float, optional
        Look-ahead distances [m] of the curvature in the observation (finite numbers).
    demonstration : Lap or array, optional
        The offsets ``d*`` to imitate: a demonstration lap (its ``d`` column per 0.1 s step),
        or a 1-D array of at least 2 finite offsets [m]; a 2-D array (e.g. states ``(T, 6)``)
        is refused.
    laps : float
        Laps of a closed track per episode, in ``(0, 100]`` (fraction allowed); on an open road
        the fraction of the road driven, in ``(0, 1]``.
    random_start : float
        Half-width [m] of the uniform lateral offset of the start (drawn from the
        environment's seeded generator; 0: every episode starts on the centreline at ``s=0``).
    road_factor : float
        The episode terminates when ``|d| > road_factor * lane_width`` (the width at the car's
        station on a road with its own width). A finite number > 0 whose cut-off stays inside
        the road's tightest bend (``road_factor * w * kappa_max < 1``, where the Frenet state
        is defined).
    vehicle : VehicleParams or dict, optional
        The car's parameters (speed, steering-rate limit; the Pacejka plant's model), or a
        dict of some of its fields (the others their defaults). Default: the car a plant
        record names (a Pacejka plant's parameters, the multi-body car's speed set point),
        else :class:`~lmpcil.vehicle.VehicleParams`.

    Raises
    ------
    InvalidInputError
        Any argument above that is not as described, naming it and its value.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        track: Track | str | None = None,
        plant: Any = "nonlinear",
        lane_width: float | None = None,
        lookahead=None,
        demonstration=None,
        laps: float = 1.0,
        random_start: float = 0.0,
        road_factor: float = 3.0,
        vehicle: VehicleParams | None = None,
    ) -> None:
        super().__init__()
        _check_plant_spec(plant)
        vehicle = _check_vehicle(vehicle)
        if vehicle is None and isinstance(plant, Mapping):
            vehicle = _record_vehicle(plant)  # the recorded car's speed and limits
        self.track = _make_track(track)
        #: Whether the lane is the road's own width, per station (``lane_width=None`` on a
        #: road that has one).
        self.follows_track = lane_width is None and self.track.has_lane_width
        lane_width, road_factor, own = _check_lane(
            self.track, self.follows_track, lane_width, road_factor
        )
        _check_start_and_laps(self.track, random_start, laps, lane_width, road_factor)
        self.vehicle = vehicle or VehicleParams()
        #: The plant's name (``describe()["name"]`` of a plant object or a car file's).
        self.plant_name = plant if plant in ENV_PLANTS else ""
        #: The lane width [m]: the setting, or the narrowest of the road's own width.
        self.lane_width = lane_width
        self.lookahead = _check_lookahead(lookahead)
        self.random_start = float(random_start)
        self.road_factor = road_factor
        widest = own[1] if own is not None else self.lane_width
        #: The road-departure cut-off at the road's widest [m].
        cutoff = self.road_factor * widest
        check_track_feasible(self.track, self.vehicle, widest)  # as `lmpcil lap`
        kappa_max, frenet = _check_frenet(self.track, cutoff)
        if plant == "nonlinear":
            self._plant = make_plant("nonlinear", self.track, self.vehicle)
        elif plant == "commonroad":
            self._plant = make_plant("commonroad", self.track)
        elif isinstance(plant, Mapping):
            where = "plant (a plant record)"
            self._plant = check_plant(plant_from_record(plant, self.track, where), dt=DT)
            self.plant_name = describe_record(self._plant)["name"]
        else:
            self._plant = check_plant(resolve_plant(plant, self.track), dt=DT)
            self.plant_name = describe_record(self._plant)["name"]
        length = self.track.length * float(laps)
        self.max_steps = lap_steps(length, self.vehicle.vx)
        self._why_truncated = "the end of the laps" if self.track.closed else "the end of the road"
        self.d_ref: np.ndarray | None = None
        if demonstration is not None:
            self._set_demonstration(demonstration)
        self._set_spaces(cutoff, frenet, kappa_max)
        self._xp: torch.Tensor | None = None
        self._t = 0
        #: Why :meth:`step` needs a :meth:`reset` first (``None``: the episode runs).
        self._needs_reset: str | None = "call reset() before step()"

    def _set_demonstration(self, demonstration) -> None:
        """Checks and keeps the demonstration's offsets ``d*``; the episode ends with them."""
        d = getattr(demonstration, "d", demonstration)
        expected = "a Lap or a 1-D array of at least 2 finite offsets d* [m]"
        d = _real_array(d, "demonstration", expected)
        if d.ndim != 1:
            raise InvalidInputError(
                f"demonstration must be a Lap or a 1-D array of offsets d* [m] (one per "
                f"{DT:g} s step), got an array of shape {d.shape}; for states (T, 6) pass "
                "their d column, states[:, 3]"
            )
        if d.size < 2 or not np.all(np.isfinite(d)):
            raise InvalidInputError(
                "demonstration must be a Lap or at least 2 finite offsets d* [m]"
            )
        self.d_ref = d
        if d.size - 1 < self.max_steps:
            self.max_steps = d.size - 1
            self._why_truncated = f"the end of the demonstration ({d.size} offsets)"

    def _set_spaces(self, cutoff: float, frenet: float, kappa_max: float) -> None:
        """The action space (steering rate) and the observation space's physical bounds."""
        limit = float(self.vehicle.delta_rate_max)
        self.action_space = spaces.Box(-limit, limit, shape=(1,), dtype=np.float64)
        # generous physical bounds (the episode ends long before the car reaches them): d one
        # margin beyond the cut-off; s from a start in [0, L) as far as the car can travel in
        # an episode at the largest speed the bounds allow (the Frenet factor 1 / (1 - kappa d)
        # included)
        d_max = cutoff + _D_MARGIN
        travel = self.max_steps * DT * (self.vehicle.vx + _VY_MAX) / (1.0 - frenet)
        s_lo, s_hi = -100.0 - travel, self.track.length + travel + 100.0
        k_max = max(1.0, kappa_max)  # the track format's bound on |kappa|
        low = [-_VY_MAX, -_R_MAX, s_lo, -d_max, -_TH_MAX, -1.5] + [-k_max] * len(self.lookahead)
        high = [_VY_MAX, _R_MAX, s_hi, d_max, _TH_MAX, 1.5] + [k_max] * len(self.lookahead)
        self.observation_space = spaces.Box(np.asarray(low), np.asarray(high), dtype=np.float64)

    def width_at(self, s: float) -> float:
        """The lane width [m] at station ``s``: the road's own there, or the setting."""
        if not self.follows_track:
            return self.lane_width
        return float(self.track.lane_width(s))

    # ----------------------------------------------------------------------------------------
    def _obs(self, x: torch.Tensor) -> np.ndarray:
        kap = self.track.lookahead(x[:, _S], list(self.lookahead))
        return torch.cat([x, kap], dim=1)[0].numpy().astype(np.float64)

    def _outside(self, obs: np.ndarray) -> str:
        """The observation's entries outside the observation space, as text ('' if none)."""
        names = STATE_NAMES + tuple(f"kappa(s + {v:g})" for v in self.lookahead)
        low, high = self.observation_space.low, self.observation_space.high
        bad = [
            f"{names[i]} = {obs[i]:g} not in [{low[i]:g}, {high[i]:g}]"
            for i in range(obs.size)
            if not low[i] <= obs[i] <= high[i]
        ]
        return "; ".join(bad)

    @staticmethod
    def _lost_control(x) -> str:
        """The control limits the state ``x`` (6 entries) is beyond, as text ('' if none)."""
        return "; ".join(
            f"|{name}| = {abs(float(x[STATE_NAMES.index(name)])):.4g} > {limit:.4g}"
            for name, limit in CONTROL_LIMITS.items()
            if not abs(float(x[STATE_NAMES.index(name)])) <= limit
        )

    def _check_x0(self, options: Any) -> torch.Tensor:
        """The start state ``(1, 6)`` from ``reset``'s ``options`` (checked)."""
        x0 = torch.zeros(1, 6, dtype=torch.float64)
        if options is None:
            return x0
        if not isinstance(options, Mapping):
            raise InvalidInputError(
                f"reset options must be a dict (keys {list(RESET_OPTIONS)}) or None, got "
                f"{type(options).__name__} {_show(options)}"
            )
        unknown = [k for k in options if k not in RESET_OPTIONS]
        if unknown:
            raise UnknownOptionError(
                f"reset options has unknown key(s) {unknown}; the accepted keys are "
                f"{list(RESET_OPTIONS)} (x0: the start state {STATE_NAMES})"
            )
        if "x0" not in options:
            return x0
        expected = f"6 finite numbers {STATE_NAMES}"
        x = _real_array(options["x0"], "options['x0']", expected)
        if x.shape != (6,) or not np.all(np.isfinite(x)):
            raise InvalidInputError(
                f"options['x0'] must be {expected} (shape (6,)), got shape {x.shape}: "
                f"{_show(options['x0'])}"
            )
        if not 0.0 <= x[_S] < self.track.length:
            raise InvalidInputError(
                f"options['x0'] station s = {x[_S]:g} m must be in [0, {self.track.length:g}) "
                f"(on the road {self.track.name!r}; one lap of a closed track)"
            )
        lost = self._lost_control(x)
        if lost:
            raise InvalidInputError(
                f"options['x0'] = {_show(options['x0'])} starts a car out of control: {lost}; "
                f"a start must lie inside the control limits {_limits()}"
            )
        if abs(x[5]) > self.vehicle.delta_max:
            raise InvalidInputError(
                f"options['x0'] wheel angle delta = {x[5]:g} rad is beyond the car's steering "
                f"limit delta_max = {self.vehicle.delta_max:g} rad"
            )
        bad = self._outside(np.concatenate([x, np.zeros(len(self.lookahead))]))
        if bad:
            raise InvalidInputError(
                f"options['x0'] = {_show(options['x0'])} is outside the observation space: {bad}"
            )
        return torch.as_tensor(x, dtype=torch.float64).reshape(1, 6).clone()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode at ``s = 0`` (or ``options["x0"]``, a 6-vector), on the centreline
        or at a lateral offset drawn from ``U(-random_start, random_start)``.

        ``seed``: ``None`` or an integer ``>= 0`` (a numpy integer too). ``options``: ``None``
        or a dict whose only key is ``"x0"``: the start state ``(vy, r, s, d, th, delta)``, 6
        finite numbers with ``s`` in ``[0, L)`` of the road, inside the control limits
        (:data:`CONTROL_LIMITS`), ``|delta| <= delta_max`` and inside the observation space
        (after the random offset). A start off the road
        (``|d| > road_factor * w(s)``) is accepted: its first step terminates.

        Raises
        ------
        InvalidInputError
            A seed, ``options`` or start state not as above (the environment then needs a
            successful ``reset`` before it steps again).
        UnknownOptionError
            An unknown key in ``options``; the message lists the accepted ones.
        """
        self._xp = None  # a refused reset leaves no episode to step
        self._needs_reset = "the last reset() was refused; call reset() before step()"
        seed = _check_seed(seed)
        x0 = self._check_x0(options)
        super().reset(seed=seed)
        if self.random_start > 0:
            x0[0, _D] += float(self.np_random.uniform(-self.random_start, self.random_start))
        xp = self._plant.initial_state(x0)
        x = self._plant.observe(xp)
        obs = self._obs(x)
        bad = self._outside(obs)
        if bad:
            raise InvalidInputError(
                f"the start observation (options['x0'] with the random offset of random_start) "
                f"is outside the observation space: {bad}; choose a start inside it"
            )
        self._xp, self._t, self._needs_reset = xp, 0, None
        return obs, {"state": x[0].numpy().copy(), "t": 0}

    def _action(self, action: Any) -> float:
        """The steering rate of ``action`` (checked; see the module docstring), clipped."""
        a = _real_array(action, "action", "one steering rate [rad/s] of shape (1,)")
        if a.shape not in ((), (1,)):
            raise InvalidInputError(
                f"action must have the action space's shape (1,) (or be one number), got "
                f"shape {a.shape}: {_show(action)}"
            )
        v = float(a.reshape(-1)[0])
        if not math.isfinite(v):
            raise InvalidInputError(f"action must be one finite steering rate, got {action!r}")
        lo, hi = float(self.action_space.low[0]), float(self.action_space.high[0])
        return min(max(v, lo), hi)

    def _fail(self, why: str) -> SolverError:
        self._xp = None
        self._needs_reset = f"the last episode failed ({why}); call reset() before step()"
        return SolverError(
            f"the {self.plant_name} plant failed at step {self._t}: {why}; the episode is over, "
            "call reset() to start a new one"
        )

    def step(self, action):
        """Advance the car one 0.1 s step with the steering rate ``action`` (see the module
        docstring for what is accepted).

        Raises
        ------
        InvalidInputError
            Before a successful :meth:`reset`, after an episode terminated or was truncated
            (until the next ``reset``), or for an action that is refused (the episode is then
            left as it was).
        SolverError
            The plant failed (a non-finite state, the multi-body car's integrator giving up,
            or a state outside the observation space); the episode is over.
        """
        if self._xp is None or self._needs_reset is not None:
            raise InvalidInputError(self._needs_reset or "call reset() before step()")
        u = torch.tensor([[self._action(action)]], dtype=torch.float64)
        self._t += 1
        with torch.no_grad():
            xp = self._plant.step(self._xp, u)
            failures = getattr(self._plant, "failures", None)
            if failures:  # the multi-body car froze
                raise self._fail(f"the integrator gave up: {failures}")
            if not bool(torch.all(torch.isfinite(xp))):
                raise self._fail(f"non-finite state {xp[0].tolist()}")
            x = self._plant.observe(xp)
            a_y = float(self._plant.lateral_acceleration(xp)[0])
        if not math.isfinite(a_y):
            raise self._fail(f"non-finite lateral acceleration {a_y} in state {x[0].tolist()}")
        self._xp = xp
        d, s = float(x[0, _D]), float(x[0, _S])
        w = self.width_at(s)
        if self.d_ref is not None:
            reward = -((d - float(self.d_ref[self._t])) ** 2)
        else:
            reward = 1.0 - (2.0 * d / w) ** 2
        obs = self._obs(x)
        bad = self._outside(obs)
        if bad:  # the control limits keep the car inside: a plant beyond its model
            raise self._fail(f"the state left the observation space: {bad}")
        off_road = abs(d) > self.road_factor * w
        lost = self._lost_control(x[0])
        terminated = bool(off_road or lost)
        ended = not self.track.closed and s >= self.track.length
        truncated = bool(not terminated and (self._t >= self.max_steps or ended))
        if terminated:
            why = (
                f"the car left the road: |d| = {abs(d):.3g} m > road_factor * w = "
                f"{self.road_factor * w:.3g} m"
                if off_road
                else f"the car lost control: {lost}"
            )
            self._needs_reset = (
                f"the episode terminated at step {self._t} ({why}); call reset() to start a "
                "new one before step()"
            )
        elif truncated:
            why = "the end of the road" if ended else self._why_truncated
            self._needs_reset = (
                f"the episode was truncated at step {self._t} ({why}); call reset() to "
                "start a new one before step()"
            )
        info = {"state": x[0].numpy().copy(), "t": self._t, "a_y": a_y}
        return obs, float(reward), terminated, truncated, info


def as_env_policy(policy):
    """An lmpcil policy (e.g. :class:`~lmpcil.learning.MPCPolicy`, static or indirect) as a
    function of the environment's observation: ``act(obs) -> action``. The policy sees the
    Frenet state (the first 6 entries; an indirect controller reads the curvature ahead from
    its own track); call ``policy.reset()`` at the start of each episode (done by
    :func:`run_episode`)."""

    def act(obs) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float64)[:6]).reshape(1, 6)
        with torch.no_grad():
            u = policy(x)
        return u.reshape(-1)[:1].numpy().astype(np.float64)

    return act


def run_episode(env: LaneKeepingEnv, policy, seed: int | None = None) -> dict[str, Any]:
    """One episode of an lmpcil ``policy`` (a function of the Frenet state ``(1, 6)``, e.g.
    :class:`~lmpcil.learning.MPCPolicy` or :class:`~lmpcil.learning.BaselineController`) in
    ``env``, through :func:`as_env_policy`; returns the states ``(T+1, 6)``, actions
    ``(T, 1)``, rewards ``(T,)`` and why it ended."""
    if hasattr(policy, "reset"):
        policy.reset()
    act = as_env_policy(policy)
    obs, info = env.reset(seed=seed)
    states, actions, rewards = [info["state"]], [], []
    while True:
        a = act(obs)
        obs, r, terminated, truncated, info = env.step(a)
        states.append(info["state"])
        actions.append(np.asarray(a, dtype=np.float64).reshape(1))
        rewards.append(r)
        if terminated or truncated:
            break
    return {
        "states": np.stack(states),
        "actions": np.stack(actions),
        "rewards": np.asarray(rewards),
        "terminated": bool(terminated),
        "truncated": bool(truncated),
    }


__all__ = [
    "CONTROL_LIMITS",
    "ENV_PLANTS",
    "RESET_OPTIONS",
    "LaneKeepingEnv",
    "as_env_policy",
    "run_episode",
]
