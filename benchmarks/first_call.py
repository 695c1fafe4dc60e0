"""A fresh process's first layer call and its second: the paper's lane keeping with the
bench's learnable parameters, batch 8, N 20, forward + backward of the bench's loss; what a
notebook, a command or a worker of a sweep waits for before its first answer. Each run appends
its row (label, git commit, seconds) to ``--out``:

    PYTHONPATH=<old checkout>/src python benchmarks/first_call.py --label before --out F
    python benchmarks/first_call.py --label after --out F

Run it alone, after one run that fills numba's disk cache (``--warmup``: one child process
first, not recorded). Each figure is the median of ``--runs`` fresh processes.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import subprocess
import sys

from _rows import append_row, checkout_commit

_CHILD = """
import time
t0 = time.perf_counter()
import torch
from lmpcil import QPMPC, LaneKeepingConfig
from lmpcil.mpc import Parametrization
from lmpcil.road import paper_track
from lmpcil.studies.bench import LANE_WIDTH, LEARNABLE, make_problem
torch.set_num_threads(1)
t1 = time.perf_counter()
track = paper_track()
prob = make_problem(track, 8, seed=1)
cfg = LaneKeepingConfig(lane_width=LANE_WIDTH, horizon=20)
mpc = QPMPC(track, config=cfg, parametrization=Parametrization(learnable=LEARNABLE))
times = []
for _ in range(2):
    theta = prob.theta.clone().requires_grad_(True)
    t2 = time.perf_counter()
    mpc.reset()
    prob.loss(mpc(prob.x0, theta).u0).backward()
    times.append(time.perf_counter() - t2)
import lmpcil
print(lmpcil.__file__)
print(t1 - t0, times[0], times[1])
"""


def _child() -> tuple[list[float], str]:
    """``([imports, first call, second call], the imported package's file)``."""
    out = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(out.stderr[-3000:])
    lines = out.stdout.strip().splitlines()
    return [float(v) for v in lines[-1].split()], lines[-2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--label", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--warmup", action="store_true")
    args = ap.parse_args()
    if args.warmup:
        _child()
    runs = [_child() for _ in range(args.runs)]
    rows = [r for r, _ in runs]
    row = {
        "label": args.label,
        "commit": checkout_commit(runs[0][1]),  # the checkout whose package ran
        "machine": f"{platform.machine()} {platform.system()}, torch threads 1",
        "runs": args.runs,
        "s": {
            "imports": round(statistics.median(r[0] for r in rows), 3),
            "first call": round(statistics.median(r[1] for r in rows), 3),
            "second call": round(statistics.median(r[2] for r in rows), 4),
        },
        "each": [[round(v, 4) for v in r] for r in rows],
    }
    append_row(args.out, row)


if __name__ == "__main__":
    main()
