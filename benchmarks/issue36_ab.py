"""Issue 36's second round, each change on and off, interleaved in one process.

    python benchmarks/issue36_ab.py --out benchmarks/issue36_ab.json

Forward + backward of the bench's loss on the paper problem (cold, default configuration):
- ``cost kernel``: the cost's ``H``, ``g`` by the compiled kernel with its closed-form VJP,
  against the torch path (``condense._compiled_cost`` forced False), at B 1 and 128, N 20 and
  40;
- ``DAQP answer taken as it is``: against the polish's LU round on every element
  (``qp.accept_exact_numpy`` refusing every answer), at B 1, 10 and 128;
- ``soft over hard``: the paper problem with soft lane rows against the hard one at B 128, cold
  and warm (the warm call from the cold call's plan at the same states).
Each pair is measured in ``ROUNDS`` rounds of ``CALLS`` calls, the two sides alternating, so
that the machine's drift hits both; the medians of every round are written. Run it alone.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np
import torch

import lmpcil.mpc.condense as condense_module
import lmpcil.mpc.qp as qp_module
from lmpcil import QPMPC, LaneKeepingConfig, LayerConfig
from lmpcil.mpc import Parametrization
from lmpcil.road import paper_track
from lmpcil.studies.bench import LANE_WIDTH, LEARNABLE, make_problem

ROUNDS, CALLS = 4, 15


def _mpc(track, horizon: int = 20, soft: bool = False) -> QPMPC:
    cfg = LaneKeepingConfig(lane_width=LANE_WIDTH, horizon=horizon, soft=soft, layer=LayerConfig())
    return QPMPC(track, config=cfg, parametrization=Parametrization(learnable=LEARNABLE))


def _timer(mpc, prob, warm=None):
    def once() -> float:
        th = prob.theta.clone().requires_grad_(True)
        t0 = time.perf_counter()
        res = mpc(prob.x0, th, warm=warm)
        prob.loss(res.u0).backward()
        return time.perf_counter() - t0

    once()
    return once


def _alternate(sides: dict) -> dict:
    """``{label: (setup, timer)}``: medians (ms) of each round, the sides alternating."""
    out: dict[str, list[float]] = {label: [] for label in sides}
    for _ in range(ROUNDS):
        for label, (setup, timer) in sides.items():
            with setup():
                out[label].append(1e3 * statistics.median(timer() for _ in range(CALLS)))
    return out


class _Patch:
    def __init__(self, obj, name, value):
        self.obj, self.name, self.value = obj, name, value

    def __enter__(self):
        self.old = getattr(self.obj, self.name)
        setattr(self.obj, self.name, self.value)

    def __exit__(self, *exc):
        setattr(self.obj, self.name, self.old)


def _refuse_exact(h, g, c, lo, up, v, y, a_lo, a_up, rule):
    return v, y, a_lo & ~a_up, a_up.copy(), np.zeros(h.shape[0], dtype=bool)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    track = paper_track()
    result: dict = {}
    for batch, horizon in ((1, 20), (128, 20), (128, 40)):
        prob = make_problem(track, batch, seed=1000 * horizon + batch)
        timer = _timer(_mpc(track, horizon), prob)
        result[f"cost kernel B={batch} N={horizon}"] = _alternate(
            {
                "kernel": (contextlib.nullcontext, timer),
                "torch": (
                    lambda: _Patch(condense_module, "_compiled_cost", lambda *a: False),
                    timer,
                ),
            }
        )
    for batch in (1, 10, 128):
        prob = make_problem(track, batch, seed=20000 + batch)
        timer = _timer(_mpc(track), prob)
        result[f"DAQP answer taken B={batch} N=20"] = _alternate(
            {
                "taken": (contextlib.nullcontext, timer),
                "polished": (
                    lambda: _Patch(qp_module, "accept_exact_numpy", _refuse_exact),
                    timer,
                ),
            }
        )
    prob = make_problem(track, 128, seed=5)
    for warm in (False, True):
        sides = {}
        for soft in (False, True):
            mpc = _mpc(track, soft=soft)
            start = None
            if warm:
                with torch.no_grad():
                    start = mpc(prob.x0, prob.theta).warm
            sides["soft" if soft else "hard"] = (contextlib.nullcontext, _timer(mpc, prob, start))
        result[f"soft over hard B=128 N=20 {'warm' if warm else 'cold'}"] = _alternate(sides)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    record = {
        "commit": commit,
        "machine": f"{platform.machine()} {platform.system()}, torch threads 1",
        "rounds": ROUNDS,
        "calls_per_round": CALLS,
        "ms": result,
    }
    print(json.dumps(record, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
