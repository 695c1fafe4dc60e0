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
- ``group+ahead``: both;
- ``stage``: one reference per stage of the horizon (``LaneKeepingConfig(stage_reference=True)``):
  the head is read at each stage's predicted station, SL on the offset at the input's station;
- ``group+stage``: the static weights' group and the per-stage reference;
- ``group+stage-mean``: the same, SL on the mean offset over the 2 s after the input's station.

Run: ``python benchmarks/context_variants.py --lr 0.001 0.003 0.009 --static-lr 0.3`` (the
reproduction's search of the network's rate, ``LR_FACTORS`` times ``lr_mlp`` = 3e-3; writes
``benchmarks/context_variants.json``; two runs at a time on two cores).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

#: variant: (the static weights in their own group, the SL target, one reference per stage)
VARIANTS = {
    "base": (False, "mean", False),
    "group": (True, "mean", False),
    "ahead": (False, "ahead", False),
    "group+ahead": (True, "ahead", False),
    "stage": (False, "here", True),
    "group+stage": (True, "here", True),
    "group+stage-mean": (True, "mean", True),
}


def _run(name: str, lr: float, static_lr: float, seed: int) -> dict:
    import torch

    torch.set_num_threads(1)
    from lmpcil.human import SHIPPED_DEMOS, load_dataset
    from lmpcil.road import load_track
    from lmpcil.studies.experiments import EXPERIMENTS
    from lmpcil.studies.settings import ExperimentSettings
    from lmpcil.studies.training import train_experiment

    group, target, stage = VARIANTS[name]
    base = EXPERIMENTS["d1-indirect"]
    exp = replace(
        base,
        sl_target=target,
        stage_reference=stage,
        static_lr_from=base.static_lr_from if group else None,  # one rate for all otherwise
    )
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
        "lr": lr,
        "val_loss": res["val_loss"],
        "val_loss_history": h.val_loss,
        "best_epoch": h.best_epoch,
        "learned": res["learned"],
        "sl_loss_final": res["sl_loss"][-1],
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--lr", type=float, nargs="+", required=True, help="the network's closed-loop rate(s)"
    )
    ap.add_argument("--static-lr", type=float, required=True, help="D1's static rate")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    ap.add_argument("--out", default=str(Path(__file__).with_suffix(".json")))
    args = ap.parse_args()
    with ProcessPoolExecutor(2) as pool:
        futs = [
            pool.submit(_run, n, lr, args.static_lr, args.seed)
            for lr in args.lr
            for n in args.variants
        ]
        rows = [f.result() for f in futs]
    out = {
        "what": "d1-indirect variants, validation lap 9 closed-loop imitation loss [m^2]",
        "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}, 2 workers",
        "lrs": args.lr,
        "static_lr": args.static_lr,
        "seed": args.seed,
        "rows": rows,
    }
    Path(args.out).write_text(json.dumps(out, indent=2))
    best: dict[str, dict] = {}
    for r in rows:
        print(f"{r['variant']:17s} lr {r['lr']:.2g}  val_loss {r['val_loss']:.4f}")
        if r["variant"] not in best or r["val_loss"] < best[r["variant"]]["val_loss"]:
            best[r["variant"]] = r
    print("best rate of each variant (the reproduction's search):")
    for name, r in sorted(best.items(), key=lambda kv: kv[1]["val_loss"]):
        print(f"  {name:17s} lr {r['lr']:.2g}  val_loss {r['val_loss']:.4f}")


if __name__ == "__main__":
    main()
