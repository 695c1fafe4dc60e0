"""Where a layer call's time goes: cProfile of the bench's cells, per call, by stage.

    python benchmarks/profile_layer.py --out benchmarks/profile_layer.json

Cells: forward + backward at batch 128, N = 20 and 40 (cold, default configuration, the
bench's loss), and the warm closed-loop step (batch 1, N = 20, replayed along the bench's
closed loop, no gradient). For each, the cumulative milliseconds per call of the stages named
in ``STAGES`` (a stage's time includes the stages it calls: the Jacobians are inside the
condensing). The profiler adds its own overhead (compare stages with each other, not with the
bench). Run it alone on the machine.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import platform
import pstats

import torch

from lmpcil import QPMPC, LaneKeepingConfig, LayerConfig
from lmpcil.mpc import Parametrization
from lmpcil.road import paper_track
from lmpcil.studies.bench import LANE_WIDTH, LEARNABLE, make_problem
from lmpcil.studies.bench.extras import closed_loop_step_times


def make_mpc(track, horizon: int, **layer) -> QPMPC:
    """The bench's layer: the paper's lane keeping with the bench's six learnable parameters."""
    cfg = LaneKeepingConfig(lane_width=LANE_WIDTH, horizon=horizon, layer=LayerConfig(**layer))
    return QPMPC(track, config=cfg, parametrization=Parametrization(learnable=LEARNABLE))


STAGES = {
    "whole call": ("layer.py", "solve"),
    "cold rollout": ("layer.py", "linearization_point"),
    "condensing (all)": ("condense.py", "condense"),
    "model Jacobians": ("model.py", "step_jacobians"),
    "state elimination": ("condense.py", "eliminate_states"),
    "QP forward (all)": ("qp.py", "solve_batch"),
    "DAQP": ("solvers.py", "solve"),
    "polish": ("polish.py", "polish"),
    "reduced KKT solves (polish, backward)": ("kkt.py", "reduced_kkt_solve"),
    "optimality check": ("kkt.py", "optimality_error"),
    "backward (autograd engine)": (
        "~",
        "<method 'run_backward' of 'torch._C._EngineBase' objects>",
    ),
    "parameter resolution": ("problem.py", "resolve"),
}


def _per_call(stats: pstats.Stats, calls: int) -> dict:
    out = {}
    for label, (file, func) in STAGES.items():
        total = 0.0
        for (fname, _line, name), row in stats.stats.items():  # type: ignore[attr-defined]
            if name == func and (file == "~" or fname.endswith(file)):
                total += row[3]  # cumulative seconds
        out[label] = round(1e3 * total / calls, 3)
    return out


def profile_cell(batch: int, horizon: int, calls: int = 10) -> dict:
    track = paper_track()
    prob = make_problem(track, batch, seed=1000 * horizon + batch)
    mpc = make_mpc(track, horizon)

    def once():
        theta = prob.theta.clone().requires_grad_(True)
        res = mpc(prob.x0, theta)
        prob.loss(res.u0).backward()

    once()  # compile and fill caches
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(calls):
        once()
    prof.disable()
    return _per_call(pstats.Stats(prof), calls)


def profile_closed_loop(steps: int = 200) -> dict:
    cl = closed_loop_step_times(paper_track(), steps=steps)
    mpc, theta, states = cl["mpc"], cl["theta"], [r[0] for r in cl["records"]]

    def replay():
        warm = None
        with torch.no_grad():
            for x in states:
                warm = mpc(x, theta, warm=warm).warm

    replay()
    prof = cProfile.Profile()
    prof.enable()
    replay()
    prof.disable()
    return _per_call(pstats.Stats(prof), len(states))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    result = {
        "machine": f"{platform.machine()} {platform.system()}, torch threads 1, under cProfile",
        "fwd+bwd B=128 N=20": profile_cell(128, 20),
        "fwd+bwd B=128 N=40": profile_cell(128, 40),
        "closed-loop step B=1 N=20 (no grad)": profile_closed_loop(),
    }
    print(json.dumps(result, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
