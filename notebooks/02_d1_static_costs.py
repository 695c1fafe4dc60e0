# %% [markdown]
# # D1: learning static MPC cost parameters by MPC-BCO
#
# The paper's experiment 1 on our synthetic D1 demonstrations. The policy is the QP-MPC itself; its
# cost weights `(W_d, W_th, W_dd)` and offset reference `dbar` are learned from laps 1-2 by
# backpropagation through closed-loop rollouts (MPC-BCO), with epochs chosen on lap 9 and the result
# driven on lap 10. The closed loop runs on the demonstrator's car (CommonRoad's multi-body model,
# batched; the simulator gradient comes from the MPC's model), as the paper trained on the simulator
# its human drove. Then the same cost with the road ahead: `dbar` from an MLP of the curvature ahead
# (`d1-indirect`).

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
d1 = load_dataset(name="D1")
settings = ExperimentSettings.quick()  # train_plant="commonroad": the demonstrator's car
if SMALL:
    settings = replace(
        settings,
        epochs=1,
        max_batches_per_epoch=1,
        batch_size=2,
        window_s=2.0,
        t_start_s=1.0,
        val_windows=2,
        sl_epochs=20,
    )
car = make_plant("commonroad", track)  # the demonstrator's car, for the plots below
res = train_experiment("d1-static", d1, [1, 2], [9], settings, track, progress=False)
print("learned:", {k: round(v, 3) for k, v in res["learned"].items()})

# %% [markdown]
# The closed-loop imitation loss `sum_{t >= t_s} (d - d*)^2` on the validation lap's windows, per
# epoch (the kept parameters are the best epoch's):

# %%
display(
    plot_loss({"MPC-BCO": res["history"].val_loss}, train={"MPC-BCO": res["history"].train_loss})
)

# %% [markdown]
# The learned MPC against the MPC before imitation and the demonstration, driving the whole test lap
# on the demonstrator's car. The hard lane constraint keeps both MPCs inside the lane; the static
# `dbar` is one offset for the whole lap.

# %%
from lmpcil.plots import plot_lap

lap = d1.laps[-1]
before = make_policy("d1-static", track, d1.lane_width, VehicleParams())
runs = lap_trajectories(
    [("before imitation", before), ("MPC-BCO", res["policy"])],
    lap,
    track,
    d1.lane_width,
    steps=150 if SMALL else None,
    plant=car,
)
display(plot_lap(runs, track, d1.lane_width, title=f"D1, test lap {lap.number}"))

# %%
pol_m, human_m = evaluate(res["policy"], d1, [10], settings, track, plant="commonroad")
print("MPC-BCO on 5 test windows:", {k: round(v, 3) for k, v in pol_m.items()})
print("human:                    ", {k: round(v, 3) for k, v in human_m.items()})

# %% [markdown]
# ## D1 with the road ahead
#
# The D1 driver's offset follows the curvature ahead (they cut curves a little); one `dbar` for the
# whole lap cannot. `d1-indirect` keeps D1's cost and its hard lane constraint, but its reference is
# `dbar = (w/2) tanh(g(chi))`, an MLP of the curvatures 0-30 m ahead (D2's context), fitted by SL to
# the mean demonstrated offset over the next 2 s, then refined by MPC-BCO with the static weights:

# %%
ctx = train_experiment("d1-indirect", d1, [1, 2], [9], settings, track, progress=False)
sl_ctx = make_policy("d1-indirect", track, d1.lane_width, VehicleParams())
sl_ctx.head.load_state_dict(ctx["sl_state"])
for name, pol in (
    ("static MPC-BCO", res["policy"]),
    ("context SL", sl_ctx),
    ("context MPC-BCO", ctx["policy"]),
):
    m, _ = evaluate(pol, d1, [10], settings, track, plant="commonroad")
    print(
        f"{name:>16}: imitation on 5 test windows {m['imitation_sq']:.3g} m^2, "
        f"violations {m['safety_violations']}"
    )
import matplotlib.pyplot as plt

kappa = torch.linspace(-1 / 60, 1 / 60, 121, dtype=torch.float64)
chi = kappa.unsqueeze(-1).expand(-1, 7)
with torch.no_grad():
    after, before_ctx = ctx["policy"].head.target(chi), sl_ctx.head.target(chi)
fig, ax = plt.subplots(figsize=(6, 3))
ax.plot(kappa, before_ctx, label="context SL")
ax.plot(kappa, after, label="context MPC-BCO")
ax.axhline(res["learned"]["dbar"], color="C2", ls="--", label="static MPC-BCO")
ax.set_xlabel("curvature ahead kappa [1/m] (left turn > 0)")
ax.set_ylabel("dbar [m]")
ax.legend()
ax.grid(alpha=0.3)
