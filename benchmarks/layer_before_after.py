"""The layer's key cells on one checkout, for a before/after comparison in one session.

Forward + backward of the bench's loss (cold, default configuration) at batch 1 / 128 / 1024,
N = 20 and 40, and at batch 128, N = 20 with soft lane rows; the warm closed-loop step (batch
1, 200 steps on the Pacejka plant); the MPC-BCO training step (batch 10, T = 100). Run it
alone, once per checkout, back to back:

    PYTHONPATH=<old checkout>/src python benchmarks/layer_before_after.py --label before --out F
    python benchmarks/layer_before_after.py --label after --out F

Each run adds its row (label, git commit, machine, figures in ms) to the JSON list in ``F``.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import torch
from _rows import append_row, checkout_commit

import lmpcil
from lmpcil import QPMPC, LaneKeepingConfig, LayerConfig
from lmpcil.mpc import Parametrization
from lmpcil.road import paper_track
from lmpcil.studies.bench import LANE_WIDTH, LEARNABLE, make_problem
from lmpcil.studies.bench.extras import closed_loop_step_times, training_step_times


def make_mpc(track, horizon: int, soft: bool = False, **layer) -> QPMPC:
    """The bench's layer: the paper's lane keeping with the bench's six learnable parameters
    (its lane rows soft with ``soft``)."""
    cfg = LaneKeepingConfig(
        lane_width=LANE_WIDTH, horizon=horizon, soft=soft, layer=LayerConfig(**layer)
    )
    return QPMPC(track, config=cfg, parametrization=Parametrization(learnable=LEARNABLE))


#: The forward + backward cells: (batch, horizon, soft lane rows).
CELLS = ((1, 20, False), (128, 20, False), (128, 40, False), (1024, 20, False), (128, 20, True))


def measure() -> dict:
    torch.set_num_threads(1)
    track = paper_track()
    out = {}
    for batch, n, soft in CELLS:
        prob = make_problem(track, batch, seed=1000 * n + batch)
        mpc = make_mpc(track, n, soft)
        times = []
        for i in range(8 if batch < 1024 else 4):
            theta = prob.theta.clone().requires_grad_(True)
            t0 = time.perf_counter()
            res = mpc(prob.x0, theta)
            prob.loss(res.u0).backward()
            if i:  # the first call compiles / fills caches
                times.append(1e3 * (time.perf_counter() - t0))
        out[f"fwd+bwd B={batch} N={n}{' soft' if soft else ''}"] = statistics.median(times)
    cl = closed_loop_step_times(track, steps=200)
    out["closed-loop step median"] = cl["median_ms"]
    out["closed-loop step p90"] = cl["p90_ms"]
    out["training step kkt"] = training_step_times(track, diffs=("kkt",), repeats=3)[0]["step_ms"]
    return {k: round(v, 3) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--label", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    row = {
        "label": args.label,
        "commit": checkout_commit(lmpcil.__file__),
        "version": lmpcil.__version__,
        "machine": f"{platform.machine()} {platform.system()}, torch threads 1",
        "ms": measure(),
    }
    append_row(args.out, row)


if __name__ == "__main__":
    main()
