"""Online RL on the lane-keeping task: Stable-Baselines3 SAC beside the paper's baselines.

What it shows
-------------
:class:`lmpcil.envs.LaneKeepingEnv` (``lmpcil/LaneKeeping-v0``) is an ordinary Gymnasium
environment, so an off-the-shelf online RL agent trains on it unchanged. This script trains
SAC (``stable_baselines3.SAC``, ``MlpPolicy``, SB3's defaults) on the lane-keeping reward
``1 - (2 d / w)^2`` (no demonstration: the agent never sees the human's laps) on the Pacejka
plant, then evaluates each trained policy exactly as the paper's baselines are evaluated
(:func:`lmpcil.studies.evaluation.evaluate` on the test lap of dataset D1, through
:class:`lmpcil.learning.offline.ObservationPolicy`), on the Pacejka plant and on the
demonstrator's multi-body car (``commonroad``), and writes the numbers beside the committed
reproduction's MPC-BCO and BC (``results/reproduce-full/results.json``).

It is a reference for the docs, not a test: an agent that only keeps to the lane is not
expected to imitate the human (``imitation_sq``), but it should drive safely.

Observation scaling: the station ``s`` (entry 2, up to the track's length) is divided by the
track's length (:func:`scale_obs`) inside a ``gymnasium.wrappers.TransformObservation``; the
same function is applied to the observations the evaluation hands the policy.

Run it
------
::

    pip install -e ".[rl]"
    python examples/sb3_online_rl.py                  # defaults: 10000 steps, 3 seeds
    python examples/sb3_online_rl.py --timesteps 20000 --seeds 1 --out /tmp/sac.json

On a 2-core CPU development machine SAC runs about 43 env+update steps/s (one torch thread),
so the default 10000 steps take about 4 minutes per seed, plus seconds of evaluation.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import gymnasium
import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import SAC

import lmpcil.envs  # noqa: F401  (registers lmpcil/LaneKeeping-v0)
from lmpcil.human import load_dataset
from lmpcil.learning.offline import ObservationPolicy
from lmpcil.road import load_track
from lmpcil.studies.evaluation import evaluate
from lmpcil.studies.settings import ExperimentSettings

ENV_ID = "lmpcil/LaneKeeping-v0"
ENV_KWARGS = {"lane_width": 4.5, "random_start": 1.0, "laps": 0.5}  # plant: "nonlinear"
PLANTS = ("commonroad", "nonlinear")
KEYS = ("imitation_sq", "safety_violations", "comfort", "max_excursion_m")
LAP_KEYS = tuple(f"lap_{k}" for k in KEYS)
TABLE_KEYS = ("imitation_sq", "safety_violations", "comfort")
COMMITTED = Path("results/reproduce-full/results.json")
COMMITTED_LABEL = "from results/reproduce-full (the committed full reproduction)"
COMMITTED_MODELS = ("mpc_bco", "mpc_bco_context", "bc")
S_INDEX = 2  # the station s in the observation (vy, r, s, d, th, delta, kappa ahead...)


def scale_obs(obs: np.ndarray, length: float) -> np.ndarray:
    """Observations ``(13,)`` or ``(B, 13)`` with the station ``s`` divided by ``length``."""
    out = np.array(obs, dtype=np.float64, copy=True)
    out[..., S_INDEX] /= length
    return out


def make_env(length: float, **overrides) -> gymnasium.Env:
    """The training environment, its station scaled (:func:`scale_obs`)."""
    env = gymnasium.make(ENV_ID, **{**ENV_KWARGS, **overrides})
    space = env.observation_space
    low, high = scale_obs(space.low, length), scale_obs(space.high, length)
    scaled = gymnasium.spaces.Box(low, high, dtype=np.float64)
    return gymnasium.wrappers.TransformObservation(env, lambda o: scale_obs(o, length), scaled)


def deterministic_episode(model: SAC, length: float, seed: int) -> dict:
    """Return and length of one deterministic episode (laps=1, random_start=0)."""
    env = make_env(length, laps=1, random_start=0.0)
    obs, _ = env.reset(seed=seed)
    ret, steps, done, terminated = 0.0, 0, False, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        ret, steps, done = ret + float(reward), steps + 1, terminated or truncated
    env.close()
    return {"return": ret, "length": steps, "terminated": bool(terminated)}


def mean_sd(values: list[float]) -> dict:
    arr = np.asarray(values, dtype=np.float64)
    sd = float(arr.std(ddof=1)) if arr.size > 1 else 0.0
    return {"mean": float(arr.mean()), "sd": sd}


def run_seed(seed: int, timesteps: int, ds, track) -> dict:
    length = float(track.length)
    env = make_env(length)
    limit = float(env.action_space.high[0])  # the environment's steering-rate limit
    model = SAC("MlpPolicy", env, seed=seed, device="cpu", verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    train_s = time.perf_counter() - t0
    env.close()

    batch = model.predict(np.zeros((4, 13)), deterministic=True)[0]
    assert batch.shape == (4, 1), batch.shape
    policy = ObservationPolicy(
        lambda obs: model.predict(scale_obs(obs, length), deterministic=True)[0],
        track,
        limit=limit,
    )
    out: dict = {"seed": seed, "train_s": train_s, "plants": {}}
    t0 = time.perf_counter()
    for plant in PLANTS:
        metrics, human = evaluate(
            policy, ds, [10], ExperimentSettings(seed=seed), track, plant=plant
        )
        out.setdefault("metric_keys", sorted(metrics))
        kept = {k: float(metrics[k]) for k in KEYS + LAP_KEYS if k in metrics}
        kept["human_comfort"] = float(human["comfort"])
        out["plants"][plant] = kept
    out["eval_s"] = time.perf_counter() - t0
    out["episode"] = deterministic_episode(model, length, seed)
    return out


def committed() -> dict | None:
    if not COMMITTED.exists():
        return None
    table2 = json.loads(COMMITTED.read_text())["table2"]
    keys = KEYS + ("comfort_after_ts",)
    return {
        plant: {
            m: {k: table2[plant][m][k] for k in keys if k in table2[plant][m]}
            for m in COMMITTED_MODELS + ("human",)
        }
        for plant in PLANTS
    }


def fmt(v: dict) -> str:
    return f"{v['mean']:.3f} ± {v['sd']:.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=10000, help="SAC steps per seed")
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0..n-1")
    ap.add_argument("--out", default="examples/sb3_online_rl.json")
    args = ap.parse_args()
    torch.set_num_threads(1)  # faster than 2 on a busy 2-core machine

    ds, track = load_dataset(name="D1"), load_track()
    t_all = time.perf_counter()
    runs = []
    for seed in range(args.seeds):
        run = run_seed(seed, args.timesteps, ds, track)
        runs.append(run)
        print(
            f"seed {seed}: trained {run['train_s']:.0f} s, evaluated {run['eval_s']:.0f} s, "
            f"episode return {run['episode']['return']:.1f} over {run['episode']['length']} "
            f"steps; {json.dumps(run['plants'])}",
            flush=True,
        )
    print("metric keys:", runs[0]["metric_keys"])

    summary = {
        plant: {k: mean_sd([r["plants"][plant][k] for r in runs]) for k in runs[0]["plants"][plant]}
        for plant in PLANTS
    }
    ref = committed()
    result = {
        "what": "SB3 SAC trained online on lmpcil/LaneKeeping-v0 (lane-keeping reward, no "
        "demonstration), evaluated by lmpcil.studies.evaluation.evaluate on D1 test lap 10",
        "versions": {
            "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gymnasium.__version__,
            "torch": torch.__version__,
            "python": platform.python_version(),
        },
        "machine": {
            "description": "2-core CPU development machine",
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
        },
        "env_id": ENV_ID,
        "env_kwargs": {**ENV_KWARGS, "plant": "nonlinear"},
        "observation_wrapper": "gymnasium.wrappers.TransformObservation: s / track.length "
        f"(track.length = {float(track.length):.3f} m); the same scaling in evaluation",
        "agent": "stable_baselines3.SAC('MlpPolicy', env, seed=seed, device='cpu'), SB3 defaults",
        "timesteps": args.timesteps,
        "seeds": list(range(args.seeds)),
        "seeds_note": f"{args.seeds} seed(s) (the default is 3: they fit the time budget)",
        "evaluation": "evaluate(ObservationPolicy(predict, track, limit=action_space.high), "
        "load_dataset("
        "name='D1'), [10], ExperimentSettings(seed=seed), track, plant=plant)",
        "train_s_per_seed": [r["train_s"] for r in runs],
        "eval_s_per_seed": [r["eval_s"] for r in runs],
        "wall_s": time.perf_counter() - t_all,
        "metric_keys": runs[0]["metric_keys"],
        "per_seed": runs,
        "sac": summary,
        "committed": {"label": COMMITTED_LABEL, "table2": ref},
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")

    n = len(runs)
    print(f"\n{'plant':<11} {'model':<16} " + " ".join(f"{k:>22}" for k in TABLE_KEYS))
    for plant in PLANTS:
        rows = [(f"SAC ({n} seeds)", summary[plant])]
        if ref is not None:
            rows += [(m, ref[plant][m]) for m in COMMITTED_MODELS]
        for name, vals in rows:
            cells = " ".join(
                f"{fmt(vals[k]):>22}" if k in vals else f"{'-':>22}" for k in TABLE_KEYS
            )
            print(f"{plant:<11} {name:<16} {cells}")
        print(f"{plant:<11} {'human comfort':<16} {fmt(summary[plant]['human_comfort']):>22}")
    if ref is not None:
        print(f"(MPC-BCO and BC {COMMITTED_LABEL})")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
