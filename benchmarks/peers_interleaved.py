"""The layer against its peers at one cell, interleaved in one process: the bench's own layers
and timing (``lmpcil.studies.bench.layers``: every peer is fed the layer's own condensed QP,
so each includes the same linearization and condensing), forward + backward of the bench's
loss, cold; the backends take turns, in reversed order every other round, so that a slow
minute falls on all of them alike. Writes the medians and the ratios to the peers per round:

    python benchmarks/peers_interleaved.py --batch 1 --backends kkt,proxsuite --out F

Each run appends its row to ``F``. Run it alone on the machine.
"""

from __future__ import annotations

import argparse
import platform
import statistics

import torch
from _rows import append_row

from lmpcil.road import paper_track
from lmpcil.studies.bench import make_problem
from lmpcil.studies.bench.layers import _make_layer, _time_layer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, required=True)
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--backends", default="kkt,proxsuite", help="the first is the reference")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--budget", type=float, default=2.0, help="seconds per backend and round")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    track, names = paper_track(), args.backends.split(",")
    problem = make_problem(track, args.batch, seed=args.horizon * 1000 + args.batch)
    layers = {n: _make_layer(n, track, args.horizon) for n in names}
    ms: dict[str, list[float]] = {n: [] for n in names}
    for r in range(args.rounds):
        for n in names if r % 2 == 0 else names[::-1]:
            fw, bw, _, _ = _time_layer(layers[n], problem, 50, args.budget)
            ms[n].append(fw + bw)
    ref = names[0]
    row = {
        "machine": f"{platform.machine()} {platform.system()}, torch threads 1",
        "batch": args.batch,
        "horizon": args.horizon,
        "rounds": args.rounds,
        "median_ms": {n: round(statistics.median(v), 3) for n, v in ms.items()},
        "each_ms": {n: [round(x, 3) for x in v] for n, v in ms.items()},
        f"ratio_to_{ref}_median_of_rounds": {
            n: round(statistics.median(a / b for a, b in zip(v, ms[ref], strict=True)), 3)
            for n, v in ms.items()
            if n != ref
        },
    }
    append_row(args.out, row)


if __name__ == "__main__":
    main()
