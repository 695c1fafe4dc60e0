"""Which changes make D1's context controller (``d1-indirect``) imitate as close as BC?

Each variant is trained exactly as the reproduction trains the context controller (full
settings, laps 1-2, the demonstrator's car, seed 0, the given closed-loop rate) and judged on
**validation lap 9 only** (the closed-loop imitation loss on every window of the lap, the
reproduction's epoch selection); test lap 10 is not looked at. The variants:

- ``base``: the static weights share the network's rate; SL on the mean offset over the next
  2 s (the reproduction before issue 35);
- ``group``: the static weights ``W_d, W_th, W_dd`` in a parameter group of their own at D1's
  static rate (``--static-lr``, the rate the reproduction's search chose for D1's static
  MPC-BCO);
- ``ahead``: SL on the mean offset 2-3 s ahead of the car;
- ``group+ahead``: both.

Run: ``python benchmarks/context_variants.py --lr 0.001 --static-lr 0.3`` (writes
``benchmarks/context_variants.json``; two variants at a time on two cores).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

VARIANTS = {
    "base": (None, "mean"),
    "group": ("static", "mean"),
    "ahead": (None, "ahead"),
    "group+ahead": ("static", "ahead"),
}


def _run(name: str, lr: float, static_lr: float, seed: int) -> dict:
    import torch

    torch.set_num_threads(1)
    from lmpcil.human import SHIPPED_DEMOS, load_dataset
    from lmpcil.road import load_track
    from lmpcil.studies.experiments import EXPERIMENTS
    from lmpcil.studies.settings import ExperimentSettings
    from lmpcil.studies.training import train_experiment

    group, target = VARIANTS[name]
    exp = replace(EXPERIMENTS["d1-indirect"], sl_target=target)
    t0 = time.perf_counter()
    res = train_experiment(
        exp,
        load_dataset(SHIPPED_DEMOS / "D1"),
        [1, 2],
        [9],
        replace(ExperimentSettings(), seed=seed),
        load_track(None),
        progress=False,
        lr=lr,
        static_lr=static_lr if group else None,
    )
    h = res["history"]
    return {
        "variant": name,
        "val_loss": res["val_loss"],
        "val_loss_history": h.val_loss,
        "best_epoch": h.best_epoch,
        "learned": res["learned"],
        "sl_loss_final": res["sl_loss"][-1],
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lr", type=float, required=True, help="the network's closed-loop rate")
    ap.add_argument("--static-lr", type=float, required=True, help="D1's static rate")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(Path(__file__).with_suffix(".json")))
    args = ap.parse_args()
    with ProcessPoolExecutor(2) as pool:
        futs = [pool.submit(_run, n, args.lr, args.static_lr, args.seed) for n in VARIANTS]
        rows = [f.result() for f in futs]
    out = {
        "what": "d1-indirect variants, validation lap 9 closed-loop imitation loss [m^2]",
        "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}, 2 workers",
        "lr": args.lr,
        "static_lr": args.static_lr,
        "seed": args.seed,
        "rows": rows,
    }
    Path(args.out).write_text(json.dumps(out, indent=2))
    for r in rows:
        print(f"{r['variant']:12s} val_loss {r['val_loss']:.4f}  learned {r['learned']}")


if __name__ == "__main__":
    main()
