"""Where and why the D2 MPC policies' hard QP becomes infeasible on the unseen roads.

Reads the first seed's policies of a reproduction (``DIR/policies.pt``) and drives D2 SL and
D2 MPC-BCO on both unseen roads (the generalization table's windows), hard and soft lane rows,
printing the samples outside the lane, the largest excursion and, for each infeasible window,
the state where the QP became infeasible.

Usage: python scripts/why_infeasible.py results/reproduce-full
"""

import sys

import numpy as np
import torch

from lmpcil._io import load_torch
from lmpcil.human import load_dataset
from lmpcil.paper import DELTA, TH, VY, D, R, S
from lmpcil.road import load_track
from lmpcil.studies.conditions import CONDITIONS, adapt_policy, condition_data, condition_plant
from lmpcil.studies.evaluation import _sample_windows, closed_loop_eval
from lmpcil.studies.reproduction import GEN_WINDOWS, _policy_from
from lmpcil.studies.settings import ExperimentSettings, select_laps

torch.set_num_threads(1)
saved = load_torch(sys.argv[1] + "/policies.pt", "policies")  # weights_only=True
t = load_track()
d2 = load_dataset(name="D2")
st = ExperimentSettings()
for cname in ("unseen-lap", "unseen-road"):
    cond = CONDITIONS[cname]
    road, data = condition_data(cond, "D2", t, d2)
    sel = select_laps(data, [lap.number for lap in data.laps])
    x0, _, _ = _sample_windows(sel, st, road, GEN_WINDOWS, st.seed + 1)
    for key in ("sl", "d2_mpc_bco"):
        for soft in (False, True):
            pol = _policy_from("d2-indirect", saved["states"][key], t, d2, 0)
            adapt_policy(pol, "d2-indirect", road, 8.0, soft=soft)
            car = condition_plant(cond, road)
            ev = {}
            xs, _ = closed_loop_eval(pol, car, x0, 100, 8.0, events=ev)
            d = xs[:, :, D]
            out = (d.abs() > 4.0).sum().item()
            exc = float((d.abs() - 4.0).clamp(min=0).max())
            print(
                f"{cname} {key} soft={soft}: outside {out} samples, "
                f"max excursion {exc:.4f} m, infeasible (window: step) {ev['infeasible']}"
            )
            for b, k in ev["infeasible"].items():
                x = xs[b, k]
                kap = float(road.curvature(torch.tensor([float(x[S])], dtype=torch.float64))[0])
                radius = 1 / abs(kap) if kap else float("inf")
                print(
                    f"   window {b} step {k}: d {float(x[D]):+.3f} m (edge 4.0), "
                    f"heading err {np.degrees(float(x[TH])):+.2f} deg, r {float(x[R]):+.3f}, "
                    f"vy {float(x[VY]):+.3f}, delta {float(x[DELTA]):+.4f}, "
                    f"curvature {kap:+.4f} 1/m (R {radius:.0f} m)"
                )
