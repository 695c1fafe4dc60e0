# %% [markdown]
# # Where the MPC earns its place: unseen roads, stresses, human-likeness
#
# On the lap they trained on, from the human's own states, a plain BC network imitates the human
# well and never leaves the lane. Here the same policies are driven where they did not train:
# displaced starts, a narrower lane, a slippery road, a heavier car, a cross-slope, noisy sensors
# and two unseen roads, all on the demonstrator's car (CommonRoad's multi-body model). Then a
# classifier tries to tell each policy's driving from the human's. The full study over three seeds
# is `lmpcil reproduce` (`results/reproduce-full/REPORT.md`); this notebook trains small policies at
# the quick sizes.

# %%
# %matplotlib inline
import os

import torch

torch.set_num_threads(1)
# The test suite sets LMPCIL_NOTEBOOK_SMALL=1 to execute this notebook at a small size.
SMALL = os.environ.get("LMPCIL_NOTEBOOK_SMALL") == "1"

# %%
from lmpcil.studies.conditions import CONDITIONS

for c in CONDITIONS.values():
    print(f"{c.name:>13}: {c.what}\n{'':>15}drivable: {c.why}")

# %% [markdown]
# The two unseen roads (`examples/roads/`), with the lane of D1 (4.5 m):

# %%
import matplotlib.pyplot as plt

from lmpcil.road import load_track, plot_track
from lmpcil.studies.conditions import road_files

fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
for ax, name in zip(axes, ("tight-lap", "hairpin-road"), strict=True):
    road = load_track(road_files(name)[0])
    plot_track(road, ax=ax, lane_width=4.5)
    ax.set_title(f"{name}: {road.length:.0f} m, min radius {1 / road.kappa_max:.0f} m")
plt.show()

# %% [markdown]
# Train the static MPC-BCO policy and the BC network on laps 1-2 of D1, on the demonstrator's car
# (quick sizes):

# %%
from dataclasses import replace

import lmpcil
from lmpcil.human import load_dataset
from lmpcil.studies import ExperimentSettings, train_experiment

track = lmpcil.load_track()
d1 = load_dataset(name="D1")
settings = ExperimentSettings.quick()
if SMALL:
    settings = replace(
        settings, epochs=1, max_batches_per_epoch=1, batch_size=2, val_windows=2, bc_epochs=20
    )
trained = {
    kind: train_experiment(kind, d1, [1, 2], [9], settings, track, progress=False)
    for kind in ("d1-static", "bc")
}
names = {"d1-static": "MPC-BCO", "bc": "BC"}
print({names[k]: r["learned"] or "network" for k, r in trained.items()})

# %% [markdown]
# Every policy under every condition, from the starts of seeded random 10 s windows of the human's
# (the test lap 10, or an unseen road's own demonstrations). The lane constraint of the MPC is part
# of the policy: it follows the condition's lane.

# %%
import numpy as np

from lmpcil.studies import make_policy
from lmpcil.studies.conditions import evaluate_condition
from lmpcil.vehicle import VehicleParams


def fresh(kind):
    """A copy of the trained policy (adapt_policy below changes the policy it is given)."""
    pol = make_policy(kind, track, d1.lane_width, VehicleParams())
    pol.load_state_dict(trained[kind]["policy"].state_dict())
    return pol


conds = ["nominal", "displaced", "narrow-lane", "unseen-road"] if SMALL else list(CONDITIONS)
table = {}
for kind, r in trained.items():
    for c in conds:
        m, human = evaluate_condition(
            r["policy"], kind, c, d1, track, settings, windows=2 if SMALL else 8
        )
        table[(names[kind], c)] = m
        table[("human", c)] = human
print(f"{'condition':>13} | " + " | ".join(f"{p:>22}" for p in ("human", "BC", "MPC-BCO")))
for c in conds:
    cells = [
        f"{table[(p, c)]['safety_violations']:4d} out, {table[(p, c)]['imitation_sq']:8.3g} m^2"
        for p in ("human", "BC", "MPC-BCO")
    ]
    print(f"{c:>13} | " + " | ".join(f"{v:>22}" for v in cells))

# %%
fig, axes = plt.subplots(1, 2, figsize=(12, 3.8))
x = np.arange(len(conds))
for i, p in enumerate(("BC", "MPC-BCO")):
    axes[0].bar(x + 0.4 * i, [table[(p, c)]["max_excursion_m"] for c in conds], 0.4, label=p)
    axes[1].bar(x + 0.4 * i, [table[(p, c)]["imitation_sq"] for c in conds], 0.4, label=p)
axes[0].set_ylabel("largest excursion beyond the lane edge [m]")
axes[1].set_ylabel("imitation_sq [m^2]")
axes[1].set_yscale("log")
for ax in axes:
    ax.set_xticks(x + 0.2, conds, rotation=30, ha="right")
    ax.legend()
    ax.grid(alpha=0.3)
fig.tight_layout()
plt.show()

# %% [markdown]
# Their paths on the unseen hairpin road, against the lane edges and the human's drive:

# %%
from IPython.display import display

from lmpcil.plots import plot_lap
from lmpcil.studies import lap_trajectories
from lmpcil.studies.conditions import adapt_policy
from lmpcil.vehicle import make_plant

road_file, root = road_files("hairpin-road")
road = load_track(road_file)
demo = load_dataset(root / "D1")
pols = [(names[k], adapt_policy(fresh(k), k, road, 4.5)) for k in trained]
runs = lap_trajectories(
    pols,
    demo.laps[0],
    road,
    4.5,
    steps=150 if SMALL else None,
    plant=make_plant("commonroad", road),
)
display(plot_lap(runs, road, 4.5, title="D1 policies on the unseen hairpin road"))

# %% [markdown]
# ## Human-likeness beyond distance
#
# A logistic regression on 16 features of 10 s windows (mean, sd, peak and RMS change of `d`,
# heading error, `a_y`, steering rate) tries to tell the policy's windows from the human's,
# cross-validated: **50% means indistinguishable**. The human against himself (odd against even
# laps) is the floor.

# %%
from lmpcil.studies.likeness import human_likeness, human_vs_human

laps = [9, 10] if SMALL else [3, 4, 5, 6, 7, 8, 9, 10]
acc = {"human vs human": human_vs_human(d1, track, laps[0::2], laps[1::2])}
for kind, r in trained.items():
    acc[names[kind]] = human_likeness(r["policy"], kind, d1, track, laps)
fig, ax = plt.subplots(figsize=(6, 3))
ax.bar(
    list(acc),
    [100 * v["accuracy"] for v in acc.values()],
    yerr=[100 * v["sd"] for v in acc.values()],
    color=["gray", "C0", "C1"],
)
ax.axhline(50, color="k", ls="--", lw=0.8)
ax.set_ylim(0, 105)
ax.set_ylabel("held-out accuracy [%]")
ax.grid(alpha=0.3, axis="y")
plt.show()
for k, v in acc.items():
    alone = ", ".join(f"{s} {100 * a:.0f}%" for s, a in v["by_signal"].items())
    print(
        f"{k:>15}: {100 * v['accuracy']:.1f}% +- {100 * v['sd']:.1f} ({v['windows']} windows);"
        f" each signal alone: {alone}"
    )

# %% [markdown]
# Which signal gives a policy away? The per-signal accuracies: the same classifier on one signal's
# four features. On the path (`d`, heading error) a well-trained policy can be close to the human;
# the human's steering has corrections no policy here reproduces.
