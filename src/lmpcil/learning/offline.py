"""Baselines from a library of the field: d3rlpy's behaviour cloning and TD3+BC (offline RL),
trained on the demonstrations' Minari export (the ``baselines`` extra).

* :func:`transitions` reads a Minari export (:func:`lmpcil.human.minari_io.export_minari`)
  of chosen laps as d3rlpy's :class:`~d3rlpy.dataset.MDPDataset`: the environment's
  observations (the state and the curvature ahead), its actions (the steering rate) and its
  lane-keeping reward ``1 - (2 d / w)^2``; each lap one episode, ended by a time-out.
* :func:`train_offline` trains one of :data:`OFFLINE_METHODS` with d3rlpy's documented
  defaults (its batch size, networks, ``alpha`` or ``expectile``), one learning rate given,
  for a number of gradient steps, seeded, on the CPU, writing no logs.
* :class:`ObservationPolicy` makes any function of the environment's observation an lmpcil
  policy (a function of the Frenet state ``(B, 6)``, the curvature ahead read from its own
  road), so that such a baseline is evaluated by the same closed loops and metrics as
  MPC-BCO (:func:`lmpcil.studies.evaluation.evaluate`).
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError, import_optional
from ..road import DEFAULT_LOOKAHEAD

#: The d3rlpy methods: name -> (d3rlpy config class name, what it is).
OFFLINE_METHODS = {
    "d3rlpy_bc": ("BCConfig", "d3rlpy BC (behaviour cloning, deterministic policy)"),
    "d3rlpy_td3bc": ("TD3PlusBCConfig", "d3rlpy TD3+BC (offline RL on the lane-keeping reward)"),
}


def _d3rlpy():
    """d3rlpy, imported quietly (the ``baselines`` extra): its structlog messages filtered to
    warnings, and the notice the old ``gym`` package prints on import swallowed."""
    with contextlib.redirect_stderr(io.StringIO()):
        d3 = import_optional("d3rlpy", "baselines", "the d3rlpy baselines")
    import structlog

    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))
    return d3


class ObservationPolicy:
    """A function of the environment's observation as an lmpcil policy.

    Parameters
    ----------
    act : callable
        ``act(obs) -> rates``: observations ``(B, 6 + K)`` (NumPy float64, the layout of
        :class:`lmpcil.envs.LaneKeepingEnv`) to steering rates ``(B,)`` or ``(B, 1)``.
    track
        The road whose curvature ahead the observation holds.
    lookahead : sequence of float
        The look-ahead distances [m] (default the environment's).
    limit : float, optional
        Clip the rates to ``+-limit`` [rad/s] (the environment's action space).
    """

    def __init__(
        self,
        act: Callable,
        track: Any,
        lookahead: Sequence[float] | None = None,
        limit: float | None = None,
    ) -> None:
        self.act, self.track = act, track
        self.lookahead = list(DEFAULT_LOOKAHEAD if lookahead is None else lookahead)
        self.limit = limit

    def observe(self, x: torch.Tensor) -> np.ndarray:
        """The environment's observations of Frenet states ``x`` ``(B, 6)``."""
        kap = self.track.lookahead(x[:, 2], self.lookahead)
        return torch.cat([x, kap], dim=1).numpy().astype(np.float64)

    def reset(self, *args: Any) -> None:
        """No memory to reset (a policy of the present observation)."""

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        u = np.asarray(self.act(self.observe(x.detach())), dtype=np.float64).reshape(-1, 1)
        if u.shape[0] != x.shape[0] or not np.all(np.isfinite(u)):
            raise InvalidInputError(
                f"the policy gave {u.shape[0]} steering rates for {x.shape[0]} states (or a "
                "non-finite one); act(obs) must give one finite rate per observation"
            )
        if self.limit is not None:
            u = np.clip(u, -self.limit, self.limit)
        return torch.as_tensor(u, dtype=x.dtype)


def transitions(minari_dir: str | Path, laps: Sequence[int]):
    """The episodes of laps ``laps`` of a Minari export as a d3rlpy ``MDPDataset`` (the
    observation of each step, its action, the reward of the state it reaches; a time-out at
    each lap's end), and the action limit of the dataset's action space.

    Raises
    ------
    InvalidInputError
        If the export holds none of ``laps`` (the message lists the laps it holds).
    """
    import json

    d3 = _d3rlpy()
    minari = import_optional("minari", "minari", "reading Minari datasets")
    from ..human.minari_io import check_minari_metadata

    p = Path(minari_dir)
    data_dir = p / "data" if (p / "data").is_dir() else p
    check_minari_metadata(data_dir, repr(str(p)))  # opening it runs nothing the file names
    mds = minari.MinariDataset(str(data_dir))
    numbers = json.loads(mds.storage.metadata["lmpcil_lap_numbers"])
    missing = [n for n in laps if n not in numbers]
    if missing:
        raise InvalidInputError(
            f"the Minari dataset {str(p)!r} holds laps {numbers}, not {missing}"
        )
    obs, act, rew, ends = [], [], [], []
    for number, ep in zip(numbers, mds.iterate_episodes(), strict=True):
        if number not in laps:
            continue
        n = len(ep.actions)
        # every step a transition: the lap's last state closes the episode (d3rlpy takes a
        # step's next observation from the row after it; that row's action and reward unused)
        obs.append(np.asarray(ep.observations[: n + 1], dtype=np.float32))
        act.append(
            np.concatenate(
                [
                    np.asarray(ep.actions, dtype=np.float32),
                    np.zeros((1, ep.actions.shape[1]), np.float32),
                ]
            )
        )
        rew.append(np.concatenate([np.asarray(ep.rewards, dtype=np.float32), [0.0]]))
        end = np.zeros(n + 1, dtype=np.float32)
        end[-1] = 1.0
        ends.append(end)
    data = d3.dataset.MDPDataset(
        observations=np.concatenate(obs),
        actions=np.concatenate(act),
        rewards=np.concatenate(rew),
        terminals=np.zeros(sum(len(e) for e in ends), dtype=np.float32),
        timeouts=np.concatenate(ends),
    )
    return data, float(np.asarray(mds.action_space.high).reshape(-1)[0])


def train_offline(method: str, data, lr: float, steps: int, seed: int):
    """Train d3rlpy method ``method`` (:data:`OFFLINE_METHODS`) on ``data``
    (:func:`transitions`) at learning rate ``lr`` (every network's) for ``steps`` gradient
    steps, seeded; observations standardized, actions min-max scaled to the data's range
    (the policy acts within it; :func:`offline_policy` also clips to the action space).
    Returns the trained d3rlpy algorithm (``predict(obs)``)."""
    if method not in OFFLINE_METHODS:
        raise InvalidInputError(
            f"unknown offline method {method!r}; expected one of {', '.join(OFFLINE_METHODS)}"
        )
    if not (isinstance(steps, int) and steps >= 1) or not (lr > 0):
        raise InvalidInputError(f"steps must be >= 1 and lr > 0, got {steps!r} and {lr!r}")
    d3 = _d3rlpy()
    d3.seed(int(seed))
    torch.manual_seed(int(seed))
    cls = getattr(d3.algos, OFFLINE_METHODS[method][0])
    rates = (
        {"learning_rate": lr}
        if method == "d3rlpy_bc"
        else {"actor_learning_rate": lr, "critic_learning_rate": lr}
    )
    algo = cls(
        observation_scaler=d3.preprocessing.StandardObservationScaler(),
        # fitted to the data's range (d3rlpy's usage): the policy's tanh spans the human's
        # steering rates, and TD3+BC's behaviour term weighs actions on that scale
        action_scaler=d3.preprocessing.MinMaxActionScaler(),
        **rates,
    ).create(device="cpu:0")
    cwd = os.getcwd()
    algo.fit(
        data,
        n_steps=int(steps),
        n_steps_per_epoch=int(steps),
        show_progress=False,
        logger_adapter=d3.logging.NoopAdapterFactory(),
        save_interval=10**9,
    )
    assert os.getcwd() == cwd
    return algo


def offline_policy(algo, track, limit: float) -> ObservationPolicy:
    """The trained d3rlpy ``algo`` as an lmpcil policy (:class:`ObservationPolicy`)."""

    def act(obs: np.ndarray) -> np.ndarray:
        return algo.predict(obs.astype(np.float32))

    return ObservationPolicy(act, track, limit=limit)


__all__ = ["OFFLINE_METHODS", "ObservationPolicy", "offline_policy", "train_offline", "transitions"]
