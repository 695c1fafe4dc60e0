# %% [markdown]
# # The baselines: BC, BC + BCO and the paper's BCO
#
# The same 2 x 32 MLP (state and curvature ahead in, steering rate out), no MPC and no constraints:
# **BC** is fitted to the demonstrated steering rates; **BC + BCO** starts from BC and is trained in
# closed loop exactly like MPC-BCO; **BCO** starts at random, as in the paper. Trained and driven on
# the demonstrator's car. Where does each keep or leave the lane?

# %%
# %matplotlib inline
import os

import torch

torch.set_num_threads(1)
# The test suite sets LMPCIL_NOTEBOOK_SMALL=1 to execute this notebook at a small size.
SMALL = os.environ.get("LMPCIL_NOTEBOOK_SMALL") == "1"

# %%
from dataclasses import replace

import numpy as np
from IPython.display import display

import lmpcil
from lmpcil.human import load_dataset
from lmpcil.plots import plot_lap
from lmpcil.studies import ExperimentSettings, evaluate, lap_trajectories, train_experiment
from lmpcil.vehicle import make_plant

track = lmpcil.load_track()
d1 = load_dataset(name="D1")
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
        bc_epochs=20,
    )
runs = {
    kind: train_experiment(kind, d1, [1, 2], [9], settings, track, progress=False)
    for kind in ("bc", "bc-bco", "bco")
}
print("BC held-out steering-rate MSE [(rad/s)^2]:", runs["bc"]["bc"]["held_out_loss"])

# %%
lap = d1.laps[-1]
names = {"bc": "BC", "bc-bco": "BC + BCO", "bco": "BCO (random start)"}
traj = lap_trajectories(
    [(names[k], r["policy"]) for k, r in runs.items()],
    lap,
    track,
    d1.lane_width,
    steps=150 if SMALL else None,
    plant=make_plant("commonroad", track),
)  # the demonstrator's car
for name in names.values():
    out = np.abs(traj[name].x[:, 3]) > d1.lane_width / 2
    print(f"{name:>20}: {int(out.sum())} samples outside the lane")
display(plot_lap(traj, track, d1.lane_width, title=f"baselines, test lap {lap.number}"))

# %%
for kind, r in runs.items():
    m, human = evaluate(r["policy"], d1, [10], settings, track, plant="commonroad")
    print(
        f"{names[kind]:>20}: imitation {m['imitation_sq']:.3g} m^2, "
        f"violations {m['safety_violations']}, comfort {m['comfort']:.3g}"
    )
print(f"{'human':>20}: comfort {human['comfort']:.3g}")
