"""lmpcil.envs: the lane-keeping task as a Gymnasium environment (the ``envs`` extra).

Importing it registers ``lmpcil/LaneKeeping-v0``, so ``gymnasium.make`` and
``gymnasium.make_vec`` (batches: ``num_envs=n``) build :class:`LaneKeepingEnv` with any of its
keyword arguments::

    import gymnasium, lmpcil.envs
    env = gymnasium.make("lmpcil/LaneKeeping-v0", plant="commonroad", laps=0.5)
    envs = gymnasium.make_vec("lmpcil/LaneKeeping-v0", num_envs=4, vectorization_mode="sync")
"""

from __future__ import annotations

from .lane_keeping import (
    CONTROL_LIMITS,
    ENV_PLANTS,
    RESET_OPTIONS,
    LaneKeepingEnv,
    as_env_policy,
    run_episode,
)

ENV_ID = "lmpcil/LaneKeeping-v0"


def _register() -> None:
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="lmpcil.envs.lane_keeping:LaneKeepingEnv")


_register()

__all__ = [
    "CONTROL_LIMITS",
    "ENV_ID",
    "ENV_PLANTS",
    "RESET_OPTIONS",
    "LaneKeepingEnv",
    "as_env_policy",
    "run_episode",
]
