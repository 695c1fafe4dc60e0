"""The lane-keeping task as a Gymnasium environment (:class:`LaneKeepingEnv`).

One car at the speed of :class:`~lmpcil.vehicle.VehicleParams` on a track or an open road,
on either plant: ``"nonlinear"`` (the Pacejka plant) or ``"commonroad"`` (the demonstrator's
multi-body car, :class:`~lmpcil.vehicle.MultiBodyBatch`).

* **Observation** ``(6 + K,)`` float64: the Frenet state ``(vy, r, s, d, th, delta)`` (the
  MPC's state, :mod:`lmpcil.vehicle.model`) and the curvature at ``K`` look-ahead distances
  (default :data:`lmpcil.road.DEFAULT_LOOKAHEAD`, the context the indirect controller sees).
* **Action** ``(1,)``: the steering rate [rad/s], within the car's limit
  ``VehicleParams.delta_rate_max`` (the action space; actions outside it are clipped).
* **Reward**: with a ``demonstration`` (a :class:`~lmpcil.human.Lap`, or the offsets ``d*``
  per step) the negative squared deviation from it, ``-(d - d*_t)^2`` [m^2] (the imitation
  loss of MPC-BCO per step); without, a lane-keeping reward ``1 - (2 d / w)^2`` (1 on the
  centreline, 0 on the lane edge, negative outside).
* **Termination**: leaving the road, ``|d| > road_factor * w`` (default ``3 w``, the
  road-departure cut-off of the evaluation).
* **Truncation**: at the end of ``laps`` laps of a closed track, at the end of an open road,
  or at the end of the demonstration.

An MPC policy acts through :func:`as_env_policy`. ``gymnasium.make("lmpcil/LaneKeeping-v0")``
and ``gymnasium.make_vec("lmpcil/LaneKeeping-v0", num_envs=n)`` build it once
:mod:`lmpcil.envs` is imported.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError, import_optional
from ..learning import lap_steps
from ..paper import DEFAULT_LANE_WIDTH
from ..road import DEFAULT_LOOKAHEAD, Track, load_track
from ..vehicle import VehicleParams
from ..vehicle.plant import make_plant

gym = import_optional("gymnasium", "envs", "the Gymnasium environment (lmpcil.envs)")
spaces = gym.spaces

#: The plants an environment can drive.
ENV_PLANTS = ("nonlinear", "commonroad")

_D, _S = 3, 2


class LaneKeepingEnv(gym.Env):  # type: ignore[name-defined]
    """The lane-keeping task (see the module docstring).

    Parameters
    ----------
    track : Track or str, optional
        The road (a :class:`~lmpcil.road.Track`, or a track file; default the shipped lap).
    plant : {"nonlinear", "commonroad"}
        The simulated car.
    lane_width : float, optional
        Lane width ``w`` [m] (the lane-keeping reward's scale and the road-departure
        cut-off). Default: the road's own width at each station when it has one (a CommonRoad
        road, :meth:`~lmpcil.road.Track.from_commonroad`), else
        :data:`lmpcil.paper.DEFAULT_LANE_WIDTH`.
    lookahead : sequence of float, optional
        Look-ahead distances [m] of the curvature in the observation.
    demonstration : Lap or array, optional
        The offsets ``d*`` to imitate (a demonstration lap, its ``d`` column per 0.1 s step).
    laps : float
        Laps of a closed track per episode (fraction allowed; an open road is driven once).
    random_start : float
        Half-width [m] of the uniform lateral offset of the start (drawn from the
        environment's seeded generator; 0: every episode starts on the centreline at ``s=0``).
    road_factor : float
        The episode terminates when ``|d| > road_factor * lane_width`` (the width at the car's
        station on a road with its own width).
    vehicle : VehicleParams, optional
        The car's parameters (speed, steering-rate limit; the Pacejka plant's model).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        track: Track | str | None = None,
        plant: str = "nonlinear",
        lane_width: float | None = None,
        lookahead=None,
        demonstration=None,
        laps: float = 1.0,
        random_start: float = 0.0,
        road_factor: float = 3.0,
        vehicle: VehicleParams | None = None,
    ) -> None:
        super().__init__()
        if plant not in ENV_PLANTS:
            raise InvalidInputError(f"plant must be one of {ENV_PLANTS}, got {plant!r}")
        self.track = track if isinstance(track, Track) else load_track(track)
        #: Whether the lane is the road's own width, per station (``lane_width=None`` on a
        #: road that has one).
        self.follows_track = lane_width is None and self.track.has_lane_width
        own = self.track.lane_width_range
        if lane_width is None:
            lane_width = own[0] if own is not None else DEFAULT_LANE_WIDTH
        for name, v in (("lane_width", lane_width), ("road_factor", road_factor)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise InvalidInputError(f"{name} must be a number > 0, got {v!r}")
        if not (isinstance(random_start, (int, float)) and 0 <= random_start < lane_width / 2):
            raise InvalidInputError(
                f"random_start must be in [0, lane_width / 2) = [0, {lane_width / 2:g}), "
                f"got {random_start!r}"
            )
        if isinstance(laps, bool) or not isinstance(laps, (int, float)) or not 0 < laps <= 100:
            raise InvalidInputError(f"laps must be a number in (0, 100], got {laps!r}")
        self.vehicle = vehicle or VehicleParams()
        self.plant_name = plant
        #: The lane width [m]: the setting, or the narrowest of the road's own width.
        self.lane_width = float(lane_width)
        self.lookahead = tuple(DEFAULT_LOOKAHEAD if lookahead is None else lookahead)
        self.random_start = float(random_start)
        self.road_factor = float(road_factor)
        self._plant = (
            make_plant("nonlinear", self.track, self.vehicle)
            if plant == "nonlinear"
            else make_plant("commonroad", self.track)
        )
        length = self.track.length * (laps if self.track.closed else 1.0)
        self.max_steps = lap_steps(length, self.vehicle.vx)
        self.d_ref: np.ndarray | None = None
        if demonstration is not None:
            d = getattr(demonstration, "d", demonstration)
            d = np.asarray(d, dtype=np.float64).reshape(-1)
            if d.size < 2 or not np.all(np.isfinite(d)):
                raise InvalidInputError(
                    "demonstration must be a Lap or at least 2 finite offsets d* [m]"
                )
            self.d_ref = d
            self.max_steps = min(self.max_steps, d.size - 1)
        limit = float(self.vehicle.delta_rate_max)
        self.action_space = spaces.Box(-limit, limit, shape=(1,), dtype=np.float64)
        # generous physical bounds (the episode ends long before d reaches its bound)
        widest = own[1] if self.follows_track and own is not None else self.lane_width
        d_max = self.road_factor * widest + 10.0
        low = [-50.0, -10.0, -100.0, -d_max, -4 * math.pi, -1.5] + [-1.0] * len(self.lookahead)
        high = [50.0, 10.0, length + 1000.0, d_max, 4 * math.pi, 1.5] + [1.0] * len(self.lookahead)
        self.observation_space = spaces.Box(np.asarray(low), np.asarray(high), dtype=np.float64)
        self._xp: torch.Tensor | None = None
        self._t = 0

    def width_at(self, s: float) -> float:
        """The lane width [m] at station ``s``: the road's own there, or the setting."""
        if not self.follows_track:
            return self.lane_width
        return float(self.track.lane_width(s))

    # ----------------------------------------------------------------------------------------
    def _obs(self, x: torch.Tensor) -> np.ndarray:
        kap = self.track.lookahead(x[:, _S], list(self.lookahead))
        return torch.cat([x, kap], dim=1)[0].numpy().astype(np.float64)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode at ``s = 0`` (or ``options["x0"]``, a 6-vector), on the centreline
        or at a lateral offset drawn from ``U(-random_start, random_start)``."""
        super().reset(seed=seed)
        x0 = torch.zeros(1, 6, dtype=torch.float64)
        if options and "x0" in options:
            x0 = torch.as_tensor(options["x0"], dtype=torch.float64).reshape(1, 6).clone()
        if self.random_start > 0:
            x0[0, _D] += float(self.np_random.uniform(-self.random_start, self.random_start))
        self._xp = self._plant.initial_state(x0)
        self._t = 0
        x = self._plant.observe(self._xp)
        return self._obs(x), {"state": x[0].numpy().copy(), "t": 0}

    def step(self, action):
        if self._xp is None:
            raise InvalidInputError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.size != 1 or not np.isfinite(a[0]):
            raise InvalidInputError(f"action must be one finite steering rate, got {action!r}")
        lo, hi = float(self.action_space.low[0]), float(self.action_space.high[0])
        u = torch.tensor([[min(max(float(a[0]), lo), hi)]], dtype=torch.float64)
        with torch.no_grad():
            self._xp = self._plant.step(self._xp, u)
            x = self._plant.observe(self._xp)
            a_y = float(self._plant.lateral_acceleration(self._xp)[0])
        self._t += 1
        d = float(x[0, _D])
        w = self.width_at(float(x[0, _S]))
        if self.d_ref is not None:
            reward = -((d - float(self.d_ref[self._t])) ** 2)
        else:
            reward = 1.0 - (2.0 * d / w) ** 2
        terminated = bool(abs(d) > self.road_factor * w or not math.isfinite(d))
        ended = not self.track.closed and float(x[0, _S]) >= self.track.length
        truncated = bool(not terminated and (self._t >= self.max_steps or ended))
        info = {"state": x[0].numpy().copy(), "t": self._t, "a_y": a_y}
        return self._obs(x), float(reward), terminated, truncated, info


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


__all__ = ["ENV_PLANTS", "LaneKeepingEnv", "as_env_policy", "run_episode"]
