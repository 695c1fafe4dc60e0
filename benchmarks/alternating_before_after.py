"""Two checkouts of the layer compared in short processes that alternate, before then after,
so that the machine's slow and quick minutes fall on both alike; the ratio is taken per pair.

    python benchmarks/alternating_before_after.py --before <old checkout>/src \
        --after src --pairs 6 --out F

Each process measures a few cells of the bench's layer (forward + backward of the bench's
loss, cold, at batch 1 and 128 with N 20, batch 128 with N 40; the warm closed-loop step's
median over 150 steps) and prints them; this script runs the pairs, then appends one row to
``F`` (a JSON list): each side's medians, and per cell the median over pairs of after / before
with every pair's ratio. Run it alone on the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _rows import append_row, checkout_commit

HERE = Path(__file__).resolve().parent


def cells() -> dict:
    """The cells of one process (ms)."""
    import torch

    torch.set_num_threads(1)
    sys.path.insert(0, str(HERE))
    from layer_before_after import make_mpc

    from lmpcil.road import paper_track
    from lmpcil.studies.bench import make_problem
    from lmpcil.studies.bench.extras import closed_loop_step_times

    track = paper_track()
    out = {}
    for batch, n, reps in ((1, 20, 60), (128, 20, 12), (128, 40, 6)):
        prob = make_problem(track, batch, seed=1000 * n + batch)
        mpc = make_mpc(track, n)
        times = []
        for i in range(reps + 2):  # the first two fill caches
            theta = prob.theta.clone().requires_grad_(True)
            t0 = time.perf_counter()
            res = mpc(prob.x0, theta)
            prob.loss(res.u0).backward()
            if i >= 2:
                times.append(1e3 * (time.perf_counter() - t0))
        out[f"fwd+bwd B={batch} N={n}"] = statistics.median(times)
    out["closed-loop step median"] = closed_loop_step_times(track, steps=150)["median_ms"]
    return {k: round(v, 3) for k, v in out.items()}


def _run(src: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(Path(src).resolve())}
    done = subprocess.run(
        [sys.executable, __file__, "--cells"], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cells", action="store_true", help="(internal) measure and print")
    ap.add_argument("--before", help="the old checkout's src folder")
    ap.add_argument("--after", help="the new checkout's src folder")
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--out")
    args = ap.parse_args()
    if args.cells:
        print(json.dumps(cells()))
        return
    if not (args.before and args.after and args.out):
        ap.error("--before, --after and --out are needed")
    before, after = [], []
    for _ in range(args.pairs):
        before.append(_run(args.before))
        after.append(_run(args.after))
    keys = list(before[0])
    row = {
        "machine": f"{platform.machine()} {platform.system()}, torch threads 1",
        "before": checkout_commit(Path(args.before) / "lmpcil" / "__init__.py"),
        "after": checkout_commit(Path(args.after) / "lmpcil" / "__init__.py"),
        "pairs": args.pairs,
        "median_ms": {
            side: {k: round(statistics.median(r[k] for r in rows), 3) for k in keys}
            for side, rows in (("before", before), ("after", after))
        },
        "after_over_before": {
            k: {
                "median_of_pairs": round(
                    statistics.median(a[k] / b[k] for a, b in zip(after, before, strict=True)), 3
                ),
                "pairs": [round(a[k] / b[k], 3) for a, b in zip(after, before, strict=True)],
            }
            for k in keys
        },
    }
    append_row(args.out, row)


if __name__ == "__main__":
    main()
