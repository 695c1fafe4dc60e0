"""One MPC-BCO training step (batch 10, T 100) on each plant, measured in one run.

The D2 indirect controller (the heaviest head) and the D1 static one train on the Pacejka
plant (``nonlinear``), the batched demonstrator's car (``commonroad``) and, for reference,
CommonRoad's own function one car at a time (``commonroad-reference``, fewer steps: it is
slow). Every step is a forward closed loop of 100 steps of 10 cars and the backward pass with
the simulator gradient from the MPC model. Reports the median wall time per step and the
ratio to the Pacejka plant's. Writes JSON.

    python benchmarks/train_step_plants.py [--steps 5] [--out benchmarks/train_step_plants.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import torch

from lmpcil.human import WindowDataset
from lmpcil.human.demos import load_dataset
from lmpcil.learning import TrainConfig, Trainer
from lmpcil.road.layouts import load_track
from lmpcil.studies.settings import ExperimentSettings
from lmpcil.studies.training import make_policy
from lmpcil.vehicle import FrenetBicycle, VehicleParams, make_plant


def step_times(kind: str, plant_name: str, steps: int, track, data) -> list[float]:
    vehicle = VehicleParams()
    settings = ExperimentSettings()
    ds = WindowDataset(
        data.laps[:2], window_s=settings.window_s, stride_s=settings.stride_s, track=track
    )
    items = [ds[i] for i in range(len(ds))]
    x0 = torch.stack([it["x"][0] for it in items])
    d_ref = torch.stack([it["d"] for it in items])
    policy = make_policy(kind, track, data.lane_width, vehicle, seed=0)
    cfg = TrainConfig(epochs=1, batch_size=10, window_s=10.0, t_start_s=5.0, gradient="model")
    plant = make_plant(plant_name, track, vehicle)
    trainer = Trainer(policy, plant, cfg, FrenetBicycle(vehicle, track))
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    out = []
    for i in range(steps + 1):
        idx = torch.arange(10 * i, 10 * i + 10) % x0.shape[0]
        t0 = time.perf_counter()
        opt.zero_grad()
        loss = trainer.loss(x0[idx], d_ref[idx])
        loss.backward()
        opt.step()
        if i:  # the first step loads compiled kernels and caches
            out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--reference-steps", type=int, default=1)
    ap.add_argument("--out", default="benchmarks/train_step_plants.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    track = load_track()
    rows = {}
    for kind, data_name in (("d2-indirect", "D2"), ("d1-static", "D1")):
        data = load_dataset(name=data_name)
        row = {}
        for plant, n in (
            ("nonlinear", args.steps),
            ("commonroad", args.steps),
            ("commonroad-reference", args.reference_steps),
        ):
            if n <= 0:
                continue
            t = step_times(kind, plant, n, track, data)
            row[plant] = {"median_s": statistics.median(t), "steps": len(t)}
            print(f"{kind:12s} {plant:21s} {statistics.median(t):6.2f} s per step ({len(t)} steps)")
        base = row["nonlinear"]["median_s"]
        for r in row.values():
            r["ratio_to_nonlinear"] = r["median_s"] / base
        rows[kind] = row
        print(f"{kind}: commonroad / nonlinear = {row['commonroad']['ratio_to_nonlinear']:.2f}x")
    result = {
        "machine": f"{platform.processor() or platform.machine()}, {platform.system()}, 1 thread",
        "batch": 10,
        "horizon_steps": 100,
        "rows": rows,
    }
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
