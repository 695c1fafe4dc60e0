# %% [markdown]
# # D2: an indirect controller (MLP) for the MPC's terminal target
#
# The D2 driver cuts corners: their offset depends on the road ahead. An MLP maps the curvature 0-30
# m ahead to the MPC's terminal target `dbar_N`. It is first fitted by supervised learning (SL) on 2
# s windows, then MPC-BCO refines the same network in closed loop, through the MPC.

# %%
# %matplotlib inline
import os

import torch

torch.set_num_threads(1)
# The test suite sets LMPCIL_NOTEBOOK_SMALL=1 to execute this notebook at a small size.
SMALL = os.environ.get("LMPCIL_NOTEBOOK_SMALL") == "1"

# %%
from dataclasses import replace

from IPython.display import display

import lmpcil
from lmpcil.human import load_dataset
from lmpcil.studies import (
    ExperimentSettings,
    evaluate,
    lap_trajectories,
    make_policy,
    plot_loss,
    train_experiment,
)
from lmpcil.vehicle import VehicleParams, make_plant

track = lmpcil.load_track()
d2 = load_dataset(name="D2")
settings = ExperimentSettings.quick()
if SMALL:
    settings = replace(
        settings,
        epochs=1,
        max_batches_per_epoch=1,
        batch_size=2,
        window_s=2.0,
        t_start_s=1.0,
        val_windows=2,
        sl_epochs=50,
    )
res = train_experiment("d2-indirect", d2, [1, 2], [9], settings, track, progress=False)
sl = make_policy("d2-indirect", track, d2.lane_width, VehicleParams())
sl.head.load_state_dict(res["sl_state"])  # the supervised starting point
print("SL loss: first", round(res["sl_loss"][0], 4), "last", round(res["sl_loss"][-1], 4))
display(
    plot_loss(
        {"MPC-BCO after SL": res["history"].val_loss},
        train={"MPC-BCO after SL": res["history"].train_loss},
    )
)

# %% [markdown]
# The learned target as a function of the curvature ahead (here: a road of constant curvature
# `kappa`, so every look-ahead feature is `kappa`), before and after MPC-BCO:

# %%
import matplotlib.pyplot as plt

kappa = torch.linspace(-1 / 60, 1 / 60, 121, dtype=torch.float64)
chi = kappa.unsqueeze(-1).expand(-1, 7)
with torch.no_grad():
    after, before = res["policy"].head.target(chi), sl.head.target(chi)
fig, ax = plt.subplots(figsize=(6, 3))
ax.plot(kappa, before, label="SL")
ax.plot(kappa, after, label="MPC-BCO")
ax.axhline(d2.lane_width / 2, color="k", lw=0.8)
ax.axhline(-d2.lane_width / 2, color="k", lw=0.8)
ax.set_xlabel("curvature ahead kappa [1/m] (left turn > 0)")
ax.set_ylabel("dbar_N [m]")
ax.legend()
ax.grid(alpha=0.3)

# %% [markdown]
# SL and MPC-BCO driving the test lap on the demonstrator's car (where both trained), against the
# demonstration:

# %%
from lmpcil.plots import plot_lap

lap = d2.laps[-1]
runs = lap_trajectories(
    [("SL", sl), ("MPC-BCO", res["policy"])],
    lap,
    track,
    d2.lane_width,
    steps=150 if SMALL else None,
    plant=make_plant("commonroad", track),
)
display(plot_lap(runs, track, d2.lane_width, title=f"D2, test lap {lap.number}"))
for name, pol in (("SL", sl), ("MPC-BCO", res["policy"])):
    m, _ = evaluate(pol, d2, [10], settings, track, plant="commonroad")
    print(
        f"{name:>8}: imitation on 5 test windows {m['imitation_sq']:.3g} m^2, "
        f"violations {m['safety_violations']}"
    )
