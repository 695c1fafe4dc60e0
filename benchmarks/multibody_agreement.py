"""The batched multi-body car against CommonRoad's own function: agreement and cost.

Replays demonstrated steering rates (10 s windows of the shipped D1 and D2 laps, from the
human's states) through

* the reference: :class:`lmpcil.vehicle.CommonRoadPlant` (CommonRoad's
  ``vehicle_dynamics_mb`` in SciPy's LSODA) at tight tolerances (rtol 1e-11, atol 1e-13), and
  at its defaults (rtol 1e-6, atol 1e-8, the tolerances the demonstrations were made with);
* :class:`lmpcil.vehicle.MultiBodyBatch` (the same equations compiled, adaptive Dormand-Prince
  5(4), all windows as one batch) at several tolerances: the error study behind its default.

Reports the largest difference in the lateral offset ``d`` over the first 3 s and over 10 s,
and the wall time per 0.1 s step of a batch of 10 cars. Writes JSON.

    python benchmarks/multibody_agreement.py [--out benchmarks/multibody_agreement.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from lmpcil.human.demos import load_dataset
from lmpcil.road.layouts import load_track
from lmpcil.vehicle import CommonRoadPlant
from lmpcil.vehicle.multibody import MultiBodyBatch

STEPS = 100  # 10 s
SHORT = 30  # 3 s
TOLERANCES = (1e-6, 1e-7, 3e-8, 1e-8, 1e-9)


def windows():
    """(name, x0, u[0:100]) for 10 s windows of D1 and D2 lap 1, every 20 s."""
    out = []
    for name in ("D1", "D2"):
        lap = load_dataset(name=name).laps[0]
        x = torch.as_tensor(lap.states, dtype=torch.float64)
        u = torch.as_tensor(lap["steering_rate"], dtype=torch.float64)
        for k0 in range(0, x.shape[0] - STEPS, 200):
            out.append((f"{name} lap {lap.number} t={k0 / 10:.0f}s", x[k0], u[k0 : k0 + STEPS]))
    return out


def reference(track, x0, u, rtol, atol):
    car = CommonRoadPlant(track, rtol=rtol, atol=atol)
    car.reset(x0)
    return torch.stack([car.step(u[k]) for k in range(STEPS)])


def batched(track, wins, rtol, atol, repeat_to=None):
    x0 = torch.stack([w[1] for w in wins])
    u = torch.stack([w[2] for w in wins], dim=1)  # (STEPS, B)
    if repeat_to:
        reps = -(-repeat_to // x0.shape[0])
        x0, u = x0.repeat(reps, 1)[:repeat_to], u.repeat(1, reps)[:, :repeat_to]
    car = MultiBodyBatch(track, rtol=rtol, atol=atol)
    x = car.initial_state(x0)
    rows, t0 = [], time.perf_counter()
    for k in range(STEPS):
        x = car.step(x, u[k].reshape(-1, 1))
        rows.append(x)
    wall = time.perf_counter() - t0
    return torch.stack(rows, dim=1), wall / STEPS, car


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/multibody_agreement.json")
    args = ap.parse_args()
    track = load_track()
    wins = windows()
    print(f"{len(wins)} windows of 10 s; reference: CommonRoadPlant (LSODA)")
    tight = [reference(track, w[1], w[2], 1e-11, 1e-13) for w in wins]
    tighter = reference(track, wins[0][1], wins[0][2], 1e-12, 1e-14)
    default = [reference(track, w[1], w[2], 1e-6, 1e-8) for w in wins]

    def err(a, b, n):
        return float((a[:n, 3] - b[:n, 3]).abs().max())

    ref_self = err(tight[0], tighter, STEPS)
    pairs = zip(default, tight, strict=True)
    ref_default = [(err(d, t, SHORT), err(d, t, STEPS)) for d, t in pairs]
    print(f"reference rtol 1e-11 vs 1e-12 (window 1): {ref_self:.1e} m over 10 s")
    print(
        "reference at its defaults (rtol 1e-6) vs rtol 1e-11: "
        f"{max(e[0] for e in ref_default):.1e} m over 3 s, "
        f"{max(e[1] for e in ref_default):.1e} m over 10 s"
    )
    batched(track, wins[:1], 1e-8, 1e-10)  # load the compiled kernels
    rows = []
    for rtol in TOLERANCES:
        out, _, car = batched(track, wins, rtol, rtol * 1e-2)
        _, per_step, car10 = batched(track, wins, rtol, rtol * 1e-2, repeat_to=10)
        e3 = max(err(out[b], tight[b], SHORT) for b in range(len(wins)))
        e10 = max(err(out[b], tight[b], STEPS) for b in range(len(wins)))
        e10_default = max(err(out[b], default[b], STEPS) for b in range(len(wins)))
        row = {
            "rtol": rtol,
            "atol": rtol * 1e-2,
            "d_err_3s_m": e3,
            "d_err_10s_m": e10,
            "d_err_10s_vs_default_reference_m": e10_default,
            "ms_per_step_batch10": per_step * 1e3,
            "integration_steps_per_dt": float(np.mean(car10.integration_steps) / STEPS),
            "failed": car.failed,
        }
        rows.append(row)
        print(
            f"rtol {rtol:.0e}: d error {e3:.1e} m (3 s), {e10:.1e} m (10 s); "
            f"vs default reference {e10_default:.1e} m; {per_step * 1e3:.1f} ms per step "
            f"(batch 10), {row['integration_steps_per_dt']:.0f} steps per 0.1 s"
        )
    result = {
        "machine": f"{platform.processor() or platform.machine()}, {platform.system()}",
        "windows": [w[0] for w in wins],
        "reference": "CommonRoadPlant (vehiclemodels.vehicle_dynamics_mb, LSODA rtol 1e-11)",
        "reference_self_check_10s_m": ref_self,
        "reference_default_tolerances": {
            "d_err_3s_m": max(e[0] for e in ref_default),
            "d_err_10s_m": max(e[1] for e in ref_default),
        },
        "rows": rows,
    }
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
